//! Scalar figures of a sampled response: first peak, shuffle settling time, RMS jerk.

/// Root mean square of `v` (0 for an empty slice).
pub fn rms(v: &[f64]) -> f64 {
    if v.is_empty() {
        return 0.0;
    }
    (v.iter().map(|x| x * x).sum::<f64>() / v.len() as f64).sqrt()
}

/// The first local maximum of `|a|` that reaches at least `fraction` of `max |a|`, as
/// `(index, value)`; `None` if `a` is empty or zero.
pub fn first_peak(a: &[f64], fraction: f64) -> Option<(usize, f64)> {
    let peak = a.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
    if peak == 0.0 {
        return None;
    }
    let floor = fraction * peak;
    for i in 1..a.len() {
        let here = a[i].abs();
        let next = a.get(i + 1).map_or(f64::NEG_INFINITY, |v| v.abs());
        if here >= floor && here >= a[i - 1].abs() && here > next {
            return Some((i, a[i]));
        }
    }
    None
}

/// The last time at which `|a − reference|` exceeds `band` (0 if it never does): when the
/// shuffle has died out to within the band.
pub fn settling_time(t: &[f64], a: &[f64], reference: &[f64], band: f64) -> f64 {
    t.iter()
        .zip(a.iter().zip(reference))
        .filter(|(_, (a, r))| (*a - *r).abs() > band)
        .map(|(t, _)| *t)
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sine_figures() {
        // a = sin(2πt) sampled over whole periods: RMS 1/√2, first peak at t = 0.25.
        let n = 4000;
        let t: Vec<f64> = (0..n).map(|i| i as f64 / 1000.0).collect();
        let a: Vec<f64> = t.iter().map(|t| (2.0 * std::f64::consts::PI * t).sin()).collect();
        assert!((rms(&a) - 0.5_f64.sqrt()).abs() < 1e-9);
        let (i, v) = first_peak(&a, 0.1).unwrap();
        assert_eq!(i, 250);
        assert!((v - 1.0).abs() < 1e-12);
        let zero = vec![0.0; n];
        let decaying: Vec<f64> = t.iter().map(|t| (-t).exp()).collect();
        // e^{−t} > 0.1 until t = ln 10.
        let ts = settling_time(&t, &decaying, &zero, 0.1);
        assert!((ts - 10f64.ln()).abs() < 2e-3, "{ts}");
        assert_eq!(first_peak(&zero, 0.1), None);
    }
}

//! Non-parametric frequency-response estimation from sampled input/output records (the paper's
//! windowed-Fourier identification of the linear time-invariant equivalent, section V).
//!
//! The paper's literal recipe (Hann-windowed DFT ratio of the raw records) fails on step
//! responses: the records start at a transient where the Hann window is zero and end at a
//! non-zero steady state, so the periodic extension jumps and the ratio measures the window, not
//! the plant. [`FrfMethod::Difference`] (the default) takes the DTFT ratio of the records' first
//! differences instead: for a plant at rest at the start and settled at the end, the differenced
//! input and output are transients that vanish at both ends, the difference operator cancels in
//! the ratio, and no window is needed.

use nalgebra::Complex;
use thiserror::Error;

/// The DFT length of the paper's recipe (`FrfMethod::PaperHann`) when none is given.
pub const DEFAULT_NFFT: usize = 4096;

/// How to estimate the frequency response.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum FrfMethod {
    /// DTFT ratio of first differences, evaluated exactly at the requested frequencies.
    #[default]
    Difference,
    /// The paper's recipe: Hann window `w(τ) = ½(1 − cos(2πτ/N))` on both records, `nfft`-point
    /// DFT, ratio, linearly interpolated between bins to the requested frequencies.
    PaperHann,
}

impl FrfMethod {
    /// The name [`FrfMethod::parse`] reads.
    pub fn name(self) -> &'static str {
        match self {
            Self::Difference => "difference",
            Self::PaperHann => "paper_hann",
        }
    }

    /// Parses `difference` or `paper_hann`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "difference" => Some(Self::Difference),
            "paper_hann" | "paper" => Some(Self::PaperHann),
            _ => None,
        }
    }
}

/// An estimation request that cannot be served.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum IdentError {
    #[error("u and y must have the same length, got {0} and {1}")]
    Length(usize, usize),
    #[error("records need at least 4 samples, got {0}")]
    TooShort(usize),
    #[error("{0} must be finite")]
    NonFinite(&'static str),
    #[error("fs must be a finite rate > 0 Hz, got {0}")]
    Rate(f64),
    #[error("frequency {0} rad/s must be finite, >= 0 and below the Nyquist frequency {1} rad/s")]
    Frequency(f64, f64),
    #[error("nfft must be at least the record length {0}, got {1}")]
    Nfft(usize, usize),
    #[error("the input has no energy at {0} rad/s: the response there cannot be estimated")]
    NoExcitation(f64),
}

/// DTFT `Σ x[k] e^{−jωkT}` at one angular frequency.
fn dtft(x: &[f64], omega_t: f64) -> Complex<f64> {
    // Rotate a phasor instead of calling sin/cos per sample (renormalised every 256 samples).
    let step = Complex::new(omega_t.cos(), -omega_t.sin());
    let mut ph = Complex::new(1.0, 0.0);
    let mut acc = Complex::new(0.0, 0.0);
    for (k, &v) in x.iter().enumerate() {
        acc += ph * v;
        ph *= step;
        if k % 256 == 255 {
            let kk = (k + 1) as f64 * omega_t;
            ph = Complex::new(kk.cos(), -kk.sin());
        }
    }
    acc
}

/// Complex frequency response `Y(jω)/U(jω)` at each of `omegas` [rad/s] from records `u`, `y`
/// sampled at `fs` [Hz].
pub fn frf(
    u: &[f64],
    y: &[f64],
    fs: f64,
    omegas: &[f64],
    nfft: usize,
    method: FrfMethod,
) -> Result<Vec<Complex<f64>>, IdentError> {
    if u.len() != y.len() {
        return Err(IdentError::Length(u.len(), y.len()));
    }
    let n = u.len();
    if n < 4 {
        return Err(IdentError::TooShort(n));
    }
    if !u.iter().all(|v| v.is_finite()) {
        return Err(IdentError::NonFinite("u"));
    }
    if !y.iter().all(|v| v.is_finite()) {
        return Err(IdentError::NonFinite("y"));
    }
    if !(fs.is_finite() && fs > 0.0) {
        return Err(IdentError::Rate(fs));
    }
    let t = 1.0 / fs;
    let nyquist = std::f64::consts::PI * fs;
    if let Some(&w) = omegas.iter().find(|w| !(w.is_finite() && **w >= 0.0 && **w < nyquist)) {
        return Err(IdentError::Frequency(w, nyquist));
    }
    let estimate = |num: Complex<f64>, den: Complex<f64>, w: f64| {
        if den.norm() <= 1e-12 * num.norm().max(f64::MIN_POSITIVE) || den.norm() == 0.0 {
            Err(IdentError::NoExcitation(w))
        } else {
            Ok(num / den)
        }
    };
    match method {
        FrfMethod::Difference => {
            let diff =
                |x: &[f64]| -> Vec<f64> { std::iter::once(x[0]).chain(x.windows(2).map(|w| w[1] - w[0])).collect() };
            let (du, dy) = (diff(u), diff(y));
            omegas.iter().map(|&w| estimate(dtft(&dy, w * t), dtft(&du, w * t), w)).collect()
        }
        FrfMethod::PaperHann => {
            if nfft < n {
                return Err(IdentError::Nfft(n, nfft));
            }
            let hann = |x: &[f64]| -> Vec<f64> {
                x.iter()
                    .enumerate()
                    .map(|(k, v)| v * 0.5 * (1.0 - (2.0 * std::f64::consts::PI * k as f64 / n as f64).cos()))
                    .collect()
            };
            let (wu, wy) = (hann(u), hann(y));
            let bin = 2.0 * std::f64::consts::PI * fs / nfft as f64;
            omegas
                .iter()
                .map(|&w| {
                    // The two DFT bins around ω (zero padding to nfft does not change bin values).
                    let k0 = (w / bin).floor();
                    let frac = w / bin - k0;
                    let at = |k: f64| estimate(dtft(&wy, k * bin * t), dtft(&wu, k * bin * t), w);
                    let (g0, g1) = (at(k0)?, at(k0 + 1.0)?);
                    Ok(g0 * (1.0 - frac) + g1 * frac)
                })
                .collect()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_order_system_is_recovered() {
        // y' = −a y + a u, sampled exactly for a smooth input (u = 1 − e^{−bt}), from rest.
        let (a, b, fs) = (2.0, 5.0, 100.0);
        let n = 3000;
        let t: Vec<f64> = (0..n).map(|k| k as f64 / fs).collect();
        let u: Vec<f64> = t.iter().map(|t| 1.0 - (-b * t).exp()).collect();
        let y: Vec<f64> = t.iter().map(|t| 1.0 - (b * (-a * t).exp() - a * (-b * t).exp()) / (b - a)).collect();
        for w in [0.3, 1.0, 4.0, 10.0] {
            let g = frf(&u, &y, fs, &[w], DEFAULT_NFFT, FrfMethod::Difference).unwrap()[0];
            let exact = Complex::new(a, 0.0) / Complex::new(a, w);
            assert!((g - exact).norm() < 2e-3 * exact.norm(), "{w}: {g} vs {exact}");
        }
    }

    #[test]
    fn bad_records_are_errors() {
        let u = vec![0.0, 1.0, 1.0, 1.0, 1.0];
        assert!(frf(&u, &u[..4], 10.0, &[1.0], 8, FrfMethod::Difference).is_err());
        assert!(frf(&u, &u, 0.0, &[1.0], 8, FrfMethod::Difference).is_err());
        assert!(frf(&u, &u, 10.0, &[100.0], 8, FrfMethod::Difference).is_err());
        assert!(frf(&u, &u, 10.0, &[1.0], 2, FrfMethod::PaperHann).is_err());
        let mut bad = u.clone();
        bad[2] = f64::NAN;
        assert!(frf(&bad, &u, 10.0, &[1.0], 8, FrfMethod::Difference).is_err());
        let zero = vec![0.0; 5];
        assert!(matches!(frf(&zero, &u, 10.0, &[1.0], 8, FrfMethod::Difference), Err(IdentError::NoExcitation(_))));
        assert!(frf(&u, &u, 10.0, &[1.0], 8, FrfMethod::Difference).is_ok());
    }
}

//! QFT uncertainty-template geometry: a template is the set of frequency-response points of a
//! plant set at one frequency; its size is measured by the area of the points' convex hull and
//! the radius of their minimum enclosing circle, in a stated plane.

use nalgebra::Complex;

/// The plane a template is measured in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Plane {
    /// Real part × imaginary part of the response (units of the response).
    #[default]
    Complex,
    /// Nichols chart: phase [degrees] × magnitude [dB], scaled 1° ↔ 1 dB. Phases are unwrapped
    /// to within ±180° of the template's circular mean phase (taken in (−360°, 0°]), so a template
    /// straddling −180° stays whole.
    Nichols,
}

impl Plane {
    /// Parses `complex` or `nichols`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "complex" => Some(Self::Complex),
            "nichols" => Some(Self::Nichols),
            _ => None,
        }
    }
}

/// The points in `plane` coordinates (x, y); non-finite or zero responses are dropped in Nichols.
pub fn to_plane(points: &[Complex<f64>], plane: Plane) -> Vec<(f64, f64)> {
    match plane {
        Plane::Complex => points.iter().map(|p| (p.re, p.im)).collect(),
        Plane::Nichols => {
            let kept: Vec<&Complex<f64>> = points.iter().filter(|p| p.norm() > 0.0 && p.norm().is_finite()).collect();
            // Unwrap around the set's circular mean phase, itself put in (−360°, 0°]: a template
            // is a cluster, and the mean keeps it whole wherever it sits relative to ±180°.
            let (sx, sy) = kept.iter().fold((0.0, 0.0), |(x, y), p| (x + p.re / p.norm(), y + p.im / p.norm()));
            let mut mean = sy.atan2(sx).to_degrees();
            if mean > 0.0 {
                mean -= 360.0;
            }
            kept.iter()
                .map(|p| {
                    let mut phase = p.arg().to_degrees();
                    phase -= 360.0 * ((phase - mean) / 360.0).round();
                    (phase, 20.0 * p.norm().log10())
                })
                .collect()
        }
    }
}

fn cross(o: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
}

/// Convex hull, counter-clockwise, by Andrew's monotone chain.
pub fn convex_hull(points: &[(f64, f64)]) -> Vec<(f64, f64)> {
    let mut p: Vec<(f64, f64)> = points.iter().copied().filter(|q| q.0.is_finite() && q.1.is_finite()).collect();
    p.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    p.dedup();
    if p.len() < 3 {
        return p;
    }
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * p.len());
    for pass in 0..2 {
        let start = hull.len();
        let iter: Box<dyn Iterator<Item = &(f64, f64)>> =
            if pass == 0 { Box::new(p.iter()) } else { Box::new(p.iter().rev()) };
        for &q in iter {
            while hull.len() >= start + 2 && cross(hull[hull.len() - 2], hull[hull.len() - 1], q) <= 0.0 {
                hull.pop();
            }
            hull.push(q);
        }
        hull.pop();
    }
    hull
}

/// Area of the convex hull of `points` (0 for fewer than three non-collinear points).
pub fn hull_area(points: &[(f64, f64)]) -> f64 {
    let h = convex_hull(points);
    if h.len() < 3 {
        return 0.0;
    }
    let mut twice = 0.0;
    for i in 0..h.len() {
        let (a, b) = (h[i], h[(i + 1) % h.len()]);
        twice += a.0 * b.1 - b.0 * a.1;
    }
    0.5 * twice.abs()
}

/// A circle `(centre x, centre y, radius)`.
pub type Circle = (f64, f64, f64);

fn circle_two(a: (f64, f64), b: (f64, f64)) -> Circle {
    let (cx, cy) = (0.5 * (a.0 + b.0), 0.5 * (a.1 + b.1));
    (cx, cy, ((a.0 - cx).powi(2) + (a.1 - cy).powi(2)).sqrt())
}

fn circle_three(a: (f64, f64), b: (f64, f64), c: (f64, f64)) -> Circle {
    let d = 2.0 * (a.0 * (b.1 - c.1) + b.0 * (c.1 - a.1) + c.0 * (a.1 - b.1));
    if d.abs() < 1e-300 {
        // Collinear: the circle on the farthest pair.
        let cands = [circle_two(a, b), circle_two(a, c), circle_two(b, c)];
        return cands.into_iter().fold((0.0, 0.0, -1.0), |m, c| if c.2 > m.2 { c } else { m });
    }
    let sq = |p: (f64, f64)| p.0 * p.0 + p.1 * p.1;
    let ux = (sq(a) * (b.1 - c.1) + sq(b) * (c.1 - a.1) + sq(c) * (a.1 - b.1)) / d;
    let uy = (sq(a) * (c.0 - b.0) + sq(b) * (a.0 - c.0) + sq(c) * (b.0 - a.0)) / d;
    (ux, uy, ((a.0 - ux).powi(2) + (a.1 - uy).powi(2)).sqrt())
}

fn inside(c: Circle, p: (f64, f64)) -> bool {
    ((p.0 - c.0).powi(2) + (p.1 - c.1).powi(2)).sqrt() <= c.2 * (1.0 + 1e-12) + 1e-300
}

/// Minimum enclosing circle of `points` (Welzl's algorithm, iterative, on the hull vertices;
/// `None` for no points).
pub fn min_enclosing_circle(points: &[(f64, f64)]) -> Option<Circle> {
    let p = convex_hull(points);
    match p.len() {
        0 => return None,
        1 => return Some((p[0].0, p[0].1, 0.0)),
        _ => {}
    }
    let mut c = circle_two(p[0], p[1]);
    for i in 0..p.len() {
        if inside(c, p[i]) {
            continue;
        }
        c = (p[i].0, p[i].1, 0.0);
        for j in 0..i {
            if inside(c, p[j]) {
                continue;
            }
            c = circle_two(p[i], p[j]);
            for k in 0..j {
                if !inside(c, p[k]) {
                    c = circle_three(p[i], p[j], p[k]);
                }
            }
        }
    }
    Some(c)
}

/// Which signal the linear time-invariant equivalent maps engine torque to.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Output {
    /// Wheel speed ωw [rad/s per N·m] (the default).
    #[default]
    WheelSpeed,
    /// Vehicle speed rw·ωw [m/s per N·m].
    VehicleSpeed,
    /// Vehicle acceleration rw·dωw/dt [m/s² per N·m].
    Accel,
}

impl Output {
    /// The name [`Output::parse`] reads.
    pub fn name(self) -> &'static str {
        match self {
            Self::WheelSpeed => "wheel_speed",
            Self::VehicleSpeed => "vehicle_speed",
            Self::Accel => "accel",
        }
    }

    /// Parses `wheel_speed`, `vehicle_speed` or `accel`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "wheel_speed" => Some(Self::WheelSpeed),
            "vehicle_speed" => Some(Self::VehicleSpeed),
            "accel" => Some(Self::Accel),
            _ => None,
        }
    }
}

/// Most plants a parametric grid may hold.
pub const MAX_GRID: usize = 1_000_000;

/// Exact frequency responses (engine torque → `output`) of the linear twin, at rest, for every
/// plant of a grid: each parameter of `ranges` scaled by `levels` equally spaced factors between
/// its low and high factor (`levels = 1`: the midpoint). Returns `[plant][frequency]`; the grid is
/// in row-major order of `ranges`.
pub fn parametric_responses(
    base: &crate::params::DrivelineParams,
    ranges: &[(&str, f64, f64)],
    levels: usize,
    omegas: &[f64],
    output: Output,
) -> Result<Vec<Vec<Complex<f64>>>, String> {
    use crate::model::{Driveline, ModelKind, State, idx};
    if levels == 0 {
        return Err("levels must be at least 1".into());
    }
    let count = levels.checked_pow(ranges.len() as u32).filter(|c| *c <= MAX_GRID);
    let count = count.ok_or_else(|| format!("levels^parameters exceeds {MAX_GRID} plants"))?;
    if let Some(w) = omegas.iter().find(|w| !(w.is_finite() && **w >= 0.0)) {
        return Err(format!("frequency {w} rad/s must be finite and >= 0"));
    }
    let factor = |lo: f64, hi: f64, k: usize| {
        if levels == 1 { 0.5 * (lo + hi) } else { lo + (hi - lo) * k as f64 / (levels - 1) as f64 }
    };
    let mut out = Vec::with_capacity(count);
    for n in 0..count {
        let mut p = *base;
        let mut rest = n;
        for &(name, lo, hi) in ranges.iter().rev() {
            let k = rest % levels;
            rest /= levels;
            let v = p.get(name).ok_or_else(|| format!("unknown parameter `{name}`"))? * factor(lo, hi, k);
            p.set(name, v).map_err(|e| e.to_string())?;
        }
        let model = Driveline::new(p, ModelKind::Linear).map_err(|e| e.to_string())?;
        let ss = crate::linear::StateSpace::linearise(&model, &State::zeros());
        let mut c = State::zeros();
        c[idx::WHEEL_SPEED] = 1.0;
        let row = omegas
            .iter()
            .map(|&w| {
                let g = ss.frequency_response(&c, w).ok_or_else(|| format!("{w} rad/s is a pole of the plant"))?;
                Ok(match output {
                    Output::WheelSpeed => g,
                    Output::VehicleSpeed => g * p.rw,
                    Output::Accel => g * Complex::new(0.0, w * p.rw),
                })
            })
            .collect::<Result<Vec<_>, String>>()?;
        out.push(row);
    }
    Ok(out)
}

/// The paper's typical-input ranges (section V): step amplitude [N·m], ζ, ωn [rad/s].
pub const PAPER_INPUT_RANGES: [(f64, f64); 3] = [(100.0, 400.0), (0.5912, 1.2), (2.6667, 3.3832)];

/// The paper's input set on a grid: `levels` equally spaced values of each of amplitude, ζ and ωn
/// (`levels³` inputs `(amplitude, ζ, ωn)`, amplitude slowest; `levels = 1`: the midpoints).
pub fn paper_inputs(levels: usize) -> Vec<(f64, f64, f64)> {
    let axis = |(lo, hi): (f64, f64)| -> Vec<f64> {
        if levels <= 1 {
            vec![0.5 * (lo + hi)]
        } else {
            (0..levels).map(|k| lo + (hi - lo) * k as f64 / (levels - 1) as f64).collect()
        }
    };
    let [a, z, w] = PAPER_INPUT_RANGES.map(axis);
    let mut out = Vec::with_capacity(a.len() * z.len() * w.len());
    for &amp in &a {
        for &zeta in &z {
            for &omega_n in &w {
                out.push((amp, zeta, omega_n));
            }
        }
    }
    out
}

/// The paper's identification sampling rate [Hz].
pub const DEFAULT_FS: f64 = 50.0;
/// The paper's samples per identification record.
pub const DEFAULT_SAMPLES: usize = 2500;

/// How identification records are made and estimated.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct IdentSettings {
    /// Sampling rate [Hz] (paper: 50).
    pub fs: f64,
    /// Samples per record (paper: 2500).
    pub samples: usize,
    /// DFT length of the paper's recipe (paper: 4096).
    pub nfft: usize,
    pub method: crate::ident::FrfMethod,
    pub output: Output,
    /// Engine torque limits the command is clipped into (and the compensator's output).
    pub torque_limits: Option<(f64, f64)>,
}

impl Default for IdentSettings {
    fn default() -> Self {
        Self {
            fs: DEFAULT_FS,
            samples: DEFAULT_SAMPLES,
            nfft: crate::ident::DEFAULT_NFFT,
            method: crate::ident::FrfMethod::Difference,
            output: Output::WheelSpeed,
            torque_limits: Some(crate::tasks::TORQUE_LIMITS),
        }
    }
}

/// Template points by identification: for each input `(amplitude, ζ, ωn)` the plant (`kind`,
/// optionally behind the compensator) is simulated from rest, sampled at `fs`, and the response
/// command → output is estimated at `omegas` [rad/s]. Returns `[input][frequency]`; inputs run in
/// parallel.
pub fn identified_responses(
    params: &crate::params::DrivelineParams,
    kind: crate::model::ModelKind,
    compensator: Option<crate::compensator::CompensatorConfig>,
    inputs: &[(f64, f64, f64)],
    omegas: &[f64],
    settings: &IdentSettings,
) -> Result<Vec<Vec<Complex<f64>>>, String> {
    use rayon::prelude::*;

    use crate::input::InputProfile;
    use crate::sim::{SimConfig, simulate};
    if settings.samples < 4 || settings.samples > 10_000_000 {
        return Err(format!("samples must be in 4..=10000000, got {}", settings.samples));
    }
    if !(settings.fs.is_finite() && settings.fs > 0.0) {
        return Err(format!("fs must be a finite rate > 0 Hz, got {}", settings.fs));
    }
    let column = settings.output.name();
    let cfg = SimConfig {
        params: *params,
        kind,
        duration: (settings.samples - 1) as f64 / settings.fs,
        rate: settings.fs,
        compensator,
        torque_limits: settings.torque_limits,
        ..Default::default()
    };
    inputs
        .par_iter()
        .map(|&(to, zeta, omega_n)| {
            let input = InputProfile::Filtered { from: 0.0, to, onset: 0.0, zeta, omega_n };
            let tr = simulate(&cfg, &input).map_err(|e| e.to_string())?;
            let (u, y) = (tr.column("command").unwrap_or_default(), tr.column(column).unwrap_or_default());
            crate::ident::frf(&u, &y, settings.fs, omegas, settings.nfft, settings.method).map_err(|e| e.to_string())
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parametric_grid_contains_the_nominal_plant() {
        let base = crate::params::DrivelineParams::default();
        let ranges = [("Jeq", 0.8, 1.2), ("Ks", 0.8, 1.2)];
        let w = [1.0, 10.0];
        let set = parametric_responses(&base, &ranges, 3, &w, Output::WheelSpeed).unwrap();
        assert_eq!(set.len(), 9);
        let nominal = parametric_responses(&base, &[], 1, &w, Output::WheelSpeed).unwrap();
        assert_eq!(set[4], nominal[0], "the middle of a 3-level grid is the nominal plant");
        let pts: Vec<(f64, f64)> = set.iter().map(|r| (r[1].re, r[1].im)).collect();
        assert!(hull_area(&pts) > 0.0);
        let flat = parametric_responses(&base, &[("Jeq", 1.0, 1.0)], 4, &w, Output::Accel).unwrap();
        assert!(flat.windows(2).all(|p| p[0] == p[1]));
        assert!(parametric_responses(&base, &[("Nope", 1.0, 1.0)], 2, &w, Output::Accel).is_err());
        assert!(parametric_responses(&base, &ranges, 0, &w, Output::Accel).is_err());
        assert!(parametric_responses(&base, &[("Jeq", -1.0, 1.0)], 2, &w, Output::Accel).is_err());
    }

    #[test]
    fn square_and_triangle() {
        let sq = [(0.0, 0.0), (2.0, 0.0), (2.0, 2.0), (0.0, 2.0), (1.0, 1.0), (0.5, 1.5)];
        assert!((hull_area(&sq) - 4.0).abs() < 1e-12);
        let (cx, cy, r) = min_enclosing_circle(&sq).unwrap();
        assert!((cx - 1.0).abs() < 1e-12 && (cy - 1.0).abs() < 1e-12 && (r - 2f64.sqrt()).abs() < 1e-12);
        // Obtuse triangle: the circle on the longest side.
        let tri = [(0.0, 0.0), (4.0, 0.0), (2.0, 0.5)];
        let (_, _, r) = min_enclosing_circle(&tri).unwrap();
        assert!((r - 2.0).abs() < 1e-12);
        assert!((hull_area(&tri) - 1.0).abs() < 1e-12);
        assert_eq!(hull_area(&[(0.0, 0.0), (1.0, 1.0), (2.0, 2.0)]), 0.0);
        assert_eq!(min_enclosing_circle(&[]), None);
    }

    #[test]
    fn circle_encloses_random_points_minimally() {
        let mut rng = crate::rng::Rng::new(4);
        for _ in 0..50 {
            let pts: Vec<(f64, f64)> = (0..40).map(|_| (rng.normal(), 0.3 * rng.normal())).collect();
            let c = min_enclosing_circle(&pts).unwrap();
            assert!(pts.iter().all(|p| inside((c.0, c.1, c.2 * (1.0 + 1e-9)), *p)));
            // Minimal: shrinking by 1e-6 leaves a point outside.
            assert!(pts.iter().any(|p| !inside((c.0, c.1, c.2 * (1.0 - 1e-6)), *p)));
        }
    }

    #[test]
    fn nichols_unwraps_across_minus_180() {
        let pts =
            [Complex::from_polar(1.0, (-179.0f64).to_radians()), Complex::from_polar(10.0, 179.0f64.to_radians())];
        let xy = to_plane(&pts, Plane::Nichols);
        assert!((xy[0].0 + 179.0).abs() < 1e-9 && (xy[1].0 + 181.0).abs() < 1e-9);
        assert!((xy[1].1 - 20.0).abs() < 1e-12);
    }
}

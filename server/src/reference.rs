//! An independent tight-tolerance solution, for validating the production integrators.
//!
//! Nothing here is shared with `model`/`integrator` but the parameter set and the input profile:
//! the equations are written again from the paper in *absolute* angles (θe, ωe, θte, ωte, θco,
//! ωco, θw, ωw), the spring laws again from eqs. (3)/(7)/(12)/(13), and the solver is an adaptive
//! Dormand–Prince 5(4) that locates every spring-region boundary crossing (bisection on the step
//! length to 1e-14 s) so that no step integrates across a kink. Slow by design; use it in tests and
//! accuracy studies, not in production.

use crate::error::SimError;
use crate::input::InputProfile;
use crate::model::{ModelKind, State, idx};
use crate::params::DrivelineParams;

type Y = [f64; 8];
const THE: usize = 0;
const WE: usize = 1;
const THT: usize = 2;
const WT: usize = 3;
const THC: usize = 4;
const WC: usize = 5;
const THW: usize = 6;
const WW: usize = 7;

/// Tolerances of the reference solver.
#[derive(Clone, Copy, Debug)]
pub struct ReferenceOptions {
    /// Relative tolerance per step (default 1e-11).
    pub rtol: f64,
    /// Absolute tolerance per step (default 1e-12).
    pub atol: f64,
}

impl Default for ReferenceOptions {
    fn default() -> Self {
        Self { rtol: 1e-11, atol: 1e-12 }
    }
}

/// One output sample of the reference solution.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReferenceSample {
    pub t: f64,
    /// Vehicle acceleration [m/s²].
    pub accel: f64,
    /// Vehicle jerk [m/s³].
    pub jerk: f64,
    pub engine_speed: f64,
    pub wheel_speed: f64,
    pub clutch_twist: f64,
    pub backlash_twist: f64,
    pub shaft_twist: f64,
}

/// Reference-solver statistics.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct ReferenceStats {
    pub accepted: usize,
    pub rejected: usize,
    pub events: usize,
}

struct Plant {
    p: DrivelineParams,
    linear: bool,
}

impl Plant {
    /// Spring torques (clutch, backlash) from the paper's laws.
    fn springs(&self, y: &Y) -> (f64, f64) {
        let p = &self.p;
        let d_cl = y[THE] - y[THT];
        let d_bl = y[THT] / p.tr - y[THC];
        if self.linear {
            return (p.Kcl * d_cl, p.Kbl * d_bl);
        }
        let two_stage = |d: f64, m1: f64, m2: f64, a: f64| {
            if d > a {
                m2 * (d - a) + m1 * a
            } else if d < -a {
                m2 * (d + a) - m1 * a
            } else {
                m1 * d
            }
        };
        (two_stage(d_cl, p.M1cl, p.M2cl, p.alpha_cl), two_stage(d_bl, p.M1bl, p.M2bl, p.alpha_bl))
    }

    fn rhs(&self, y: &Y, te: f64) -> Y {
        let p = &self.p;
        let (s_cl, t_ts) = self.springs(y);
        let t_cl = p.Ccl * (y[WE] - y[WT]) + s_cl; // eq. 2
        let t_te = t_ts / p.tr; // eq. 5
        let t_w = p.Cs * (y[WC] - y[WW]) + p.Ks * (y[THC] - y[THW]); // eq. 8
        let t_l = 0.5 * p.Cd * p.rho * p.A * p.rw.powi(3) * y[WW] * y[WW].abs(); // eq. 11
        [
            y[WE],
            (te - t_cl - p.be * y[WE]) / p.Je, // eq. 1
            y[WT],
            (t_cl - t_te - p.bt * y[WT]) / p.Jt, // eq. 4
            y[WC],
            (t_ts - t_w - p.bco * y[WC]) / p.Jco, // eq. 6
            y[WW],
            (t_w - t_l - p.beq * y[WW]) / p.Jeq, // eq. 9
        ]
    }

    /// Signed distances to the four spring kinks (sign changes mark a crossing).
    fn kinks(&self, y: &Y) -> [f64; 4] {
        if self.linear {
            return [1.0; 4];
        }
        let p = &self.p;
        let d_cl = y[THE] - y[THT];
        let d_bl = y[THT] / p.tr - y[THC];
        [d_cl - p.alpha_cl, d_cl + p.alpha_cl, d_bl - p.alpha_bl, d_bl + p.alpha_bl]
    }

    fn sample(&self, t: f64, y: &Y, te: f64) -> ReferenceSample {
        let p = &self.p;
        let f = self.rhs(y, te);
        // d/dt of eq. 9's right-hand side, term by term.
        let dt_w = p.Cs * (f[WC] - f[WW]) + p.Ks * (y[WC] - y[WW]);
        let dt_l = p.Cd * p.rho * p.A * p.rw.powi(3) * y[WW].abs() * f[WW];
        let dd_ww = (dt_w - dt_l - p.beq * f[WW]) / p.Jeq;
        ReferenceSample {
            t,
            accel: p.rw * f[WW],
            jerk: p.rw * dd_ww,
            engine_speed: y[WE],
            wheel_speed: y[WW],
            clutch_twist: y[THE] - y[THT],
            backlash_twist: y[THT] / p.tr - y[THC],
            shaft_twist: y[THC] - y[THW],
        }
    }
}

// Dormand–Prince 5(4) tableau.
const C: [f64; 7] = [0.0, 0.2, 0.3, 0.8, 8.0 / 9.0, 1.0, 1.0];
const A: [[f64; 6]; 7] = [
    [0.0; 6],
    [0.2, 0.0, 0.0, 0.0, 0.0, 0.0],
    [3.0 / 40.0, 9.0 / 40.0, 0.0, 0.0, 0.0, 0.0],
    [44.0 / 45.0, -56.0 / 15.0, 32.0 / 9.0, 0.0, 0.0, 0.0],
    [19372.0 / 6561.0, -25360.0 / 2187.0, 64448.0 / 6561.0, -212.0 / 729.0, 0.0, 0.0],
    [9017.0 / 3168.0, -355.0 / 33.0, 46732.0 / 5247.0, 49.0 / 176.0, -5103.0 / 18656.0, 0.0],
    [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0],
];
const B5: [f64; 7] = [35.0 / 384.0, 0.0, 500.0 / 1113.0, 125.0 / 192.0, -2187.0 / 6784.0, 11.0 / 84.0, 0.0];
const B4: [f64; 7] =
    [5179.0 / 57600.0, 0.0, 7571.0 / 16695.0, 393.0 / 640.0, -92097.0 / 339200.0, 187.0 / 2100.0, 1.0 / 40.0];

/// One DP5 step; returns the 5th-order solution and the scaled error norm.
fn dp5_step(plant: &Plant, input: &InputProfile, t: f64, y: &Y, h: f64, opt: &ReferenceOptions) -> (Y, f64) {
    let mut k = [[0.0; 8]; 7];
    for s in 0..7 {
        let mut ys = *y;
        for (j, kj) in k.iter().enumerate().take(s) {
            for i in 0..8 {
                ys[i] += h * A[s][j] * kj[i];
            }
        }
        k[s] = plant.rhs(&ys, input.value(t + C[s] * h));
    }
    let mut y5 = *y;
    let mut err = 0.0_f64;
    for i in 0..8 {
        let (mut d5, mut d4) = (0.0, 0.0);
        for s in 0..7 {
            d5 += B5[s] * k[s][i];
            d4 += B4[s] * k[s][i];
        }
        y5[i] += h * d5;
        let scale = opt.atol + opt.rtol * y[i].abs().max(y5[i].abs());
        err = err.max((h * (d5 - d4)).abs() / scale);
    }
    (y5, err)
}

/// The reference solution of `input` from `initial` (twist coordinates, default rest), sampled at
/// `rate` [Hz] for `duration` [s].
pub fn reference_solution(
    params: &DrivelineParams,
    kind: ModelKind,
    input: &InputProfile,
    duration: f64,
    rate: f64,
    initial: Option<State>,
    opt: ReferenceOptions,
) -> Result<(Vec<ReferenceSample>, ReferenceStats), SimError> {
    params.validate()?;
    input.validate()?;
    let plant = Plant { p: *params, linear: kind == ModelKind::Linear };
    let x0 = initial.unwrap_or_else(State::zeros);
    // Absolute angles with θw = 0.
    let th_c = x0[idx::SHAFT_TWIST];
    let th_t = params.tr * (th_c + x0[idx::BACKLASH_TWIST]);
    let th_e = th_t + x0[idx::CLUTCH_TWIST];
    let mut y: Y = [
        th_e,
        x0[idx::ENGINE_SPEED],
        th_t,
        x0[idx::TRANS_SPEED],
        th_c,
        x0[idx::COUPLING_SPEED],
        0.0,
        x0[idx::WHEEL_SPEED],
    ];
    let samples = (duration * rate * (1.0 + 1e-12)).floor() as usize + 1;
    let breaks = input.breakpoints(duration + 1.0);
    let mut stats = ReferenceStats::default();
    let mut out = Vec::with_capacity(samples);
    let mut t = 0.0;
    let mut h: f64 = 1e-5;
    out.push(plant.sample(t, &y, input.value(t)));
    for n in 1..samples {
        let t_sample = n as f64 / rate;
        while t < t_sample {
            // Stop exactly at the next sample or input breakpoint.
            let stop = breaks.iter().copied().find(|&b| b > t && b < t_sample).unwrap_or(t_sample);
            let mut step = h.min(stop - t);
            let last = step >= stop - t;
            let (y1, err) = dp5_step(&plant, input, t, &y, step, &opt);
            if err.is_nan() || err > 1.0 {
                stats.rejected += 1;
                let factor = if err.is_finite() { (0.9 * err.powf(-0.2)).clamp(0.1, 0.9) } else { 0.1 };
                h = step * factor;
                if h < 1e-14 {
                    return Err(SimError::Diverged { t });
                }
                continue;
            }
            let g0 = plant.kinks(&y);
            let g1 = plant.kinks(&y1);
            let crossed = g0.iter().zip(&g1).any(|(a, b)| a.signum() != b.signum() && *a != 0.0);
            let (t1, y1) = if crossed {
                stats.events += 1;
                // Shrink the step until it ends at most 1e-14 s past the first kink, so that no
                // step integrates more than that across a change of spring law.
                let (mut lo, mut hi, mut y_hi) = (0.0, step, y1);
                while hi - lo > 1e-14 {
                    let mid = 0.5 * (lo + hi);
                    let (ym, _) = dp5_step(&plant, input, t, &y, mid, &opt);
                    let gm = plant.kinks(&ym);
                    if g0.iter().zip(&gm).any(|(a, b)| a.signum() != b.signum() && *a != 0.0) {
                        hi = mid;
                        y_hi = ym;
                    } else {
                        lo = mid;
                    }
                }
                step = hi;
                (t + hi, y_hi)
            } else {
                (if last { stop } else { t + step }, y1)
            };
            stats.accepted += 1;
            if !crossed {
                let factor = if err > 0.0 { (0.9 * err.powf(-0.2)).clamp(0.2, 5.0) } else { 5.0 };
                h = (step * factor).min(1e-3);
            }
            t = t1;
            y = y1;
            if t >= t_sample - 1e-15 {
                t = t_sample;
            }
        }
        out.push(plant.sample(t, &y, input.value(t)));
    }
    Ok((out, stats))
}

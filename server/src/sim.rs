//! The open-loop simulation runner behind `driveline simulate`: an input profile in, a sampled
//! trajectory of every output out.

use std::fmt::Write as _;

use crate::compensator::{Compensator, CompensatorConfig};
use crate::error::SimError;
use crate::input::InputProfile;
use crate::integrator::{Integrator, Scheme};
use crate::model::{Driveline, ModelKind, State, idx};
use crate::params::DrivelineParams;
use crate::rigid::RigidDriveline;

/// What to simulate and how.
#[derive(Clone, Debug, PartialEq)]
pub struct SimConfig {
    pub params: DrivelineParams,
    pub kind: ModelKind,
    /// Simulated time [s] (default 5).
    pub duration: f64,
    /// Output samples per second [Hz] (default 1000); sample k is at t = k / rate.
    pub rate: f64,
    /// Integration scheme and substep (default: exact, 1 ms; a substep longer than the output
    /// period is shortened to divide it).
    pub scheme: Scheme,
    /// Initial state (default: rest, all twists and speeds zero).
    pub initial: Option<State>,
    /// Drive the plant through the inverse-simulation compensator (the input is its command).
    pub compensator: Option<CompensatorConfig>,
    /// Engine torque limits [N·m]: the input is clipped into them (default: none; with the
    /// compensator its own limits also clip its output).
    pub torque_limits: Option<(f64, f64)>,
}

/// Simulated time [s] when none is given (the CLI, the Python package and the `Simulate` RPC).
pub const DEFAULT_DURATION: f64 = 5.0;
/// Output samples per second [Hz] when none is given.
pub const DEFAULT_RATE: f64 = 1000.0;

impl Default for SimConfig {
    fn default() -> Self {
        Self {
            params: DrivelineParams::default(),
            kind: ModelKind::Nonlinear,
            duration: DEFAULT_DURATION,
            rate: DEFAULT_RATE,
            scheme: Scheme::default(),
            initial: None,
            compensator: None,
            torque_limits: None,
        }
    }
}

/// Names and units of the trajectory columns, in output order.
pub const COLUMNS: &[(&str, &str)] = &[
    ("t", "s"),
    ("te", "N*m"),
    ("engine_speed", "rad/s"),
    ("transmission_speed", "rad/s"),
    ("coupling_speed", "rad/s"),
    ("wheel_speed", "rad/s"),
    ("vehicle_speed", "m/s"),
    ("accel", "m/s^2"),
    ("jerk", "m/s^3"),
    ("clutch_twist", "rad"),
    ("backlash_twist", "rad"),
    ("shaft_twist", "rad"),
    ("shaft_torque", "N*m"),
    ("accel_rigid", "m/s^2"),
    ("command", "N*m"),
];

/// A sampled trajectory: one row per output sample, columns as in [`COLUMNS`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Trajectory {
    /// Row-major values, `COLUMNS.len()` per row.
    data: Vec<f64>,
}

impl Trajectory {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.data.len() / COLUMNS.len()
    }

    /// True if there are no samples.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// One column by name, e.g. `"accel"`.
    pub fn column(&self, name: &str) -> Option<Vec<f64>> {
        let j = COLUMNS.iter().position(|c| c.0 == name)?;
        Some(self.data.chunks_exact(COLUMNS.len()).map(|row| row[j]).collect())
    }

    /// Row `i` as a slice in [`COLUMNS`] order.
    pub fn row(&self, i: usize) -> &[f64] {
        &self.data[i * COLUMNS.len()..(i + 1) * COLUMNS.len()]
    }

    fn push(&mut self, t: f64, command: f64, te: f64, model: &Driveline, x: &State, accel_rigid: f64) {
        let out = model.outputs(x);
        self.data.extend_from_slice(&[
            t,
            te,
            x[idx::ENGINE_SPEED],
            x[idx::TRANS_SPEED],
            x[idx::COUPLING_SPEED],
            x[idx::WHEEL_SPEED],
            out.vehicle_speed,
            out.accel,
            out.jerk,
            x[idx::CLUTCH_TWIST],
            x[idx::BACKLASH_TWIST],
            x[idx::SHAFT_TWIST],
            out.shaft_torque,
            accel_rigid,
            command,
        ]);
    }

    /// CSV with a header line of column names.
    pub fn to_csv(&self) -> String {
        let mut out = COLUMNS.iter().map(|c| c.0).collect::<Vec<_>>().join(",");
        out.push('\n');
        for row in self.data.chunks_exact(COLUMNS.len()) {
            for (j, v) in row.iter().enumerate() {
                if j > 0 {
                    out.push(',');
                }
                let _ = write!(out, "{v:?}");
            }
            out.push('\n');
        }
        out
    }

    /// JSON: `{"columns": [...], "units": [...], "data": {name: [values...]}}`.
    pub fn to_json(&self) -> String {
        let mut data = serde_json::Map::new();
        for (name, _) in COLUMNS {
            data.insert((*name).to_owned(), serde_json::json!(self.column(name).unwrap_or_default()));
        }
        let doc = serde_json::json!({
            "columns": COLUMNS.iter().map(|c| c.0).collect::<Vec<_>>(),
            "units": COLUMNS.iter().map(|c| c.1).collect::<Vec<_>>(),
            "data": data,
        });
        doc.to_string()
    }
}

impl SimConfig {
    /// Output samples of a run, `t = 0` included (a float's rounding just below a whole count
    /// does not lose the last sample); meaningful for a finite duration and rate.
    pub fn samples(&self) -> usize {
        (self.duration * self.rate * (1.0 + 1e-12)).floor() as usize + 1
    }
}

/// Simulates `input` from the configured initial state and samples every output.
pub fn simulate(config: &SimConfig, input: &InputProfile) -> Result<Trajectory, SimError> {
    let opt = |name: &'static str, message: &str| SimError::Option { name, message: message.to_owned() };
    if !(config.duration.is_finite() && config.duration > 0.0) {
        return Err(opt("duration", "must be a finite time > 0 s"));
    }
    if !(config.rate.is_finite() && config.rate > 0.0) {
        return Err(opt("rate", "must be a finite rate > 0 Hz"));
    }
    let samples = config.samples();
    if samples > 50_000_000 {
        return Err(opt("rate", "duration × rate exceeds 50 million samples"));
    }
    let h = config.scheme.substep();
    if !(h.is_finite() && h > 0.0) {
        return Err(opt("substep", "must be a finite time > 0 s"));
    }
    input.validate()?;
    if config.compensator.is_some() && config.kind == ModelKind::Linear {
        return Err(opt("compensator", "drives the nonlinear plant; it cannot be combined with the linear twin"));
    }
    if let Some((lo, hi)) = config.torque_limits {
        if !(lo.is_finite() && hi.is_finite() && lo < hi) {
            return Err(opt("torque_limits", "need finite limits with min < max"));
        }
    }
    let model = Driveline::new(config.params, config.kind)?;
    let period = 1.0 / config.rate;
    // A substep that divides the output period keeps every piece on the precomputed fast path.
    let scheme = config.scheme.with_substep(period / crate::integrator::substeps(period, h) as f64);
    let integrator = scheme.build(model);
    let compensator = match config.compensator {
        Some(c) => Some(Compensator::new(config.params, c, scheme.substep())?),
        None => None,
    };
    run(integrator.as_ref(), compensator.as_ref(), &RigidDriveline::of(&model), config, input, samples)
}

fn run(
    integrator: &dyn Integrator,
    compensator: Option<&Compensator>,
    rigid: &RigidDriveline,
    config: &SimConfig,
    input: &InputProfile,
    samples: usize,
) -> Result<Trajectory, SimError> {
    let model = integrator.model();
    let mut x = config.initial.unwrap_or_else(State::zeros);
    if !x.iter().all(|v| v.is_finite()) {
        return Err(SimError::Option { name: "initial", message: "initial state must be finite".into() });
    }
    let mut w_rigid = x[idx::WHEEL_SPEED];
    let breaks = input.breakpoints(config.duration + 1.0 / config.rate);
    let mut next_break = 0;
    let mut traj = Trajectory { data: Vec::with_capacity(samples * COLUMNS.len()) };
    let mut comp = compensator.map(|c| (c, c.start(&x)));
    let command = |t: f64| {
        let u = input.value(t);
        let u = config.torque_limits.map_or(u, |(lo, hi)| u.clamp(lo, hi));
        compensator.map_or(u, |c| c.command(u))
    };
    let mut t = 0.0;
    let u0 = command(t);
    let mut te_last = comp.as_ref().map_or(u0, |(c, s)| c.torque(s, u0));
    traj.push(t, u0, te_last, model, &x, rigid.accel(w_rigid, u0));
    for k in 1..samples {
        let t_end = k as f64 / config.rate;
        // Cut the sample interval at input breakpoints and hold the midpoint torque on each piece
        // (exact for held torques, second order for smooth ones).
        while next_break < breaks.len() && breaks[next_break] <= t {
            next_break += 1;
        }
        loop {
            let piece_end = match breaks.get(next_break) {
                Some(&b) if b < t_end => b,
                _ => t_end,
            };
            let u = command(0.5 * (t + piece_end));
            match comp.as_mut() {
                // The compensator is updated every substep: its output is held for one substep.
                Some((c, s)) => {
                    let n = crate::integrator::substeps(piece_end - t, c.substep());
                    let hs = (piece_end - t) / n as f64;
                    for _ in 0..n {
                        te_last = c.torque(s, u);
                        integrator.advance(&mut x, hs, te_last);
                        c.advance(s, hs, u, te_last);
                    }
                }
                None => {
                    te_last = u;
                    integrator.advance(&mut x, piece_end - t, u);
                }
            }
            rigid.advance(&mut w_rigid, piece_end - t, u);
            t = piece_end;
            if piece_end >= t_end {
                break;
            }
            next_break += 1;
        }
        t = t_end;
        if !x.iter().all(|v| v.is_finite()) {
            return Err(SimError::Diverged { t });
        }
        let u = command(t);
        let te = if comp.is_some() { te_last } else { u };
        traj.push(t, u, te, model, &x, rigid.accel(w_rigid, u));
        // Outputs overflow before the state does (accelerations under absurd torques).
        if !traj.row(k).iter().all(|v| v.is_finite()) {
            return Err(SimError::Diverged { t });
        }
    }
    if !traj.row(0).iter().all(|v| v.is_finite()) {
        return Err(SimError::Diverged { t: 0.0 });
    }
    Ok(traj)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn samples_and_columns() {
        let cfg = SimConfig { duration: 0.5, rate: 100.0, ..Default::default() };
        let tr = simulate(&cfg, &InputProfile::Step { from: 0.0, to: 100.0, onset: 0.1 }).unwrap();
        assert_eq!(tr.len(), 51);
        let t = tr.column("t").unwrap();
        assert!((t[50] - 0.5).abs() < 1e-12);
        let te = tr.column("te").unwrap();
        assert_eq!(te[9], 0.0);
        assert_eq!(te[10], 100.0);
        assert!(tr.column("nope").is_none());
        let csv = tr.to_csv();
        assert!(csv.starts_with("t,te,engine_speed,"));
        assert_eq!(csv.lines().count(), 52);
        let json: serde_json::Value = serde_json::from_str(&tr.to_json()).unwrap();
        assert_eq!(json["data"]["accel"].as_array().unwrap().len(), 51);
    }

    #[test]
    fn breakpoints_inside_samples_are_honoured() {
        // A step at 0.1234 s is taken exactly, whatever the output rate.
        let input = InputProfile::Step { from: 0.0, to: 100.0, onset: 0.1234 };
        let fine = simulate(&SimConfig { duration: 0.3, rate: 10000.0, ..Default::default() }, &input).unwrap();
        let coarse = simulate(&SimConfig { duration: 0.3, rate: 100.0, ..Default::default() }, &input).unwrap();
        let (a, b) = (fine.row(fine.len() - 1), coarse.row(coarse.len() - 1));
        for j in 2..COLUMNS.len() {
            assert!((a[j] - b[j]).abs() <= 1e-7 * a[j].abs().max(1e-3), "{}: {} vs {}", COLUMNS[j].0, a[j], b[j]);
        }
    }

    #[test]
    fn bad_options_are_errors() {
        let input = InputProfile::Constant(10.0);
        for cfg in [
            SimConfig { duration: 0.0, ..Default::default() },
            SimConfig { duration: f64::NAN, ..Default::default() },
            SimConfig { rate: -1.0, ..Default::default() },
            SimConfig { rate: 1e12, ..Default::default() },
        ] {
            assert!(simulate(&cfg, &input).is_err());
        }
        let params = DrivelineParams { Ks: 0.0, ..Default::default() };
        let e = simulate(&SimConfig { params, ..Default::default() }, &input).unwrap_err();
        assert!(e.to_string().contains("Ks"));
    }
}

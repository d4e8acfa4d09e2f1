//! The paper's tip-in study (Figs. 3–5): step tip-ins from rest, linear twin vs nonlinear model,
//! with the figures of merit the README tabulates.

use std::fmt::Write as _;

use crate::error::SimError;
use crate::input::InputProfile;
use crate::metrics::{first_peak, rms, settling_time};
use crate::model::ModelKind;
use crate::params::DrivelineParams;
use crate::sim::{SimConfig, Trajectory, simulate};

/// One of the paper's tip-in figures.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PaperCase {
    /// Figure number in the paper.
    pub figure: u32,
    /// Step torque [N·m].
    pub torque: f64,
    /// Upper limit of the figure's acceleration axis [m/s²]: the paper's peaks lie below it.
    pub axis_max: f64,
}

/// Figs. 3, 4 and 5: light, medium and heavy tip-ins.
pub const PAPER_CASES: [PaperCase; 3] = [
    PaperCase { figure: 3, torque: 50.0, axis_max: 2.5 },
    PaperCase { figure: 4, torque: 100.0, axis_max: 4.0 },
    PaperCase { figure: 5, torque: 400.0, axis_max: 14.0 },
];

/// Figures of merit of one response.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ResponseFigures {
    /// First peak of the vehicle acceleration [m/s²] and its time [s].
    pub first_peak: f64,
    pub first_peak_time: f64,
    /// Last time the acceleration leaves a band of ±5 % of its peak around the rigid driveline's
    /// acceleration [s]: when the shuffle has died out.
    pub settling_time: f64,
    /// RMS jerk over the record [m/s³].
    pub rms_jerk: f64,
}

impl ResponseFigures {
    /// The figures of a trajectory that has `accel`, `accel_rigid`, `jerk` and `t` columns.
    pub fn of(tr: &Trajectory) -> Self {
        let col = |n: &str| tr.column(n).unwrap_or_default();
        let (t, a, ar, j) = (col("t"), col("accel"), col("accel_rigid"), col("jerk"));
        let (i, peak) = first_peak(&a, 0.1).unwrap_or((0, 0.0));
        let band = 0.05 * a.iter().fold(0.0_f64, |m, v| m.max(v.abs()));
        Self {
            first_peak: peak,
            first_peak_time: t.get(i).copied().unwrap_or(0.0),
            settling_time: settling_time(&t, &a, &ar, band),
            rms_jerk: rms(&j),
        }
    }
}

/// One paper case simulated with both twins.
#[derive(Clone, Debug)]
pub struct PaperResult {
    pub case: PaperCase,
    pub linear: Trajectory,
    pub nonlinear: Trajectory,
}

impl PaperResult {
    /// CSV of the figure: `t,te,accel_linear,accel_nonlinear,jerk_linear,jerk_nonlinear,accel_rigid`.
    pub fn figure_csv(&self) -> String {
        let col = |tr: &Trajectory, n: &str| tr.column(n).unwrap_or_default();
        let t = col(&self.linear, "t");
        let te = col(&self.linear, "te");
        let (al, an) = (col(&self.linear, "accel"), col(&self.nonlinear, "accel"));
        let (jl, jn) = (col(&self.linear, "jerk"), col(&self.nonlinear, "jerk"));
        let ar = col(&self.linear, "accel_rigid");
        let mut out = String::from("t,te,accel_linear,accel_nonlinear,jerk_linear,jerk_nonlinear,accel_rigid\n");
        for i in 0..t.len() {
            let _ = writeln!(out, "{},{},{},{},{},{},{}", t[i], te[i], al[i], an[i], jl[i], jn[i], ar[i]);
        }
        out
    }
}

/// Runs the three paper cases from rest with `params` for `duration` seconds at 1 kHz output.
pub fn run_paper_cases(params: &DrivelineParams, duration: f64) -> Result<Vec<PaperResult>, SimError> {
    PAPER_CASES
        .iter()
        .map(|&case| {
            let input = InputProfile::Step { from: 0.0, to: case.torque, onset: 0.0 };
            let run = |kind| simulate(&SimConfig { params: *params, kind, duration, ..Default::default() }, &input);
            Ok(PaperResult { case, linear: run(ModelKind::Linear)?, nonlinear: run(ModelKind::Nonlinear)? })
        })
        .collect()
}

/// The README's table: one row per case and twin.
pub fn paper_table(results: &[PaperResult]) -> String {
    let mut out = String::from(
        "| Fig. | Te [N·m] | model | first peak [m/s²] | at [s] | paper axis max [m/s²] | settling [s] | RMS jerk [m/s³] |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for r in results {
        for (name, tr) in [("linear", &r.linear), ("nonlinear", &r.nonlinear)] {
            let f = ResponseFigures::of(tr);
            let _ = writeln!(
                out,
                "| {} | {} | {} | {:.3} | {:.3} | {} | {:.2} | {:.2} |",
                r.case.figure,
                r.case.torque,
                name,
                f.first_peak,
                f.first_peak_time,
                r.case.axis_max,
                f.settling_time,
                f.rms_jerk
            );
        }
    }
    out
}

//! How closely the compensated nonlinear plant follows the linear twin: the RMS difference of the
//! vehicle acceleration over the paper's tip-ins, its typical-input family and gap crossings, with
//! and without the compensator, and the scan over ωb behind the default.

use std::fmt::Write as _;

use nalgebra::Complex;

use super::CompensatorConfig;
use crate::cases;
use crate::error::SimError;
use crate::input::InputProfile;
use crate::model::ModelKind;
use crate::params::DrivelineParams;
use crate::sim::{SimConfig, simulate};
use crate::templates::{IdentSettings, Plane, hull_area, identified_responses, min_enclosing_circle, to_plane};

/// The typical-input grid of the paper (section V): amplitudes [N·m], ζ and ωn [rad/s].
pub const FAMILY_AMPLITUDES: [f64; 4] = [100.0, 200.0, 300.0, 400.0];
pub const FAMILY_ZETAS: [f64; 3] = [0.5912, 0.8956, 1.2];
pub const FAMILY_OMEGAS: [f64; 3] = [2.6667, 3.02495, 3.3832];

/// One input of the study.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyInput {
    /// `paper tip-in`, `typical input` or `gap crossing`.
    pub group: &'static str,
    pub name: String,
    pub input: InputProfile,
}

/// The study's inputs, all from rest over 5 s: the paper's 50/100/400 N·m step tip-ins, the
/// 36-input typical family (a grid over the paper's ranges) and two drive↔coast crossings.
pub fn study_inputs() -> Vec<StudyInput> {
    let mut out = Vec::new();
    for te in [50.0, 100.0, 400.0] {
        out.push(StudyInput {
            group: "paper tip-in",
            name: format!("step {te} N·m"),
            input: InputProfile::Step { from: 0.0, to: te, onset: 0.0 },
        });
    }
    for a in FAMILY_AMPLITUDES {
        for zeta in FAMILY_ZETAS {
            for omega_n in FAMILY_OMEGAS {
                out.push(StudyInput {
                    group: "typical input",
                    name: format!("{a} N·m, ζ {zeta}, ωn {omega_n}"),
                    input: InputProfile::Filtered { from: 0.0, to: a, onset: 0.0, zeta, omega_n },
                });
            }
        }
    }
    out.push(StudyInput {
        group: "gap crossing", name: "80 → −60 → 120 N·m".into(), input: cases::tip_out_tip_in()
    });
    out.push(StudyInput { group: "gap crossing", name: "±25 N·m lash chatter".into(), input: cases::lash_chatter() });
    out
}

/// One input's result: RMS of `a_nonlinear − a_linear` [m/s²] without and with the compensator,
/// and the compensator's share of time at a torque limit.
#[derive(Clone, Debug, PartialEq)]
pub struct StudyRow {
    pub group: &'static str,
    pub name: String,
    pub rms_off: f64,
    pub rms_on: f64,
    pub saturated: f64,
}

impl StudyRow {
    /// `rms_on / rms_off`.
    pub fn ratio(&self) -> f64 {
        self.rms_on / self.rms_off
    }
}

fn accel(
    params: &DrivelineParams,
    kind: ModelKind,
    comp: Option<CompensatorConfig>,
    input: &InputProfile,
) -> Result<(Vec<f64>, Vec<f64>), SimError> {
    let limits = comp.map_or(crate::tasks::TORQUE_LIMITS, |c| c.limits);
    let cfg = SimConfig { params: *params, kind, compensator: comp, torque_limits: Some(limits), ..Default::default() };
    let tr = simulate(&cfg, input)?;
    Ok((tr.column("accel").unwrap_or_default(), tr.column("te").unwrap_or_default()))
}

/// The time traces behind one study row as CSV: `t, command, te_compensated, accel_linear,
/// accel_nonlinear, accel_compensated` (1 kHz, 5 s).
pub fn study_traces(
    params: &DrivelineParams,
    config: CompensatorConfig,
    input: &InputProfile,
) -> Result<String, SimError> {
    let limits = Some(config.limits);
    let run = |kind, comp| {
        simulate(
            &SimConfig { params: *params, kind, compensator: comp, torque_limits: limits, ..Default::default() },
            input,
        )
    };
    let (lin, off, on) =
        (run(ModelKind::Linear, None)?, run(ModelKind::Nonlinear, None)?, run(ModelKind::Nonlinear, Some(config))?);
    let col = |tr: &crate::sim::Trajectory, name: &str| tr.column(name).unwrap_or_default();
    let (t, cmd, te) = (col(&on, "t"), col(&on, "command"), col(&on, "te"));
    let (al, ao, ac) = (col(&lin, "accel"), col(&off, "accel"), col(&on, "accel"));
    let mut s = String::from("t,command,te_compensated,accel_linear,accel_nonlinear,accel_compensated\n");
    for k in 0..t.len() {
        let _ = writeln!(s, "{},{},{},{},{},{}", t[k], cmd[k], te[k], al[k], ao[k], ac[k]);
    }
    Ok(s)
}

fn rms_diff(a: &[f64], b: &[f64]) -> f64 {
    (a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>() / a.len().max(1) as f64).sqrt()
}

/// Runs `inputs` (every input on the linear twin, and on the nonlinear plant without and with the
/// compensator), all under the compensator's torque limits, sampled at 1 kHz.
pub fn run_study(
    params: &DrivelineParams,
    config: CompensatorConfig,
    inputs: &[StudyInput],
) -> Result<Vec<StudyRow>, SimError> {
    let mut rows = Vec::with_capacity(inputs.len());
    for inp in inputs {
        let (lin, _) = accel(params, ModelKind::Linear, None, &inp.input)?;
        let (off, _) = accel(params, ModelKind::Nonlinear, None, &inp.input)?;
        let (on, te) = accel(params, ModelKind::Nonlinear, Some(config), &inp.input)?;
        let at_limit = te.iter().filter(|&&t| t <= config.limits.0 + 1e-9 || t >= config.limits.1 - 1e-9).count();
        rows.push(StudyRow {
            group: inp.group,
            name: inp.name.clone(),
            rms_off: rms_diff(&off, &lin),
            rms_on: rms_diff(&on, &lin),
            saturated: at_limit as f64 / te.len().max(1) as f64,
        });
    }
    Ok(rows)
}

/// Markdown table of a study: each paper tip-in and gap crossing, the typical family summarised.
pub fn study_table(rows: &[StudyRow]) -> String {
    let mut s = String::from(
        "| input | RMS(a_nl − a_lin) off [m/s²] | with compensator [m/s²] | change | time at a torque limit |\n|---|---|---|---|---|\n",
    );
    let mut line = |name: &str, off: f64, on: f64, sat: f64| {
        let _ =
            writeln!(s, "| {name} | {off:.4} | {on:.4} | {:+.0} % | {:.1} % |", 100.0 * (on / off - 1.0), 100.0 * sat);
    };
    for r in rows.iter().filter(|r| r.group != "typical input") {
        line(&r.name, r.rms_off, r.rms_on, r.saturated);
    }
    let fam: Vec<&StudyRow> = rows.iter().filter(|r| r.group == "typical input").collect();
    if !fam.is_empty() {
        let n = fam.len() as f64;
        let mean = |f: &dyn Fn(&StudyRow) -> f64| fam.iter().map(|r| f(r)).sum::<f64>() / n;
        line(
            &format!("typical family, mean of {}", fam.len()),
            mean(&|r| r.rms_off),
            mean(&|r| r.rms_on),
            mean(&|r| r.saturated),
        );
        let worst = fam.iter().max_by(|a, b| a.ratio().total_cmp(&b.ratio())).unwrap();
        line(&format!("typical family, worst ({})", worst.name), worst.rms_off, worst.rms_on, worst.saturated);
    }
    s
}

/// For each ωb: the largest `rms_on / rms_off` over `inputs` and the mean ratio.
pub fn omega_b_scan(
    params: &DrivelineParams,
    omegas: &[f64],
    limits: (f64, f64),
    inputs: &[StudyInput],
) -> Result<Vec<(f64, f64, f64)>, SimError> {
    let mut out = Vec::new();
    for &wb in omegas {
        let cfg = CompensatorConfig::new(wb, limits)?;
        let rows = run_study(params, cfg, inputs)?;
        let worst = rows.iter().map(StudyRow::ratio).fold(0.0, f64::max);
        let mean = rows.iter().map(StudyRow::ratio).sum::<f64>() / rows.len().max(1) as f64;
        out.push((wb, worst, mean));
    }
    Ok(out)
}

/// Identified templates of the plant without and with the compensator (and of the linear twin,
/// for reference) over the paper's input grid.
#[derive(Clone, Debug, PartialEq)]
pub struct TemplateStudy {
    pub omegas: Vec<f64>,
    pub inputs: Vec<(f64, f64, f64)>,
    pub settings: IdentSettings,
    pub omega_b: f64,
    /// `[input][frequency]` responses command → output.
    pub plant: Vec<Vec<Complex<f64>>>,
    pub compensated: Vec<Vec<Complex<f64>>>,
    pub linear: Vec<Vec<Complex<f64>>>,
}

/// One frequency's template sizes in one plane.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TemplateSize {
    pub omega: f64,
    pub area_off: f64,
    pub area_on: f64,
    pub radius_off: f64,
    pub radius_on: f64,
}

impl TemplateSize {
    /// Area reduction by the compensator [%].
    pub fn area_reduction(&self) -> f64 {
        100.0 * (1.0 - self.area_on / self.area_off)
    }

    /// Covering-radius reduction by the compensator [%].
    pub fn radius_reduction(&self) -> f64 {
        100.0 * (1.0 - self.radius_on / self.radius_off)
    }
}

/// Runs the identification of [`TemplateStudy`].
pub fn template_study(
    params: &DrivelineParams,
    config: CompensatorConfig,
    inputs: Vec<(f64, f64, f64)>,
    omegas: Vec<f64>,
    settings: IdentSettings,
) -> Result<TemplateStudy, String> {
    let settings = IdentSettings { torque_limits: Some(config.limits), ..settings };
    let run = |kind, comp| identified_responses(params, kind, comp, &inputs, &omegas, &settings);
    Ok(TemplateStudy {
        plant: run(ModelKind::Nonlinear, None)?,
        compensated: run(ModelKind::Nonlinear, Some(config))?,
        linear: run(ModelKind::Linear, None)?,
        omegas,
        inputs,
        settings,
        omega_b: config.omega_b,
    })
}

fn column(set: &[Vec<Complex<f64>>], k: usize) -> Vec<Complex<f64>> {
    set.iter().map(|row| row[k]).collect()
}

fn size(points: &[Complex<f64>], plane: Plane) -> (f64, f64) {
    let xy = to_plane(points, plane);
    (hull_area(&xy), min_enclosing_circle(&xy).map_or(0.0, |c| c.2))
}

impl TemplateStudy {
    /// Template area and covering radius per frequency in `plane`.
    pub fn sizes(&self, plane: Plane) -> Vec<TemplateSize> {
        (0..self.omegas.len())
            .map(|k| {
                let (area_off, radius_off) = size(&column(&self.plant, k), plane);
                let (area_on, radius_on) = size(&column(&self.compensated, k), plane);
                TemplateSize { omega: self.omegas[k], area_off, area_on, radius_off, radius_on }
            })
            .collect()
    }

    /// Markdown table of [`TemplateStudy::sizes`] in the Nichols plane (1° ↔ 1 dB).
    pub fn table(&self) -> String {
        let mut s = String::from(
            "| ω [rad/s] | area off [dB·°] | area on [dB·°] | area reduction | radius off [dB≙°] | radius on | radius reduction |\n|---|---|---|---|---|---|---|\n",
        );
        for z in self.sizes(Plane::Nichols) {
            let _ = writeln!(
                s,
                "| {} | {:.4} | {:.4} | {:.1} % | {:.3} | {:.3} | {:.1} % |",
                z.omega,
                z.area_off,
                z.area_on,
                z.area_reduction(),
                z.radius_off,
                z.radius_on,
                z.radius_reduction()
            );
        }
        s
    }

    /// Everything as JSON: settings, inputs, and per frequency the points (`[re, im]`) of the plant,
    /// the compensated plant and the linear twin, with their sizes in both planes.
    pub fn to_json(&self) -> serde_json::Value {
        use serde_json::json;
        let pts =
            |set: &[Vec<Complex<f64>>], k: usize| -> Vec<[f64; 2]> { set.iter().map(|r| [r[k].re, r[k].im]).collect() };
        let (cx, nx) = (self.sizes(Plane::Complex), self.sizes(Plane::Nichols));
        let sizes = |z: &TemplateSize| {
            json!({"area_off": z.area_off, "area_on": z.area_on, "radius_off": z.radius_off, "radius_on": z.radius_on,
                   "area_reduction_pct": z.area_reduction(), "radius_reduction_pct": z.radius_reduction()})
        };
        let freqs: Vec<_> = (0..self.omegas.len())
            .map(|k| {
                json!({
                    "omega": self.omegas[k],
                    "plant": pts(&self.plant, k),
                    "compensated": pts(&self.compensated, k),
                    "linear": pts(&self.linear, k),
                    "complex": sizes(&cx[k]),
                    "nichols": sizes(&nx[k]),
                })
            })
            .collect();
        json!({
            "output": self.settings.output.name(),
            "fs": self.settings.fs,
            "samples": self.settings.samples,
            "nfft": self.settings.nfft,
            "method": self.settings.method.name(),
            "torque_limits": self.settings.torque_limits.map(|(a, b)| [a, b]),
            "omega_b": self.omega_b,
            "inputs": self.inputs.iter().map(|&(a, z, w)| json!({"amplitude": a, "zeta": z, "omega_n": w})).collect::<Vec<_>>(),
            "planes": {"complex": "real × imaginary part of the response", "nichols": "phase [deg] × magnitude [dB], 1 deg ≙ 1 dB"},
            "frequencies": freqs,
        })
    }
}

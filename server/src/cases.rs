//! The named open-loop validation cases shared by the accuracy tests, the accuracy table and the
//! benchmarks: the paper's tip-ins and a drive → coast → drive sequence through the backlash gap.

use crate::input::InputProfile;
use crate::model::ModelKind;

/// One validation case.
#[derive(Clone, Debug, PartialEq)]
pub struct Case {
    pub name: &'static str,
    pub kind: ModelKind,
    pub input: InputProfile,
    /// Simulated time [s].
    pub duration: f64,
}

/// Engine torque of the gap-crossing case: drive at 80 N·m, tip-out to −60 N·m at 1.5 s (the
/// backlash crosses to the coast side), tip-in to 120 N·m at 3 s (coast side back to drive side).
pub fn tip_out_tip_in() -> InputProfile {
    InputProfile::Table(vec![(0.0, 80.0), (1.5, -60.0), (3.0, 120.0)])
}

/// A square wave of ±25 N·m with a 0.2 s period from rest: the backlash rattles through the gap
/// and the clutch through its first stage twice per period (a stress case for switch location).
pub fn lash_chatter() -> InputProfile {
    InputProfile::Table((0..25).map(|k| (0.2 * k as f64, 25.0)).flat_map(|(t, a)| [(t, a), (t + 0.1, -a)]).collect())
}

/// The paper's 50/100/400 N·m step tip-ins from rest on both twins, the gap crossing and the
/// chatter on both.
pub fn validation_cases() -> Vec<Case> {
    let mut out = Vec::new();
    for kind in [ModelKind::Nonlinear, ModelKind::Linear] {
        for (name, te) in [("tip-in 50", 50.0), ("tip-in 100", 100.0), ("tip-in 400", 400.0)] {
            out.push(Case { name, kind, input: InputProfile::Step { from: 0.0, to: te, onset: 0.0 }, duration: 5.0 });
        }
        out.push(Case { name: "tip-out/tip-in", kind, input: tip_out_tip_in(), duration: 5.0 });
        out.push(Case { name: "lash chatter", kind, input: lash_chatter(), duration: 5.0 });
    }
    out
}

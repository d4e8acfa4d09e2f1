//! The frequency-response estimator against ground truth: on the linear twin, whose exact FRF
//! follows from its state-space matrices, the default estimator must agree within 2 % in
//! magnitude and 2° in phase at every design frequency for every input of the paper's set.

use driveline::ident::{FrfMethod, frf};
use driveline::input::InputProfile;
use driveline::linear::StateSpace;
use driveline::model::{Driveline, ModelKind, State, idx};
use driveline::params::DrivelineParams;
use driveline::sim::{SimConfig, simulate};
use nalgebra::Complex;

const DESIGN: [f64; 8] = [0.5, 1.0, 2.0, 5.0, 12.0, 15.0, 18.0, 20.0];

/// The paper's typical inputs on a 3 × 3 × 3 grid of amplitude, ζ and ωn.
fn inputs() -> Vec<InputProfile> {
    let mut out = Vec::new();
    for to in [100.0, 250.0, 400.0] {
        for zeta in [0.5912, 0.9, 1.2] {
            for omega_n in [2.6667, 3.0, 3.3832] {
                out.push(InputProfile::Filtered { from: 0.0, to, onset: 0.0, zeta, omega_n });
            }
        }
    }
    out
}

/// (worst magnitude error [fraction], worst phase error [deg]) of `method` over the input set.
fn worst_error(method: FrfMethod, params: DrivelineParams) -> (f64, f64) {
    let model = Driveline::new(params, ModelKind::Linear).unwrap();
    let ss = StateSpace::linearise(&model, &State::zeros());
    let mut c = State::zeros();
    c[idx::WHEEL_SPEED] = 1.0;
    let exact: Vec<Complex<f64>> = DESIGN.iter().map(|&w| ss.frequency_response(&c, w).unwrap()).collect();
    let (mut em, mut ep) = (0.0f64, 0.0f64);
    for input in inputs() {
        // 50 Hz, N = 2500 samples.
        let cfg = SimConfig { params, kind: ModelKind::Linear, duration: 49.98, rate: 50.0, ..Default::default() };
        let tr = simulate(&cfg, &input).unwrap();
        let (u, y) = (tr.column("te").unwrap(), tr.column("wheel_speed").unwrap());
        assert_eq!(u.len(), 2500);
        let est = frf(&u, &y, 50.0, &DESIGN, 4096, method).unwrap();
        for (g, e) in est.iter().zip(&exact) {
            em = em.max((g.norm() / e.norm() - 1.0).abs());
            ep = ep.max((g / e).arg().to_degrees().abs());
        }
    }
    (em, ep)
}

#[test]
fn difference_estimator_matches_the_exact_frf() {
    // Drag off: the twin is then exactly linear. (With the default Cd the records reach speeds
    // where drag shifts the low-frequency gain; that is the plant, not the estimator.)
    let p = DrivelineParams { Cd: 0.0, ..Default::default() };
    let (em, ep) = worst_error(FrfMethod::Difference, p);
    eprintln!("difference estimator: magnitude {:.3} %, phase {ep:.4} deg", em * 100.0);
    assert!(em <= 0.02 && ep <= 2.0, "magnitude {em}, phase {ep}");
}

#[test]
fn literal_paper_recipe_misses_badly() {
    let p = DrivelineParams { Cd: 0.0, ..Default::default() };
    let (em, ep) = worst_error(FrfMethod::PaperHann, p);
    eprintln!("paper Hann recipe: magnitude {:.0} %, phase {ep:.1} deg", em * 100.0);
    assert!(em > 0.5, "the literal recipe was expected to fail on step responses: {em}");
}

//! The linearised twin's eigenvalues against DESIGN.md's list (paper parameters, at rest).

use driveline::linear::StateSpace;
use driveline::model::{Driveline, ModelKind, State};
use driveline::params::DrivelineParams;
use nalgebra::Complex;

#[test]
fn linear_twin_eigenvalues_match_the_design_list() {
    let m = Driveline::new(DrivelineParams::default(), ModelKind::Linear).unwrap();
    let ss = StateSpace::linearise(&m, &State::zeros());
    let got = ss.eigenvalues();
    // DESIGN.md: 0 (rigid body, absolute-angle form only), −0.86, −1.19 ± 10.6j (shuffle, 1.69 Hz,
    // ζ ≈ 0.11), −162, −52 ± 237j, −11 800.
    let want = [
        Complex::new(-0.86, 0.0),
        Complex::new(-1.19, 10.6),
        Complex::new(-1.19, -10.6),
        Complex::new(-162.0, 0.0),
        Complex::new(-52.0, 237.0),
        Complex::new(-52.0, -237.0),
        Complex::new(-11800.0, 0.0),
    ];
    assert_eq!(got.len(), want.len());
    for w in want {
        let nearest = got.iter().map(|g| (g - w).norm()).fold(f64::INFINITY, f64::min);
        assert!(nearest <= 0.01 * w.norm(), "no eigenvalue within 1 % of {w}: {got:?}");
    }
    // Shuffle mode: 1.69 Hz, damping ratio about 0.11.
    let shuffle = got.iter().find(|g| (g.im - 10.6).abs() < 1.0).unwrap();
    assert!((shuffle.norm() / (2.0 * std::f64::consts::PI) - 1.69).abs() < 0.02);
    assert!((-shuffle.re / shuffle.norm() - 0.11).abs() < 0.01);

    // With the wheel angle added the rigid-body mode appears as an exact zero.
    let full = ss.with_wheel_angle().complex_eigenvalues();
    let smallest = full.iter().map(|g| g.norm()).fold(f64::INFINITY, f64::min);
    assert!(smallest < 1e-9, "{full:?}");
}

#[test]
fn classic_rk4_stability_limit_is_about_0_235_ms() {
    // |R(hλ)| ≤ 1 for RK4 on the real axis needs h|λ| ≤ 2.785; for λ ≈ −11 800 s⁻¹ that is ≈ 0.236 ms.
    let m = Driveline::new(DrivelineParams::default(), ModelKind::Linear).unwrap();
    let ev = StateSpace::linearise(&m, &State::zeros()).eigenvalues();
    let fastest = ev.iter().map(|g| g.norm()).fold(0.0, f64::max);
    let h = 2.785 / fastest;
    assert!((h - 0.235e-3).abs() < 0.005e-3, "{h}");
}

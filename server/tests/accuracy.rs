//! The production integrator against the independent reference solution (separately written
//! absolute-angle equations, adaptive Dormand–Prince 5(4) with located kinks): the bound
//! is max |accel − accel_ref| ≤ 0.1 % of max |accel_ref| on the 1 kHz record.

use driveline::cases::{Case, validation_cases};
use driveline::integrator::Scheme;
use driveline::model::ModelKind;
use driveline::params::DrivelineParams;
use driveline::reference::{ReferenceOptions, ReferenceSample, reference_solution};
use driveline::sim::{SimConfig, simulate};

const BOUND: f64 = 1e-3;

fn reference(case: &Case, opt: ReferenceOptions) -> Vec<ReferenceSample> {
    let p = DrivelineParams::default();
    reference_solution(&p, case.kind, &case.input, case.duration, 1000.0, None, opt).unwrap().0
}

/// (accel error, jerk error), each relative to the reference's peak magnitude.
fn errors(case: &Case, scheme: Scheme, r: &[ReferenceSample]) -> (f64, f64) {
    let cfg = SimConfig { kind: case.kind, duration: case.duration, scheme, ..Default::default() };
    let tr = simulate(&cfg, &case.input).unwrap();
    let (a, j) = (tr.column("accel").unwrap(), tr.column("jerk").unwrap());
    assert_eq!(a.len(), r.len());
    let rel = |got: &[f64], want: &dyn Fn(&ReferenceSample) -> f64| {
        let peak = r.iter().map(|s| want(s).abs()).fold(0.0, f64::max);
        got.iter().zip(r).map(|(g, s)| (g - want(s)).abs()).fold(0.0, f64::max) / peak
    };
    (rel(&a, &|s| s.accel), rel(&j, &|s| s.jerk))
}

#[test]
fn default_scheme_meets_the_bound_on_every_case() {
    for case in validation_cases() {
        let r = reference(&case, ReferenceOptions::default());
        let (ea, ej) = errors(&case, Scheme::default(), &r);
        eprintln!("{} {:?}: accel {ea:.2e}, jerk {ej:.2e}", case.name, case.kind);
        assert!(ea <= BOUND, "{} {:?}: accel error {ea:.3e} of peak", case.name, case.kind);
        // The analytic jerk is as accurate (it is a function of the state).
        assert!(ej <= BOUND, "{} {:?}: jerk error {ej:.3e} of peak", case.name, case.kind);
    }
}

#[test]
fn longest_substep_still_meets_the_bound() {
    // One substep per 10 ms control period: switches are located, so only drag limits accuracy.
    for case in validation_cases().into_iter().filter(|c| c.kind == ModelKind::Nonlinear) {
        let r = reference(&case, ReferenceOptions::default());
        let cfg = SimConfig {
            duration: case.duration,
            rate: 100.0,
            scheme: Scheme::Exact { substep: 0.01 },
            ..Default::default()
        };
        let a = simulate(&cfg, &case.input).unwrap().column("accel").unwrap();
        let peak = r.iter().map(|s| s.accel.abs()).fold(0.0, f64::max);
        let err = a.iter().enumerate().map(|(i, v)| (v - r[10 * i].accel).abs()).fold(0.0, f64::max);
        assert!(err <= BOUND * peak, "{}: {:.3e}", case.name, err / peak);
    }
}

#[test]
fn switch_location_is_what_makes_it_accurate() {
    // Without locating the clutch/backlash switches, a 1 ms exact step misses the bound on the
    // chatter case: this test fails if event location silently stops working.
    let case =
        validation_cases().into_iter().find(|c| c.name == "lash chatter" && c.kind == ModelKind::Nonlinear).unwrap();
    let r = reference(&case, ReferenceOptions::default());
    let (with, _) = errors(&case, Scheme::Exact { substep: 1e-3 }, &r);
    let (without, _) = errors(&case, Scheme::ExactNoEvents { substep: 1e-3 }, &r);
    assert!(without > BOUND, "{without}");
    assert!(with < without * 1e-3, "{with} vs {without}");
}

#[test]
fn rk4_alternative_converges_to_the_same_answer() {
    let case =
        validation_cases().into_iter().find(|c| c.name == "tip-out/tip-in" && c.kind == ModelKind::Nonlinear).unwrap();
    let r = reference(&case, ReferenceOptions::default());
    let (e1, _) = errors(&case, Scheme::Rk4 { substep: 0.1e-3 }, &r);
    let (e2, _) = errors(&case, Scheme::Rk4 { substep: 0.05e-3 }, &r);
    assert!(e1 <= BOUND && e2 < e1, "{e1} {e2}");
}

#[test]
fn reference_is_converged() {
    // Tightening the reference tolerance tenfold moves it far less than the bound.
    let case =
        validation_cases().into_iter().find(|c| c.name == "tip-out/tip-in" && c.kind == ModelKind::Nonlinear).unwrap();
    let a = reference(&case, ReferenceOptions::default());
    let b = reference(&case, ReferenceOptions { rtol: 1e-12, atol: 1e-13 });
    let peak = b.iter().map(|s| s.accel.abs()).fold(0.0, f64::max);
    let diff = a.iter().zip(&b).map(|(x, y)| (x.accel - y.accel).abs()).fold(0.0, f64::max);
    assert!(diff <= 1e-3 * BOUND * peak, "{}", diff / peak);
}

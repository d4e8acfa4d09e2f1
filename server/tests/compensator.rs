//! The inverse-simulation compensator: the nonlinear plant behind it follows the linear twin more
//! closely in every study case, shrinks the identified templates over the crossover range, passes a
//! settled command through, and respects the torque limits.

use driveline::compensator::study::{run_study, study_inputs, template_study};
use driveline::compensator::{Compensator, CompensatorConfig, DEFAULT_OMEGA_B};
use driveline::integrator::{Integrator, PiecewiseExact};
use driveline::model::{Driveline, ModelKind, State};
use driveline::params::DrivelineParams;
use driveline::steady::steady_state;
use driveline::templates::{IdentSettings, Plane, paper_inputs};

#[test]
fn closer_to_the_linear_twin_in_every_case() {
    let inputs = study_inputs();
    let groups: Vec<&str> = inputs.iter().map(|i| i.group).collect();
    for g in ["paper tip-in", "typical input", "gap crossing"] {
        assert!(groups.contains(&g), "{g} missing from the study");
    }
    assert_eq!(inputs.iter().filter(|i| i.group == "typical input").count(), 36);
    let rows = run_study(&DrivelineParams::default(), CompensatorConfig::default(), &inputs).unwrap();
    for r in &rows {
        assert!(r.rms_on < r.rms_off, "{}: {} with vs {} without", r.name, r.rms_on, r.rms_off);
    }
    // Where the engine has headroom the improvement is large, not marginal.
    let light = rows.iter().find(|r| r.name.starts_with("step 50")).unwrap();
    assert!(light.ratio() < 0.3, "50 N·m tip-in: ratio {}", light.ratio());
    for r in rows.iter().filter(|r| r.group == "typical input") {
        assert!(r.ratio() < 0.1, "{}: ratio {}", r.name, r.ratio());
    }
}

#[test]
fn templates_shrink_over_the_crossover_range() {
    let freqs = vec![0.5, 1.0, 2.0, 5.0, 12.0, 15.0, 18.0, 20.0];
    let study = template_study(
        &DrivelineParams::default(),
        CompensatorConfig::default(),
        paper_inputs(3),
        freqs,
        IdentSettings::default(),
    )
    .unwrap();
    assert_eq!(study.plant.len(), 27);
    for plane in [Plane::Nichols, Plane::Complex] {
        for z in study.sizes(plane).iter().filter(|z| (1.0..=15.0).contains(&z.omega)) {
            assert!(z.area_on < z.area_off, "{plane:?} {} rad/s: area {} vs {}", z.omega, z.area_on, z.area_off);
            assert!(
                z.radius_on < z.radius_off,
                "{plane:?} {} rad/s: radius {} vs {}",
                z.omega,
                z.radius_on,
                z.radius_off
            );
        }
    }
    // The compensated plant's equivalent is close to the linear twin's where it matters.
    for (k, &w) in study.omegas.iter().enumerate().filter(|(_, w)| **w <= 12.0) {
        for (on, lin) in study.compensated.iter().zip(&study.linear) {
            let db = 20.0 * (on[k].norm() / lin[k].norm()).log10();
            assert!(db.abs() < 0.5, "{w} rad/s: {db} dB from the linear twin");
        }
    }
    let json = study.to_json();
    assert_eq!(json["frequencies"].as_array().unwrap().len(), 8);
    assert_eq!(json["frequencies"][0]["plant"].as_array().unwrap().len(), 27);
}

#[test]
fn a_settled_command_passes_through() {
    let p = DrivelineParams::default();
    let comp = Compensator::new(p, CompensatorConfig::default(), 1e-3).unwrap();
    let plant = PiecewiseExact::new(Driveline::new(p, ModelKind::Nonlinear).unwrap(), 1e-3);
    // At rest with no command there is nothing to do.
    let s = comp.start(&State::zeros());
    assert_eq!(comp.torque(&s, 0.0), 0.0);
    // In drive-side equilibrium the twin transmits the same torque: the command passes unchanged.
    for te in [30.0, 150.0] {
        let x = steady_state(plant.model(), te).unwrap();
        let s = comp.start(&x);
        assert!((comp.demand(&s, te) - te).abs() < 1e-6 * te, "{te}: {}", comp.demand(&s, te));
    }
    // After a tip-in the plant transmits the twin's torque; the applied torque returns to the
    // command up to the damping of the speed the gap crossing cost (which decays only slowly).
    let mut x = State::zeros();
    let mut s = comp.start(&x);
    let mut te = 0.0;
    for _ in 0..6000 {
        te = comp.torque(&s, 120.0);
        plant.advance(&mut x, 1e-3, te);
        comp.advance(&mut s, 1e-3, 120.0, te);
    }
    assert!((te - 120.0).abs() < 2.0, "settled torque {te}");
    let m = comp.model();
    let lin = m.twin(ModelKind::Linear);
    let (t_plant, t_twin) = (m.backlash.torque(x[1]), lin.backlash.torque(s.twin[1]));
    assert!((t_plant - t_twin).abs() < 1e-3 * t_twin, "backlash torque {t_plant} vs twin {t_twin}");
    assert_eq!(s.model, x, "the internal model of the nominal plant is the plant");
}

#[test]
fn output_stays_within_the_limits_and_bad_settings_are_errors() {
    let p = DrivelineParams::default();
    let comp = Compensator::new(p, CompensatorConfig::new(DEFAULT_OMEGA_B, (-50.0, 80.0)).unwrap(), 1e-3).unwrap();
    let mut x = State::zeros();
    let mut s = comp.start(&x);
    let plant = PiecewiseExact::new(Driveline::new(p, ModelKind::Nonlinear).unwrap(), 1e-3);
    for k in 0..3000 {
        let u = if (k / 300) % 2 == 0 { 300.0 } else { -300.0 };
        let te = comp.torque(&s, u);
        assert!((-50.0..=80.0).contains(&te), "{te}");
        assert!(comp.demand(&s, u).is_finite());
        plant.advance(&mut x, 1e-3, te);
        comp.advance(&mut s, 1e-3, u, te);
    }
    assert!(x.iter().all(|v| v.is_finite()));
    for (wb, lim) in
        [(0.0, (-1.0, 1.0)), (f64::NAN, (-1.0, 1.0)), (10.0, (1.0, -1.0)), (10.0, (f64::NEG_INFINITY, 1.0))]
    {
        let e = CompensatorConfig::new(wb, lim).unwrap_err().to_string();
        assert!(e.contains("compensator"), "{e}");
    }
}

#[test]
fn commands_hovering_around_zero_do_not_rattle_the_lash() {
    use driveline::spring::Region;
    let p = DrivelineParams::default();
    let comp = Compensator::new(p, CompensatorConfig::default(), 1e-3).unwrap();
    let plant = PiecewiseExact::new(Driveline::new(p, ModelKind::Nonlinear).unwrap(), 1e-3);
    // ±0.2 N·m around zero (the twin's backlash torque stays within about ±7 N·m).
    let mut x = steady_state(plant.model(), 0.2).unwrap();
    let mut s = comp.start(&x);
    assert_eq!(s.side, Region::Upper);
    for k in 0..2000 {
        let u = if (k / 50) % 2 == 0 { 0.2 } else { -0.2 };
        let te = comp.torque(&s, u);
        assert!(te.abs() < 50.0, "step {k}: {te} N·m");
        plant.advance(&mut x, 1e-3, te);
        comp.advance(&mut s, 1e-3, u, te);
        assert_eq!(s.side, Region::Upper, "step {k}");
    }
    // A clear tip-out moves it across.
    for _ in 0..500 {
        let te = comp.torque(&s, -40.0);
        plant.advance(&mut x, 1e-3, te);
        comp.advance(&mut s, 1e-3, -40.0, te);
    }
    assert_eq!(s.side, Region::Lower);
}

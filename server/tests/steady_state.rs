//! Under a constant torque the driveline settles where the values derived by hand say.

use driveline::input::InputProfile;
use driveline::model::ModelKind;
use driveline::params::DrivelineParams;
use driveline::sim::{SimConfig, simulate};

#[test]
fn settles_at_the_hand_derived_equilibrium() {
    let p = DrivelineParams::default();
    for (kind, te) in [(ModelKind::Nonlinear, 100.0), (ModelKind::Nonlinear, -30.0), (ModelKind::Linear, 250.0)] {
        // All speeds equal the wheel speed through the ratio, so power balance gives
        // tr·Te = [(be + bt) tr² + bco + beq] ωw + ½ Cd ρ A rw³ ωw|ωw|.
        let b = (p.be + p.bt) * p.tr * p.tr + p.bco + p.beq;
        let c = 0.5 * p.Cd * p.rho * p.A * p.rw.powi(3);
        let d = p.tr * te;
        let w = d.signum() * (-b + (b * b + 4.0 * c * d.abs()).sqrt()) / (2.0 * c);
        // Torques each element carries at rest relative to each other (no damping across springs).
        let t_cl = te - p.be * p.tr * w;
        let t_ts = p.tr * (t_cl - p.bt * p.tr * w);
        let t_w = t_ts - p.bco * w;
        let (cl, bl) = match kind {
            ModelKind::Nonlinear => {
                // Both springs are beyond their first stage at these torques.
                assert!(t_cl.abs() > p.M1cl * p.alpha_cl && t_ts.abs() > p.M1bl * p.alpha_bl);
                let s = t_cl.signum();
                (
                    s * p.alpha_cl + (t_cl - s * p.M1cl * p.alpha_cl) / p.M2cl,
                    s * p.alpha_bl + (t_ts - s * p.M1bl * p.alpha_bl) / p.M2bl,
                )
            }
            ModelKind::Linear => (t_cl / p.Kcl, t_ts / p.Kbl),
        };
        let cfg = SimConfig { kind, duration: 40.0, rate: 10.0, ..Default::default() };
        let tr = simulate(&cfg, &InputProfile::Constant(te)).unwrap();
        let last = |n: &str| *tr.column(n).unwrap().last().unwrap();
        let close = |got: f64, want: f64, what: &str| {
            assert!((got - want).abs() <= 1e-7 * want.abs().max(1e-6), "{kind:?} {te}: {what} {got} vs {want}");
        };
        assert!(last("accel").abs() < 1e-9, "{}", last("accel"));
        close(last("wheel_speed"), w, "wheel speed");
        close(last("vehicle_speed"), p.rw * w, "vehicle speed");
        close(last("engine_speed"), p.tr * w, "engine speed");
        close(last("coupling_speed"), w, "coupling speed");
        close(last("clutch_twist"), cl, "clutch twist");
        close(last("backlash_twist"), bl, "backlash twist");
        close(last("shaft_twist"), t_w / p.Ks, "shaft twist");
        close(last("shaft_torque"), t_w, "shaft torque");
        // The library's own equilibrium agrees too.
        let m = driveline::model::Driveline::new(p, kind).unwrap();
        let x = driveline::steady::steady_state(&m, te).unwrap();
        close(x[driveline::model::idx::WHEEL_SPEED], w, "steady_state()");
        close(x[driveline::model::idx::BACKLASH_TWIST], bl, "steady_state() backlash");
    }
}

//! Equilibrium of the driveline under a constant engine torque.
//!
//! At steady state every speed is the same wheel speed reflected through the ratio
//! (`ωe = ωte = tr·ωw`, `ωco = ωw`) and the wheel speed balances the drive torque against every
//! damping reflected to the wheel plus drag: `tr·te = b_eq·ωw + Tl(ωw)` with
//! `b_eq = (be + bt)·tr² + bco + beq`. The twists follow from the torques each spring carries.

use crate::error::SimError;
use crate::model::{Driveline, State, idx};

/// Total viscous damping reflected to the wheel, `(be + bt) tr² + bco + beq` [N·m·s/rad].
pub fn reflected_damping(model: &Driveline) -> f64 {
    let p = &model.params;
    (p.be + p.bt) * p.tr * p.tr + p.bco + p.beq
}

/// The wheel speed [rad/s] at which `tr·te` is balanced by damping and drag.
pub fn steady_wheel_speed(model: &Driveline, te: f64) -> Result<f64, SimError> {
    let p = &model.params;
    let b = reflected_damping(model);
    let c = p.drag_coefficient();
    let drive = p.tr * te;
    if b == 0.0 && c == 0.0 {
        return if drive == 0.0 {
            Ok(0.0)
        } else {
            Err(SimError::Option { name: "te", message: "no equilibrium: the driveline has no damping or drag".into() })
        };
    }
    // Root of b ω + c ω|ω| = drive in the cancellation-free form 2D / (b + sqrt(b² + 4c|D|)).
    let w = 2.0 * drive.abs() / (b + (b * b + 4.0 * c * drive.abs()).sqrt());
    Ok(w.copysign(drive))
}

/// The full equilibrium state under constant `te` [N·m].
pub fn steady_state(model: &Driveline, te: f64) -> Result<State, SimError> {
    if !te.is_finite() {
        return Err(SimError::Option { name: "te", message: format!("torque {te} is not finite") });
    }
    let p = &model.params;
    let w = steady_wheel_speed(model, te)?;
    let we = p.tr * w;
    let t_cl = te - p.be * we;
    let t_ts = p.tr * (t_cl - p.bt * we);
    let t_w = t_ts - p.bco * w;
    let mut x = State::zeros();
    x[idx::CLUTCH_TWIST] = model.clutch.twist_for(t_cl);
    x[idx::BACKLASH_TWIST] = model.backlash.twist_for(t_ts);
    x[idx::SHAFT_TWIST] = t_w / p.Ks;
    x[idx::ENGINE_SPEED] = we;
    x[idx::TRANS_SPEED] = we;
    x[idx::COUPLING_SPEED] = w;
    x[idx::WHEEL_SPEED] = w;
    Ok(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelKind;
    use crate::params::DrivelineParams;

    #[test]
    fn equilibrium_has_zero_derivative() {
        for kind in [ModelKind::Nonlinear, ModelKind::Linear] {
            let m = Driveline::new(DrivelineParams::default(), kind).unwrap();
            for te in [-80.0, 0.0, 0.005, 50.0, 150.0, 400.0] {
                let x = steady_state(&m, te).unwrap();
                let f = m.derivative(&x, te);
                assert!(f.amax() < 1e-9, "{kind:?} te={te}: {f:?}");
            }
        }
    }
}

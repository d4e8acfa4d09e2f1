//! The rigid driveline: the same inertias and dampings reflected to the wheel, no compliance and
//! no lash. Its acceleration under the driver's demand is the smooth response an anti-jerk
//! controller aims for (the TipIn reference) and the baseline the shuffle is measured against.

use crate::model::Driveline;
use crate::steady::reflected_damping;

/// One-inertia model `J ω̇w = tr·te − b ωw − Tl(ωw)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidDriveline {
    /// `Jeq + Jco + (Je + Jt) tr²` [kg·m²].
    pub inertia: f64,
    /// `(be + bt) tr² + bco + beq` [N·m·s/rad].
    pub damping: f64,
    /// `½ Cd ρ A rw³` [N·m·s²/rad²].
    pub drag: f64,
    /// Gear ratio.
    pub tr: f64,
    /// Wheel radius [m].
    pub rw: f64,
    /// `1 / inertia`.
    inv_inertia: f64,
}

impl RigidDriveline {
    /// The rigid counterpart of `model`.
    pub fn of(model: &Driveline) -> Self {
        let p = &model.params;
        let inertia = p.Jeq + p.Jco + (p.Je + p.Jt) * p.tr * p.tr;
        Self {
            inertia,
            inv_inertia: 1.0 / inertia,
            damping: reflected_damping(model),
            drag: p.drag_coefficient(),
            tr: p.tr,
            rw: p.rw,
        }
    }

    /// `dωw/dt` [rad/s²].
    #[inline]
    pub fn wheel_accel(&self, omega_w: f64, te: f64) -> f64 {
        (self.tr * te - self.damping * omega_w - self.drag * omega_w * omega_w.abs()) * self.inv_inertia
    }

    /// Vehicle acceleration [m/s²].
    #[inline]
    pub fn accel(&self, omega_w: f64, te: f64) -> f64 {
        self.rw * self.wheel_accel(omega_w, te)
    }

    /// Advances the wheel speed by `dt` under held `te` (RK4 in substeps of at most 10 ms: the
    /// model's only time constant is about 1.2 s, so this is accurate to ~1e-10).
    #[inline]
    pub fn advance(&self, omega_w: &mut f64, dt: f64, te: f64) {
        let n = if dt <= 0.01 { 1 } else { crate::integrator::substeps(dt, 0.01) };
        let h = dt / n as f64;
        for _ in 0..n {
            let w = *omega_w;
            let k1 = self.wheel_accel(w, te);
            let k2 = self.wheel_accel(w + 0.5 * h * k1, te);
            let k3 = self.wheel_accel(w + 0.5 * h * k2, te);
            let k4 = self.wheel_accel(w + h * k3, te);
            *omega_w = w + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelKind;
    use crate::params::DrivelineParams;

    #[test]
    fn rigid_settles_at_the_compliant_equilibrium() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        let r = RigidDriveline::of(&m);
        let mut w = 0.0;
        for _ in 0..6000 {
            r.advance(&mut w, 0.01, 120.0);
        }
        let want = crate::steady::steady_wheel_speed(&m, 120.0).unwrap();
        assert!((w - want).abs() < 1e-9 * want, "{w} vs {want}");
        // Exponential approach without drag: ω(t) = ω∞ (1 − e^{−bt/J}).
        let r0 = RigidDriveline { drag: 0.0, ..r };
        let mut w = 0.0;
        r0.advance(&mut w, 1.0, 100.0);
        let winf = r0.tr * 100.0 / r0.damping;
        let exact = winf * (1.0 - (-r0.damping / r0.inertia).exp());
        assert!((w - exact).abs() < 1e-9 * exact);
    }
}

//! The rigid driveline: the same inertias and dampings reflected to the wheel, no compliance and
//! no lash. Its acceleration under the driver's demand is the smooth response an anti-jerk
//! controller aims for (the TipIn reference) and the baseline the shuffle is measured against.

use crate::lanes::Real;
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
        self.wheel_accel_of(omega_w, te)
    }

    /// Vehicle acceleration [m/s²].
    #[inline]
    pub fn accel(&self, omega_w: f64, te: f64) -> f64 {
        self.accel_of(omega_w, te)
    }

    /// [`RigidDriveline::wheel_accel`] of one instance or a lane vector of them.
    #[inline(always)]
    pub fn wheel_accel_of<T: Real>(&self, omega_w: T, te: T) -> T {
        let c = T::splat;
        (c(self.tr) * te - c(self.damping) * omega_w - c(self.drag) * omega_w * omega_w.abs()) * c(self.inv_inertia)
    }

    /// [`RigidDriveline::accel`] of one instance or a lane vector of them.
    #[inline(always)]
    pub fn accel_of<T: Real>(&self, omega_w: T, te: T) -> T {
        T::splat(self.rw) * self.wheel_accel_of(omega_w, te)
    }

    /// Advances the wheel speed by `dt` under held `te`, in steps of at most
    /// [`RigidStep::MAX_STEP`] (see [`RigidStep`] for the scheme and its error).
    #[inline]
    pub fn advance(&self, omega_w: &mut f64, dt: f64, te: f64) {
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        let n = crate::integrator::substeps(dt, RigidStep::MAX_STEP);
        let step = self.step(dt / n as f64);
        for _ in 0..n {
            step.apply(omega_w, te);
        }
    }

    /// The step of this model over `h` seconds.
    pub fn step(&self, h: f64) -> RigidStep {
        let lambda = self.damping * self.inv_inertia;
        // ∫₀ʰ e^{−λs} ds = (1 − e^{−λh}) / λ, written to keep its precision for small λh.
        let gamma = if lambda > 0.0 { -(-lambda * h).exp_m1() / lambda } else { h };
        RigidStep {
            decay: (-lambda * h).exp(),
            torque_gain: gamma * self.tr * self.inv_inertia,
            drag_gain: gamma * self.drag * self.inv_inertia,
        }
    }
}

/// One step of the rigid model over a fixed `h`: its linear part (torque and damping) exactly,
/// `ω ← e^{−λh} ω + Γ (tr·te − Tl)/J` with `λ = b/J`, `Γ = (1 − e^{−λh})/λ`, and the drag
/// `Tl = d ω|ω|` by the trapezoidal rule (predictor–corrector). The drag is the only nonlinearity
/// and is small (`d/J` ≈ 1e-4 s⁻¹ per rad/s), so the local error is O(h³ d/J): at h = 1 ms,
/// against an RK4 reference at 10 µs, the wheel speed stays within 4.6e-10 of its peak over
/// tip-ins, tip-outs and a speed reversal (the test holds it to 1e-9). The steady state is exact. Cheaper than RK4 (one drag
/// correction instead of four evaluations in a dependent chain): the batch's TipIn reference runs
/// it every substep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RigidStep {
    decay: f64,
    torque_gain: f64,
    drag_gain: f64,
}

impl RigidStep {
    /// The longest step [`RigidDriveline::advance`] takes [s].
    pub const MAX_STEP: f64 = 1e-3;

    /// Advances the wheel speed `omega_w` by one step under held `te`.
    #[inline]
    pub fn apply(&self, omega_w: &mut f64, te: f64) {
        self.apply_to(omega_w, te);
    }

    /// [`RigidStep::apply`] to one instance or a lane vector of them.
    #[inline(always)]
    pub fn apply_to<T: Real>(&self, omega_w: &mut T, te: T) {
        let c = T::splat;
        let w = *omega_w;
        let q0 = w * w.abs();
        let pred = c(self.decay) * w + c(self.torque_gain) * te - c(self.drag_gain) * q0;
        *omega_w = pred - c(0.5) * c(self.drag_gain) * (pred * pred.abs() - q0);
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

    /// RK4 at `h` (the reference, at a step where its error is far below the bound).
    fn rk4(r: &RigidDriveline, w: &mut f64, dt: f64, te: f64, h: f64) {
        let n = (dt / h).round() as usize;
        for _ in 0..n {
            let x = *w;
            let k1 = r.wheel_accel(x, te);
            let k2 = r.wheel_accel(x + 0.5 * h * k1, te);
            let k3 = r.wheel_accel(x + 0.5 * h * k2, te);
            let k4 = r.wheel_accel(x + h * k3, te);
            *w = x + h / 6.0 * (k1 + 2.0 * (k2 + k3) + k4);
        }
    }

    #[test]
    fn rigid_step_error_against_a_tight_reference() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        let r = RigidDriveline::of(&m);
        // Tip-in to full torque, tip-out to overrun, a reversal to negative speed and back: 1 ms
        // steps (the batch's substep) against RK4 at 10 µs, each piece 3 s.
        let step = r.step(1e-3);
        let (mut a, mut b, mut peak, mut worst) = (0.0f64, 0.0f64, 0.0f64, 0.0f64);
        for te in [400.0, -100.0, -400.0, 250.0] {
            for _ in 0..3000 {
                step.apply(&mut a, te);
                rk4(&r, &mut b, 1e-3, te, 1e-5);
                peak = peak.max(b.abs());
                worst = worst.max((a - b).abs());
            }
        }
        assert!(peak > 20.0, "the test must reach driving speeds ({peak} rad/s)");
        eprintln!("rigid step: worst error {worst:e} rad/s, peak {peak} rad/s");
        assert!(worst <= 1e-9 * peak, "error {worst:e} rad/s against a peak of {peak} rad/s");
        // `advance` over a 10 ms control period takes ten such steps.
        let (mut c, mut d) = (3.0, 3.0);
        r.advance(&mut c, 0.01, 150.0);
        for _ in 0..10 {
            step.apply(&mut d, 150.0);
        }
        assert_eq!(c, d);
    }
}

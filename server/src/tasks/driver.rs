//! The SpeedTracking driver model: the engine-torque demand a human driver gives to follow the
//! speed reference, which `PassThrough` applies and every controller may correct.
//!
//! - v0: the rigid driveline's feedforward plus 100 N·m per m/s of measured speed error, straight
//!   to the engine. That loop is unstable for part of the robust family (below about 0.9× Jeq it
//!   locks into a lash/shuffle limit cycle of 2–3 g).
//! - v1: the driver's command (feedforward previewed by the pedal's lag, plus 80 N·m per m/s)
//!   passes through the paper's pedal dynamics `ωn²/(s² + 2ζωn s + ωn²)` (ζ = 1, ωn = 3 rad/s,
//!   inside the paper's ranges) before it becomes the engine demand. The gain is chosen by the
//!   analysis of `python -m driveline_agents.driver` (the loop over the robust family's linear
//!   templates with the delay and lag): gain margin ≥ 9.7 dB and phase margin ≥ 70° over the
//!   whole family, with a crossover of 1.1–1.4 rad/s, well below the shuffle at ~10 rad/s.

use nalgebra::Matrix3;

use crate::rigid::RigidDriveline;

use super::SpeedProfile;

/// The paper's pedal filter in the driver's loop.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pedal {
    /// Damping ratio ζ.
    pub zeta: f64,
    /// Natural frequency ωn [rad/s].
    pub omega_n: f64,
}

/// A SpeedTracking driver: `command = feedforward(t + preview) + gain · (v_ref(t) − v_measured)`,
/// clipped to the engine's limits, then through the pedal (if any) to the engine demand.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct DriverModel {
    /// Proportional gain on the measured speed error [N·m per m/s].
    pub gain: f64,
    /// The pedal dynamics between the driver's command and the engine demand (v0: none).
    pub pedal: Option<Pedal>,
    /// How far ahead the driver reads the reference for the feedforward [s]: the pedal's
    /// low-frequency lag `2ζ/ωn`, so that the demand's feedforward arrives in time.
    pub preview: f64,
}

/// The driver of `SpeedTracking-v0` and `SpeedTrackingRobust-v0`.
pub const DRIVER_V0: DriverModel = DriverModel { gain: 100.0, pedal: None, preview: 0.0 };
/// The driver of `SpeedTracking-v1` and `SpeedTrackingRobust-v1`.
pub const DRIVER_V1: DriverModel =
    DriverModel { gain: 80.0, pedal: Some(Pedal { zeta: 1.0, omega_n: 3.0 }), preview: 2.0 * 1.0 / 3.0 };

impl DriverModel {
    /// The driver's command [N·m] at time `t` for a measured vehicle speed `v`, before the pedal
    /// (not clipped).
    #[inline]
    pub fn command(&self, profile: &SpeedProfile, rigid: &RigidDriveline, t: f64, v: f64) -> f64 {
        profile.feedforward(rigid, t + self.preview) + self.gain * (profile.value(t) - v)
    }

    /// The spec's description of the driver (JSON).
    pub fn to_json(&self) -> serde_json::Value {
        serde_json::json!({
            "gain": self.gain,
            "pedal": self.pedal.map(|p| serde_json::json!({"zeta": p.zeta, "omega_n": p.omega_n})),
            "preview": self.preview,
        })
    }
}

/// The pedal's state between control periods: the demand it gives now [N·m] and its rate [N·m/s].
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PedalFilterState {
    pub y: f64,
    pub dy: f64,
}

/// The pedal's exact transition over one control period with the driver's command held over it
/// (zero-order hold: the driver acts at the control rate).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PedalFilter {
    /// `[[φ11, φ12, γ1], [φ21, φ22, γ2]]`.
    m: [[f64; 3]; 2],
}

impl PedalFilter {
    pub fn new(pedal: Pedal, period: f64) -> Self {
        let w = pedal.omega_n;
        // The augmented matrix [[A, b], [0, 0]] · period; its exponential holds Φ and Γ.
        #[rustfmt::skip]
        let a = Matrix3::new(
            0.0, 1.0, 0.0,
            -w * w, -2.0 * pedal.zeta * w, w * w,
            0.0, 0.0, 0.0,
        );
        let e = (a * period).exp();
        Self { m: [[e[(0, 0)], e[(0, 1)], e[(0, 2)]], [e[(1, 0)], e[(1, 1)], e[(1, 2)]]] }
    }

    /// The state one period on under command `u`.
    #[inline]
    pub fn advance(&self, s: PedalFilterState, u: f64) -> PedalFilterState {
        let m = &self.m;
        PedalFilterState {
            y: m[0][0] * s.y + m[0][1] * s.dy + m[0][2] * u,
            dy: m[1][0] * s.y + m[1][1] * s.dy + m[1][2] * u,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pedal_filter_follows_the_step_response() {
        // A held command of 100 N·m from rest: y(t) = 100 (1 − (1 + ωn t) e^{−ωn t}) for ζ = 1.
        let pedal = DRIVER_V1.pedal.unwrap();
        let f = PedalFilter::new(pedal, 0.01);
        let mut s = PedalFilterState::default();
        for k in 1..=300 {
            s = f.advance(s, 100.0);
            let t = k as f64 * 0.01;
            let w = pedal.omega_n;
            let want = 100.0 * (1.0 - (1.0 + w * t) * (-w * t).exp());
            assert!((s.y - want).abs() < 1e-9, "t={t}: {} vs {want}", s.y);
        }
    }

    #[test]
    fn v1_preview_is_the_pedal_lag() {
        let p = DRIVER_V1.pedal.unwrap();
        assert!((DRIVER_V1.preview - 2.0 * p.zeta / p.omega_n).abs() < 1e-15);
    }
}

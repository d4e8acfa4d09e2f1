//! The plant equations (paper eqs. 1–13): the four-inertia driveline in twist/speed coordinates.
//!
//! Absolute angles grow without bound (the rigid-body mode), so the state holds the three twists
//! and the four speeds. The nonlinear model and its linearised twin share every equation; they
//! differ only in the clutch and backlash [`SpringLaw`]s.

use nalgebra::{SMatrix, SVector};

use crate::error::ParamError;
use crate::lanes::Real;
use crate::params::DrivelineParams;
use crate::spring::{Region, SpringLaw};

/// Number of state variables.
pub const NX: usize = 7;
/// A state vector; index it with the constants of [`idx`].
pub type State = SVector<f64, NX>;
/// A system matrix of the affine form.
pub type Matrix = SMatrix<f64, NX, NX>;

/// Positions of the state variables in a [`State`].
pub mod idx {
    /// Clutch twist `Δθcl = θe − θte` [rad].
    pub const CLUTCH_TWIST: usize = 0;
    /// Backlash twist `Δθbl = θte/tr − θco` [rad].
    pub const BACKLASH_TWIST: usize = 1;
    /// Drive-shaft twist `θco − θw` [rad].
    pub const SHAFT_TWIST: usize = 2;
    /// Engine speed ωe [rad/s].
    pub const ENGINE_SPEED: usize = 3;
    /// Transmission (engine side) speed ωte [rad/s].
    pub const TRANS_SPEED: usize = 4;
    /// Coupling speed ωco [rad/s].
    pub const COUPLING_SPEED: usize = 5;
    /// Wheel speed ωw [rad/s].
    pub const WHEEL_SPEED: usize = 6;
}
use idx::*;

/// Which twin of the plant.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Default)]
pub enum ModelKind {
    /// Two-stage clutch spring and backlash (eqs. 1–11).
    #[default]
    Nonlinear,
    /// Linear clutch `Kcl` and backlash `Kbl` springs (eqs. 12–13); everything else identical.
    Linear,
}

/// The pair of spring regions that selects one affine piece of the dynamics.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct Mode {
    pub clutch: Region,
    pub backlash: Region,
}

impl Mode {
    /// Number of distinct modes.
    pub const COUNT: usize = 9;

    /// A dense index in `0..Mode::COUNT`.
    #[inline]
    pub fn index(self) -> usize {
        Self::index_of(self.clutch as usize, self.backlash as usize)
    }

    /// [`Mode::index`] of the regions with these indices (`Region as usize`).
    #[inline(always)]
    pub fn index_of(clutch: usize, backlash: usize) -> usize {
        3 * clutch + backlash
    }
}

/// Signals derived from a state, all in SI units.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Outputs<T = f64> {
    /// Vehicle acceleration `rw·dωw/dt` [m/s²].
    pub accel: T,
    /// Vehicle jerk `rw·d²ωw/dt²` [m/s³], analytic.
    pub jerk: T,
    /// Vehicle speed `rw·ωw` [m/s].
    pub vehicle_speed: T,
    /// Drive-shaft torque `Tw` [N·m].
    pub shaft_torque: T,
}

/// The driveline plant: parameters plus the two spring laws that make it nonlinear or linear.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Driveline {
    pub params: DrivelineParams,
    pub kind: ModelKind,
    pub clutch: SpringLaw,
    pub backlash: SpringLaw,
    /// Derived constants of the hot paths: the drag factor `½ Cd ρ A rw³` and `1/Jeq`, `1/Jco`.
    drag: f64,
    inv_jeq: f64,
    inv_jco: f64,
}

impl Driveline {
    /// Validates `params` and builds the chosen twin.
    pub fn new(params: DrivelineParams, kind: ModelKind) -> Result<Self, ParamError> {
        params.validate()?;
        let p = &params;
        let (clutch, backlash) = match kind {
            ModelKind::Nonlinear => (
                SpringLaw::TwoStage { m1: p.M1cl, m2: p.M2cl, alpha: p.alpha_cl },
                SpringLaw::TwoStage { m1: p.M1bl, m2: p.M2bl, alpha: p.alpha_bl },
            ),
            ModelKind::Linear => (SpringLaw::Linear { k: p.Kcl }, SpringLaw::Linear { k: p.Kbl }),
        };
        let (drag, inv_jeq, inv_jco) = (p.drag_coefficient(), 1.0 / p.Jeq, 1.0 / p.Jco);
        Ok(Self { params, kind, clutch, backlash, drag, inv_jeq, inv_jco })
    }

    /// The drag factor `½ Cd ρ A rw³` [N·m·s²/rad²].
    #[inline]
    pub fn drag_coefficient(&self) -> f64 {
        self.drag
    }

    /// The same plant's other twin.
    pub fn twin(&self, kind: ModelKind) -> Self {
        // Parameters were validated when `self` was built.
        Self::new(self.params, kind).unwrap_or(*self)
    }

    /// The spring regions the state lies in.
    #[inline]
    pub fn mode_of(&self, x: &State) -> Mode {
        Mode { clutch: self.clutch.region(x[CLUTCH_TWIST]), backlash: self.backlash.region(x[BACKLASH_TWIST]) }
    }

    /// `mode_of(x).index()` from the two twists alone, without branches (see
    /// [`SpringLaw::region_index`]).
    #[inline(always)]
    pub fn mode_index(&self, clutch_twist: f64, backlash_twist: f64) -> usize {
        Mode::index_of(self.clutch.region_index(clutch_twist), self.backlash.region_index(backlash_twist))
    }

    /// Every mode this twin can be in.
    pub fn modes(&self) -> Vec<Mode> {
        let mut out = Vec::new();
        for &clutch in self.clutch.regions() {
            for &backlash in self.backlash.regions() {
                out.push(Mode { clutch, backlash });
            }
        }
        out
    }

    /// `dx/dt` at state `x` under engine torque `te` [N·m], straight from eqs. (1)–(11).
    #[inline]
    pub fn derivative(&self, x: &State, te: f64) -> State {
        State::from(self.derivative_of(&x.data.0[0], te))
    }

    /// [`Driveline::derivative`] of one state or of a lane vector of them.
    #[inline(always)]
    pub fn derivative_of<T: Real>(&self, x: &[T; NX], te: T) -> [T; NX] {
        let p = &self.params;
        let c = T::splat;
        let t_cl = c(p.Ccl) * (x[ENGINE_SPEED] - x[TRANS_SPEED]) + self.clutch.torque_of(x[CLUTCH_TWIST]);
        let t_ts = self.backlash.torque_of(x[BACKLASH_TWIST]);
        let t_w = c(p.Cs) * (x[COUPLING_SPEED] - x[WHEEL_SPEED]) + c(p.Ks) * x[SHAFT_TWIST];
        // `DrivelineParams::drag_torque`, in its order.
        let w = x[WHEEL_SPEED];
        let t_l = c(self.drag) * w * w.abs();
        [
            x[ENGINE_SPEED] - x[TRANS_SPEED],
            x[TRANS_SPEED] / c(p.tr) - x[COUPLING_SPEED],
            x[COUPLING_SPEED] - x[WHEEL_SPEED],
            (te - t_cl - c(p.be) * x[ENGINE_SPEED]) / c(p.Je),
            (t_cl - t_ts / c(p.tr) - c(p.bt) * x[TRANS_SPEED]) / c(p.Jt),
            (t_ts - t_w - c(p.bco) * x[COUPLING_SPEED]) / c(p.Jco),
            (t_w - t_l - c(p.beq) * x[WHEEL_SPEED]) / c(p.Jeq),
        ]
    }

    /// The affine piece of the dynamics in `mode`, without drag:
    /// `dx/dt = A x + c + b·te − d·Tl(ωw)` with `(A, c)` returned here and `b`, `d` from
    /// [`Driveline::torque_input`] and [`Driveline::drag_input`].
    pub fn affine(&self, mode: Mode) -> (Matrix, State) {
        let p = &self.params;
        let (kcl, ccl) = self.clutch.affine(mode.clutch);
        let (kbl, cbl) = self.backlash.affine(mode.backlash);
        let mut a = Matrix::zeros();
        a[(CLUTCH_TWIST, ENGINE_SPEED)] = 1.0;
        a[(CLUTCH_TWIST, TRANS_SPEED)] = -1.0;
        a[(BACKLASH_TWIST, TRANS_SPEED)] = 1.0 / p.tr;
        a[(BACKLASH_TWIST, COUPLING_SPEED)] = -1.0;
        a[(SHAFT_TWIST, COUPLING_SPEED)] = 1.0;
        a[(SHAFT_TWIST, WHEEL_SPEED)] = -1.0;

        a[(ENGINE_SPEED, CLUTCH_TWIST)] = -kcl / p.Je;
        a[(ENGINE_SPEED, ENGINE_SPEED)] = -(p.Ccl + p.be) / p.Je;
        a[(ENGINE_SPEED, TRANS_SPEED)] = p.Ccl / p.Je;

        a[(TRANS_SPEED, CLUTCH_TWIST)] = kcl / p.Jt;
        a[(TRANS_SPEED, BACKLASH_TWIST)] = -kbl / (p.tr * p.Jt);
        a[(TRANS_SPEED, ENGINE_SPEED)] = p.Ccl / p.Jt;
        a[(TRANS_SPEED, TRANS_SPEED)] = -(p.Ccl + p.bt) / p.Jt;

        a[(COUPLING_SPEED, BACKLASH_TWIST)] = kbl / p.Jco;
        a[(COUPLING_SPEED, SHAFT_TWIST)] = -p.Ks / p.Jco;
        a[(COUPLING_SPEED, COUPLING_SPEED)] = -(p.Cs + p.bco) / p.Jco;
        a[(COUPLING_SPEED, WHEEL_SPEED)] = p.Cs / p.Jco;

        a[(WHEEL_SPEED, SHAFT_TWIST)] = p.Ks / p.Jeq;
        a[(WHEEL_SPEED, COUPLING_SPEED)] = p.Cs / p.Jeq;
        a[(WHEEL_SPEED, WHEEL_SPEED)] = -(p.Cs + p.beq) / p.Jeq;

        let mut c = State::zeros();
        c[ENGINE_SPEED] = -ccl / p.Je;
        c[TRANS_SPEED] = (ccl - cbl / p.tr) / p.Jt;
        c[COUPLING_SPEED] = cbl / p.Jco;
        (a, c)
    }

    /// `b`: how engine torque enters, `dx/dt += b·te`.
    pub fn torque_input(&self) -> State {
        let mut b = State::zeros();
        b[ENGINE_SPEED] = 1.0 / self.params.Je;
        b
    }

    /// `d`: how drag enters, `dx/dt −= d·Tl(ωw)`.
    pub fn drag_input(&self) -> State {
        let mut d = State::zeros();
        d[WHEEL_SPEED] = 1.0 / self.params.Jeq;
        d
    }

    /// Acceleration, jerk, speed and shaft torque at state `x` (they do not depend on `te`:
    /// engine torque reaches the wheel only through the springs).
    #[inline]
    pub fn outputs(&self, x: &State) -> Outputs {
        self.outputs_of(&x.data.0[0])
    }

    /// [`Driveline::outputs`] of one state or of a lane vector of them.
    #[inline(always)]
    pub fn outputs_of<T: Real>(&self, x: &[T; NX]) -> Outputs<T> {
        let p = &self.params;
        let c = T::splat;
        let w = x[WHEEL_SPEED];
        let t_ts = self.backlash.torque_of(x[BACKLASH_TWIST]);
        let rel = x[COUPLING_SPEED] - w;
        let t_w = c(p.Cs) * rel + c(p.Ks) * x[SHAFT_TWIST];
        let dw = (t_w - c(self.drag) * w * w.abs() - c(p.beq) * w) * c(self.inv_jeq);
        let dco = (t_ts - t_w - c(p.bco) * x[COUPLING_SPEED]) * c(self.inv_jco);
        let dt_w = c(p.Cs) * (dco - dw) + c(p.Ks) * rel;
        let ddw = (dt_w - c(2.0) * c(self.drag) * w.abs() * dw - c(p.beq) * dw) * c(self.inv_jeq);
        Outputs { accel: c(p.rw) * dw, jerk: c(p.rw) * ddw, vehicle_speed: c(p.rw) * w, shaft_torque: t_w }
    }

    /// Kinetic plus elastic energy [J] (the rigid-body kinetic energy included).
    pub fn energy(&self, x: &State) -> f64 {
        let p = &self.params;
        0.5 * (p.Je * x[ENGINE_SPEED].powi(2)
            + p.Jt * x[TRANS_SPEED].powi(2)
            + p.Jco * x[COUPLING_SPEED].powi(2)
            + p.Jeq * x[WHEEL_SPEED].powi(2))
            + self.clutch.energy(x[CLUTCH_TWIST])
            + self.backlash.energy(x[BACKLASH_TWIST])
            + 0.5 * p.Ks * x[SHAFT_TWIST].powi(2)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn states() -> Vec<State> {
        // One state in each of the nine modes, with non-trivial speeds.
        let mut out = Vec::new();
        for cl in [-0.01, 0.0004, 0.02] {
            for bl in [-0.2, 0.01, 0.1] {
                out.push(State::from([cl, bl, 0.003, 30.0, 29.5, 2.1, 2.0]));
            }
        }
        out
    }

    #[test]
    fn affine_form_equals_the_equations() {
        for kind in [ModelKind::Nonlinear, ModelKind::Linear] {
            let m = Driveline::new(DrivelineParams::default(), kind).unwrap();
            let (b, d) = (m.torque_input(), m.drag_input());
            for x in states() {
                let (a, c) = m.affine(m.mode_of(&x));
                let te = 123.0;
                let affine = a * x + c + b * te - d * m.params.drag_torque(x[WHEEL_SPEED]);
                let direct = m.derivative(&x, te);
                assert!((affine - direct).norm() <= 1e-9 * direct.norm(), "{kind:?} {x:?}");
            }
        }
    }

    #[test]
    fn mode_index_is_the_index_of_the_mode() {
        for kind in [ModelKind::Nonlinear, ModelKind::Linear] {
            let m = Driveline::new(DrivelineParams::default(), kind).unwrap();
            let odd = [f64::NAN, f64::INFINITY, -0.0];
            for x in states().into_iter().chain(odd.map(|v| State::from([v, v, 0.0, 1.0, 1.0, 1.0, 1.0]))) {
                assert_eq!(m.mode_index(x[CLUTCH_TWIST], x[BACKLASH_TWIST]), m.mode_of(&x).index(), "{kind:?} {x:?}");
            }
        }
    }

    #[test]
    fn outputs_are_consistent_with_the_derivative() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        for x in states() {
            let f = m.derivative(&x, 50.0);
            let out = m.outputs(&x);
            assert!((out.accel - m.params.rw * f[WHEEL_SPEED]).abs() < 1e-12);
            // Jerk against a central difference along the trajectory direction.
            let h = 1e-7;
            let ahead = m.outputs(&(x + f * h)).accel;
            let behind = m.outputs(&(x - f * h)).accel;
            let fd = (ahead - behind) / (2.0 * h);
            assert!((fd - out.jerk).abs() <= 1e-5 * out.jerk.abs().max(1.0), "{fd} vs {}", out.jerk);
        }
    }

    #[test]
    fn invalid_params_are_rejected() {
        let p = DrivelineParams { Jco: -1.0, ..Default::default() };
        let e = Driveline::new(p, ModelKind::Nonlinear).unwrap_err();
        assert!(e.to_string().contains("Jco"));
    }
}

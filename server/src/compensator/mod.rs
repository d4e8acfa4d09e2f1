//! The inverse-simulation compensator (paper sections IV and VI, Fig. 7), in series with the plant.
//!
//! Goal: the nonlinear driveline, driven through the compensator by a command `u` [N·m], responds the
//! way its linearised twin responds to `u`. Both twins share every equation downstream of the
//! backlash (coupling, shaft, wheel), so the nonlinear plant follows the twin's wheel trajectory
//! exactly when it transmits the twin's backlash torque `Tts_L(t)`. Inverting the chain from that
//! torque back to the engine (inverse causality):
//!
//! 1. backlash twist that transmits `Tts_L`: `Δθbl* = f_bl⁻¹(Tts_L)` (the inverse spring law; it
//!    jumps across the gap, `2 αbl`, whenever `Tts_L` changes sign: the time delay of the gap);
//! 2. its first and second derivatives, each approximated by `ωb s/(s + ωb)`;
//! 3. the transmission acceleration that realises them, `ω̇te = tr (Δθ̈bl + ω̇co)`;
//! 4. the engine torque from the sum of the engine and transmission equations (1, 4), where the
//!    clutch torque cancels: `Te = Je ω̇e + Jt ω̇te + Tts/tr + be ωe + bt ωte`, with the clutch
//!    twisting as the twin's does.
//!
//! The derivative filters are realised in state-space form on an internal copy of the nominal
//! nonlinear model (the feedback form of inverse simulation): the filter state of `ωb s/(s + ωb)`
//! applied to `Δθbl*` is the model's realised twist, so the twist obeys
//! `(s + ωb)² (Δθbl − Δθbl*) = 0` between gap crossings, i.e. `Δθbl = ωb²/(s + ωb)² Δθbl*` for a
//! jump — the paper's two low-pass filters `1/(s/ωb + 1)` after the derivative blocks. Because the
//! filters run on what the model actually did, torque the engine cannot give (the limits apply after
//! the compensator) slows the gap crossing instead of winding the inverse up: the gap cannot be
//! crossed in zero time, so the compensated plant lags the twin by the crossing time and then
//! transmits the twin's torque again, without the impact that makes the uncompensated plant ring.
//!
//! The compensator sees only `u` and the torque it applied (a series element, no plant
//! measurements); its models use the nominal parameters, so a randomised plant is a model mismatch.

pub mod study;

use crate::error::ParamError;
use crate::integrator::{Integrator, PiecewiseExact, SwitchWatch};
use crate::lanes::{F, Real};
use crate::model::{Driveline, ModelKind, NX, State, idx};
use crate::params::DrivelineParams;
use crate::spring::Region;

/// Default filter break frequency ωb [rad/s]: see [`Compensator`] and the README's table.
pub const DEFAULT_OMEGA_B: f64 = 45.0;
/// Backlash torque [N·m] the twin must pass before the inverse moves the lash to the other side:
/// commands hovering around zero (sensor noise through a feedback controller) would otherwise
/// send the engine across the whole gap at every sign change.
pub const HYSTERESIS: f64 = 10.0;

/// The compensator's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompensatorConfig {
    /// Break frequency ωb of the derivative filters [rad/s].
    pub omega_b: f64,
    /// Engine torque limits applied to the compensator's output [N·m].
    pub limits: (f64, f64),
}

impl Default for CompensatorConfig {
    fn default() -> Self {
        Self { omega_b: DEFAULT_OMEGA_B, limits: crate::tasks::TORQUE_LIMITS }
    }
}

impl CompensatorConfig {
    /// `omega_b` and the limits, checked.
    pub fn new(omega_b: f64, limits: (f64, f64)) -> Result<Self, ParamError> {
        if !(omega_b.is_finite() && omega_b > 0.0) {
            return Err(ParamError::Compensator {
                name: "omega_b",
                message: "must be a finite frequency > 0 rad/s".into(),
            });
        }
        if !(limits.0.is_finite() && limits.1.is_finite() && limits.0 < limits.1) {
            return Err(ParamError::Compensator {
                name: "torque_limits",
                message: "need finite limits with min < max".into(),
            });
        }
        Ok(Self { omega_b, limits })
    }
}

/// The compensator's memory: its internal nonlinear model and linear twin.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CompensatorState {
    /// Internal nominal nonlinear model, driven by the torque actually applied.
    pub model: State,
    /// Linear twin, driven by the command.
    pub twin: State,
    /// The side of the gap the inverse holds the backlash on: the contact region it targets
    /// (`Inner` only at rest). It changes when the twin's torque passes the hysteresis.
    pub side: Region,
}

/// The inverse-simulation compensator for one nominal plant (shareable between instances).
#[derive(Clone, Debug)]
pub struct Compensator {
    nonlinear: PiecewiseExact,
    linear: PiecewiseExact,
    config: CompensatorConfig,
}

impl Compensator {
    /// The compensator for the plant with nominal `params`, stepped in substeps of `h` seconds.
    pub fn new(params: DrivelineParams, config: CompensatorConfig, h: f64) -> Result<Self, ParamError> {
        let nl = Driveline::new(params, ModelKind::Nonlinear)?;
        Ok(Self {
            nonlinear: PiecewiseExact::new(nl, h),
            linear: PiecewiseExact::new(nl.twin(ModelKind::Linear), h),
            config,
        })
    }

    pub fn config(&self) -> &CompensatorConfig {
        &self.config
    }

    /// The internal nonlinear model.
    pub fn model(&self) -> &Driveline {
        self.nonlinear.model()
    }

    /// Memory for a plant starting at `x`: the model at `x`, the twin in the same physical
    /// condition (same speeds, each spring transmitting the same torque).
    pub fn start(&self, x: &State) -> CompensatorState {
        let (nl, lin) = (self.nonlinear.model(), self.linear.model());
        let mut twin = *x;
        twin[idx::CLUTCH_TWIST] = lin.clutch.twist_for(nl.clutch.torque(x[idx::CLUTCH_TWIST]));
        twin[idx::BACKLASH_TWIST] = lin.backlash.twist_for(nl.backlash.torque(x[idx::BACKLASH_TWIST]));
        CompensatorState { model: *x, twin, side: nl.backlash.region(x[idx::BACKLASH_TWIST]) }
    }

    /// The engine torque to apply now for command `u`, inside the limits.
    #[inline]
    pub fn torque(&self, s: &CompensatorState, u: f64) -> f64 {
        self.clip(self.demand(s, u))
    }

    /// `te` inside the engine's limits.
    #[inline(always)]
    pub fn clip<T: Real>(&self, te: T) -> T {
        te.clamp(self.config.limits.0, self.config.limits.1)
    }

    /// The inverse's torque before the limits [N·m].
    #[inline]
    pub fn demand(&self, s: &CompensatorState, u: f64) -> f64 {
        self.demand_of(&s.model.data.0[0], &s.twin.data.0[0], s.side.code(), u)
    }

    /// [`Compensator::demand`] of one memory or of a lane vector of them: the model's and the
    /// twin's states and the side's region code ([`crate::spring::SpringLaw::region_code`]).
    #[inline(always)]
    pub fn demand_of<T: Real>(&self, xn: &[T; NX], xl: &[T; NX], side: T, u: T) -> T {
        use idx::*;
        let (nl, lin) = (self.nonlinear.model(), self.linear.model());
        let p = &nl.params;
        let c = T::splat;
        let wb = self.config.omega_b;
        let u = self.clip(u);
        let fl = lin.derivative_of(xl, u);
        let fn_ = nl.derivative_of(xn, c(0.0));
        let t_l = lin.backlash.torque_of(xl[BACKLASH_TWIST]);
        let t_n = nl.backlash.torque_of(xn[BACKLASH_TWIST]);
        // Target twist and its derivatives along the twin (contact slope: away from the jumps the
        // target moves exactly as the twin's torque does). At rest, the inverse law; on a side,
        // that side's affine piece.
        let contact = p.M2bl / p.Kbl;
        let (k, off) = nl.backlash.affine_of(side);
        let target = T::select(side.eq(c(1.0)), nl.backlash.twist_for_of(t_l), (t_l - off) / k);
        let rate = fl[BACKLASH_TWIST] / c(contact);
        let accel = (fl[TRANS_SPEED] / c(p.tr) - fl[COUPLING_SPEED]) / c(contact);
        let err = target - xn[BACKLASH_TWIST];
        let err_rate = rate - fn_[BACKLASH_TWIST];
        let twist_accel = accel + c(2.0 * wb) * err_rate + c(wb * wb) * err;
        let trans_accel = c(p.tr) * (twist_accel + fn_[COUPLING_SPEED]);
        // Engine and transmission accelerate together, the clutch twisting as the twin's does.
        u + c(p.Je + p.Jt) * (trans_accel - fl[TRANS_SPEED])
            + (t_n - t_l) / c(p.tr)
            + c(p.be) * (xn[ENGINE_SPEED] - xl[ENGINE_SPEED])
            + c(p.bt) * (xn[TRANS_SPEED] - xl[TRANS_SPEED])
    }

    /// Advances the memory by `dt` after command `u` was answered with the applied torque `te`.
    #[inline]
    pub fn advance(&self, s: &mut CompensatorState, dt: f64, u: f64, te: f64) {
        self.nonlinear.advance(&mut s.model, dt, te);
        self.linear.advance(&mut s.twin, dt, self.command(u));
        s.side = Region::of_code(self.side_after(s.twin[idx::BACKLASH_TWIST], s.side.code()));
    }

    /// [`Compensator::advance`] of [`crate::lanes::W`] memories by one substep ([`Compensator::substep`]),
    /// its switch tests counted in `watch`.
    #[inline(always)]
    pub fn advance_lanes(
        &self,
        xn: &mut [F; NX],
        xl: &mut [F; NX],
        side: &mut F,
        u: F,
        te: F,
        watch: &mut SwitchWatch,
    ) {
        self.nonlinear.substep_lanes(xn, te, watch);
        self.linear.substep_lanes(xl, self.clip(u), watch);
        *side = self.side_after(xl[idx::BACKLASH_TWIST], *side);
    }

    /// The side's region code after the twin reached twist `twist`: the twin's torque beyond the
    /// hysteresis picks the side it pushes on.
    #[inline(always)]
    fn side_after<T: Real>(&self, twist: T, side: T) -> T {
        let t_l = self.linear.model().backlash.torque_of(twist);
        let c = T::splat;
        T::select(t_l.gt(c(HYSTERESIS)), c(2.0), T::select(t_l.lt(c(-HYSTERESIS)), c(0.0), side))
    }

    /// The command the twin follows: `u` inside the engine's limits (a command beyond what the
    /// engine can give cannot be followed with or without compensation).
    #[inline]
    pub fn command(&self, u: f64) -> f64 {
        self.clip(u)
    }

    /// Substep the compensator is meant to be updated at [s].
    pub fn substep(&self) -> f64 {
        self.nonlinear.max_substep()
    }
}

//! Fixed-step integrators that advance a [`State`] by whole intervals under a held engine torque.
//!
//! [`PiecewiseExact`] is the production scheme: the plant is affine inside each spring mode, so each
//! substep is propagated with the mode's exact matrix exponential, mode switches are located and
//! stepped onto, and only the (tiny) drag term is approximated. [`Rk4`] is the classic explicit
//! alternative, kept for comparison and for the NumPy baseline.

mod exact;
mod rk4;

pub use self::exact::{ModePropagator, PiecewiseExact, SwitchWatch};
pub use self::rk4::Rk4;

use crate::model::{Driveline, State};

/// A scheme that advances the driveline state.
pub trait Integrator: Send + Sync {
    /// Advances `x` by `dt` seconds with engine torque `te` [N·m] held constant, in equal
    /// substeps no longer than [`Integrator::max_substep`].
    fn advance(&self, x: &mut State, dt: f64, te: f64);

    /// The plant this integrator was built for.
    fn model(&self) -> &Driveline;

    /// Longest substep [s].
    fn max_substep(&self) -> f64;

    /// A short label for tables.
    fn label(&self) -> String;
}

/// Number of equal substeps of at most `h` that make up `dt` (at least one).
#[inline]
pub(crate) fn substeps(dt: f64, h: f64) -> usize {
    // The small tolerance keeps dt = k·h from becoming k + 1 substeps through rounding.
    ((dt / h) * (1.0 - 1e-12)).ceil().max(1.0) as usize
}

/// Which integration scheme to build, with its substep.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum Scheme {
    /// [`PiecewiseExact`] with located mode switches (the default).
    Exact { substep: f64 },
    /// [`PiecewiseExact`] taking each substep in the mode it starts in (for comparison only).
    ExactNoEvents { substep: f64 },
    /// Classic fourth-order Runge–Kutta.
    Rk4 { substep: f64 },
}

impl Default for Scheme {
    fn default() -> Self {
        Scheme::Exact { substep: PiecewiseExact::DEFAULT_SUBSTEP }
    }
}

impl Scheme {
    /// Builds the integrator for `model`.
    pub fn build(self, model: Driveline) -> Box<dyn Integrator> {
        match self {
            Scheme::Exact { substep } => Box::new(PiecewiseExact::new(model, substep)),
            Scheme::ExactNoEvents { substep } => Box::new(PiecewiseExact::new(model, substep).without_events()),
            Scheme::Rk4 { substep } => Box::new(Rk4::new(model, substep)),
        }
    }

    /// The substep [s].
    pub fn substep(self) -> f64 {
        match self {
            Scheme::Exact { substep } | Scheme::ExactNoEvents { substep } | Scheme::Rk4 { substep } => substep,
        }
    }

    /// The same scheme with another substep.
    pub fn with_substep(self, substep: f64) -> Self {
        match self {
            Scheme::Exact { .. } => Scheme::Exact { substep },
            Scheme::ExactNoEvents { .. } => Scheme::ExactNoEvents { substep },
            Scheme::Rk4 { .. } => Scheme::Rk4 { substep },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn substep_counts() {
        assert_eq!(substeps(0.01, 0.001), 10);
        assert_eq!(substeps(0.001, 0.001), 1);
        assert_eq!(substeps(0.0105, 0.001), 11);
        assert_eq!(substeps(1e-9, 0.001), 1);
        assert_eq!(substeps(0.3, 0.1), 3);
    }
}

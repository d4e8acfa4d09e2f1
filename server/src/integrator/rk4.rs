//! Classic fourth-order Runge–Kutta on the plant equations (explicit: stable only below about
//! 0.235 ms on the paper's parameters, because of the −11 800 s⁻¹ shaft-damper mode).

use super::{Integrator, substeps};
use crate::model::{Driveline, State};

/// Classic RK4 with a fixed substep.
#[derive(Clone, Debug)]
pub struct Rk4 {
    model: Driveline,
    h: f64,
}

impl Rk4 {
    /// RK4 on `model` with substeps of at most `h` seconds.
    pub fn new(model: Driveline, h: f64) -> Self {
        Self { model, h }
    }

    #[inline]
    fn substep(&self, x: &mut State, h: f64, te: f64) {
        let m = &self.model;
        let k1 = m.derivative(x, te);
        let k2 = m.derivative(&(*x + k1 * (0.5 * h)), te);
        let k3 = m.derivative(&(*x + k2 * (0.5 * h)), te);
        let k4 = m.derivative(&(*x + k3 * h), te);
        *x += (k1 + (k2 + k3) * 2.0 + k4) * (h / 6.0);
    }
}

impl Integrator for Rk4 {
    fn advance(&self, x: &mut State, dt: f64, te: f64) {
        let n = substeps(dt, self.h);
        let h = dt / n as f64;
        for _ in 0..n {
            self.substep(x, h, te);
        }
    }

    fn model(&self) -> &Driveline {
        &self.model
    }

    fn max_substep(&self) -> f64 {
        self.h
    }

    fn label(&self) -> String {
        format!("rk4 h={} ms", self.h * 1e3)
    }
}

//! Linear state-space form of the plant: the linearised twin's `(A, b)` (or any mode of the
//! nonlinear model linearised about a state), its eigenvalues and frequency responses.

use nalgebra::{Complex, SMatrix};

use crate::model::{Driveline, Matrix, NX, State, idx};

/// `dx/dt = A x + b·te (+ const)` about an operating point.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StateSpace {
    pub a: Matrix,
    pub b: State,
}

impl StateSpace {
    /// The Jacobian of `model` at state `x` (the spring mode `x` lies in, drag linearised at
    /// its wheel speed). For the linear twin at rest this is the paper's linearised model.
    pub fn linearise(model: &Driveline, x: &State) -> Self {
        let (mut a, _) = model.affine(model.mode_of(x));
        let w = x[idx::WHEEL_SPEED];
        a[(idx::WHEEL_SPEED, idx::WHEEL_SPEED)] -= 2.0 * model.params.drag_coefficient() * w.abs() / model.params.Jeq;
        Self { a, b: model.torque_input() }
    }

    /// Eigenvalues of `A` [1/s], sorted by real part then imaginary part.
    pub fn eigenvalues(&self) -> Vec<Complex<f64>> {
        let mut ev: Vec<Complex<f64>> = self.a.complex_eigenvalues().iter().copied().collect();
        ev.sort_by(|p, q| p.re.total_cmp(&q.re).then(p.im.total_cmp(&q.im)));
        ev
    }

    /// `A` extended by the wheel angle θw (`dθw/dt = ωw`): the absolute-angle form whose extra
    /// zero eigenvalue is the rigid-body mode.
    pub fn with_wheel_angle(&self) -> SMatrix<f64, { NX + 1 }, { NX + 1 }> {
        let mut m = SMatrix::<f64, { NX + 1 }, { NX + 1 }>::zeros();
        m.fixed_view_mut::<NX, NX>(0, 0).copy_from(&self.a);
        m[(NX, idx::WHEEL_SPEED)] = 1.0;
        m
    }

    /// Frequency response `c (jωI − A)⁻¹ b` of output row `c` at `omega` [rad/s]; `None` where
    /// `jωI − A` is singular (ω on a pole).
    pub fn frequency_response(&self, c: &State, omega: f64) -> Option<Complex<f64>> {
        let m = SMatrix::<Complex<f64>, NX, NX>::identity() * Complex::new(0.0, omega)
            - self.a.map(|v| Complex::new(v, 0.0));
        let rhs = self.b.map(|v| Complex::new(v, 0.0));
        let x = m.lu().solve(&rhs)?;
        Some((0..NX).map(|i| x[i] * c[i]).sum())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::model::ModelKind;
    use crate::params::DrivelineParams;

    #[test]
    fn dc_gain_of_wheel_speed_is_the_steady_state() {
        let p = DrivelineParams { Cd: 0.0, ..Default::default() };
        let m = Driveline::new(p, ModelKind::Linear).unwrap();
        let ss = StateSpace::linearise(&m, &State::zeros());
        let mut c = State::zeros();
        c[idx::WHEEL_SPEED] = 1.0;
        let g = ss.frequency_response(&c, 0.0).unwrap();
        let want = crate::steady::steady_wheel_speed(&m, 1.0).unwrap();
        assert!((g.re - want).abs() < 1e-9 * want && g.im.abs() < 1e-12);
    }
}

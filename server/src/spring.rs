//! The driveline's elastic elements: the two-stage (clutch, backlash) spring laws of eqs. (3) and (7)
//! and the linear laws of eqs. (12) and (13).
//!
//! Every law is piecewise affine, `torque = k·Δθ + c` inside a region, and continuous across the
//! region boundaries `±alpha`. The integrator relies on that form: it needs each region's `(k, c)`
//! and where the boundaries are, not just the torque.

use crate::lanes::Real;

/// Which piece of a piecewise-affine spring law a twist lies in.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Region {
    /// `Δθ < -alpha` (second stage, negative side; backlash: coast-side contact).
    Lower = 0,
    /// `|Δθ| <= alpha` (first stage; backlash: inside the gap). The only region of a linear law.
    Inner = 1,
    /// `Δθ > alpha` (second stage, positive side; backlash: drive-side contact).
    Upper = 2,
}

impl Region {
    /// All regions, indexable by `region as usize`.
    pub const ALL: [Region; 3] = [Region::Lower, Region::Inner, Region::Upper];

    /// The region's code, as [`SpringLaw::region_code`] gives it ([`Region::of_code`] decodes it).
    #[inline(always)]
    pub fn code(self) -> f64 {
        f64::from(self as u8)
    }

    /// The region of a [`Region::code`] (0, 1 or 2).
    #[inline(always)]
    pub fn of_code(code: f64) -> Region {
        Region::ALL[code as usize]
    }
}

/// A piecewise-affine, odd-symmetric, continuous spring law.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum SpringLaw {
    /// Eq. (3)/(7) with the paper's misprint corrected: slope `m1` for `|Δθ| <= alpha`,
    /// `m2 (Δθ ∓ alpha) ± m1 alpha` outside.
    TwoStage { m1: f64, m2: f64, alpha: f64 },
    /// Eq. (12)/(13): `k Δθ` everywhere.
    Linear { k: f64 },
}

impl SpringLaw {
    /// Spring torque [N·m] at twist `dtheta` [rad].
    #[inline]
    pub fn torque(&self, dtheta: f64) -> f64 {
        let (k, c) = self.affine(self.region(dtheta));
        k * dtheta + c
    }

    /// [`SpringLaw::torque`] of one twist or of a lane vector of them, with its bits (a test holds
    /// them; one twist keeps the branches, which are cheaper than selects for it).
    #[inline(always)]
    pub fn torque_of<T: Real>(&self, dtheta: T) -> T {
        match *self {
            SpringLaw::TwoStage { m1, m2, alpha } => {
                // The regions of [`SpringLaw::region`] and the `(k, c)` of [`SpringLaw::affine`].
                let (upper, lower) = (dtheta.gt(T::splat(alpha)), dtheta.lt(T::splat(-alpha)));
                let k = T::select(upper | lower, T::splat(m2), T::splat(m1));
                let c = T::select(
                    upper,
                    T::splat((m1 - m2) * alpha),
                    T::select(lower, T::splat((m2 - m1) * alpha), T::splat(0.0)),
                );
                k * dtheta + c
            }
            SpringLaw::Linear { k } => T::splat(k) * dtheta + T::splat(0.0),
        }
    }

    /// The region index (`Region as usize`) of one twist or a lane vector of them, as a number.
    #[inline(always)]
    pub fn region_code<T: Real>(&self, dtheta: T) -> T {
        match *self {
            SpringLaw::TwoStage { alpha, .. } => T::select(
                dtheta.gt(T::splat(alpha)),
                T::splat(2.0),
                T::select(dtheta.lt(T::splat(-alpha)), T::splat(0.0), T::splat(1.0)),
            ),
            SpringLaw::Linear { .. } => T::splat(1.0),
        }
    }

    /// The region `dtheta` lies in (boundaries belong to the inner region).
    #[inline]
    pub fn region(&self, dtheta: f64) -> Region {
        match *self {
            SpringLaw::TwoStage { alpha, .. } => {
                if dtheta > alpha {
                    Region::Upper
                } else if dtheta < -alpha {
                    Region::Lower
                } else {
                    Region::Inner
                }
            }
            SpringLaw::Linear { .. } => Region::Inner,
        }
    }

    /// `self.region(dtheta) as usize`, without branches: the batch engine sorts its instances by
    /// mode, and under random actions branches on their twists were mispredicted at random.
    #[inline(always)]
    pub fn region_index(&self, dtheta: f64) -> usize {
        match *self {
            SpringLaw::TwoStage { alpha, .. } => 1 + usize::from(dtheta > alpha) - usize::from(dtheta < -alpha),
            SpringLaw::Linear { .. } => Region::Inner as usize,
        }
    }

    /// `(k, c)` of `torque = k·Δθ + c` in `region`.
    #[inline]
    pub fn affine(&self, region: Region) -> (f64, f64) {
        match *self {
            SpringLaw::TwoStage { m1, m2, alpha } => match region {
                Region::Inner => (m1, 0.0),
                Region::Upper => (m2, (m1 - m2) * alpha),
                Region::Lower => (m2, (m2 - m1) * alpha),
            },
            SpringLaw::Linear { k } => (k, 0.0),
        }
    }

    /// The regions this law can be in (one for a linear law).
    pub fn regions(&self) -> &'static [Region] {
        match self {
            SpringLaw::TwoStage { .. } => &Region::ALL,
            SpringLaw::Linear { .. } => &[Region::Inner],
        }
    }

    /// The boundary a trajectory in `region` leaves through when moving in direction `sign(rate)`,
    /// or `None` if it cannot leave that way.
    #[inline]
    pub fn exit_boundary(&self, region: Region, rate: f64) -> Option<f64> {
        match *self {
            SpringLaw::TwoStage { alpha, .. } => match region {
                Region::Inner if rate > 0.0 => Some(alpha),
                Region::Inner if rate < 0.0 => Some(-alpha),
                Region::Upper if rate < 0.0 => Some(alpha),
                Region::Lower if rate > 0.0 => Some(-alpha),
                _ => None,
            },
            SpringLaw::Linear { .. } => None,
        }
    }

    /// The region entered when a trajectory leaves `from` moving in direction `sign(rate)`.
    #[inline]
    pub fn region_after(from: Region, rate: f64) -> Region {
        match from {
            Region::Inner if rate > 0.0 => Region::Upper,
            Region::Inner => Region::Lower,
            Region::Upper | Region::Lower => Region::Inner,
        }
    }

    /// The twist [rad] at which this law gives `torque` [N·m] (the laws are strictly increasing).
    #[inline]
    pub fn twist_for(&self, torque: f64) -> f64 {
        self.twist_for_of(torque)
    }

    /// [`SpringLaw::twist_for`] of one torque or of a lane vector of them.
    #[inline(always)]
    pub fn twist_for_of<T: Real>(&self, torque: T) -> T {
        match *self {
            SpringLaw::TwoStage { m1, m2, alpha } => {
                let knee = m1 * alpha;
                let (c, t) = (T::splat, torque);
                let outer =
                    T::select(t.gt(c(knee)), c(alpha) + (t - c(knee)) / c(m2), c(-alpha) + (t + c(knee)) / c(m2));
                T::select(t.gt(c(knee)) | t.lt(c(-knee)), outer, t / c(m1))
            }
            SpringLaw::Linear { k } => torque / T::splat(k),
        }
    }

    /// `(k, c)` of [`SpringLaw::affine`] for a region code ([`SpringLaw::region_code`]) or a
    /// lane vector of them.
    #[inline(always)]
    pub fn affine_of<T: Real>(&self, code: T) -> (T, T) {
        let c = T::splat;
        match *self {
            SpringLaw::TwoStage { m1, m2, alpha } => {
                let (upper, lower) = (code.eq(c(2.0)), code.eq(c(0.0)));
                let k = T::select(upper | lower, c(m2), c(m1));
                let off = T::select(upper, c((m1 - m2) * alpha), T::select(lower, c((m2 - m1) * alpha), c(0.0)));
                (k, off)
            }
            SpringLaw::Linear { k } => (c(k), c(0.0)),
        }
    }

    /// Stored elastic energy [J] at twist `dtheta`: the integral of the torque from 0.
    pub fn energy(&self, dtheta: f64) -> f64 {
        match *self {
            SpringLaw::TwoStage { m1, m2, alpha } => {
                let a = dtheta.abs();
                if a <= alpha {
                    0.5 * m1 * a * a
                } else {
                    0.5 * m1 * alpha * alpha + m1 * alpha * (a - alpha) + 0.5 * m2 * (a - alpha).powi(2)
                }
            }
            SpringLaw::Linear { k } => 0.5 * k * dtheta * dtheta,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const CLUTCH: SpringLaw = SpringLaw::TwoStage { m1: 10.0, m2: 527.12, alpha: 0.001 };
    const LASH: SpringLaw = SpringLaw::TwoStage { m1: 0.0001, m2: 10000.0, alpha: 0.0873 };

    #[test]
    fn lane_torques_and_regions_have_the_scalar_bits() {
        use crate::lanes::{F, W};
        for law in [CLUTCH, LASH, SpringLaw::Linear { k: 3.0 }] {
            let alpha = match law {
                SpringLaw::TwoStage { alpha, .. } => alpha,
                SpringLaw::Linear { .. } => 1.0,
            };
            let twists = [-2.0 * alpha, -alpha, -0.5 * alpha, -0.0, 0.0, alpha, 3.0 * alpha, f64::NAN, f64::INFINITY];
            for start in 0..twists.len() {
                let g = F::from_fn(|l| twists[(start + l) % twists.len()]);
                let (t, r) = (law.torque_of(g), law.region_code(g));
                for l in 0..W {
                    assert_eq!(t.0[l].to_bits(), law.torque(g.0[l]).to_bits(), "{law:?} at {}", g.0[l]);
                    assert_eq!(r.0[l], law.region(g.0[l]) as usize as f64, "{law:?} at {}", g.0[l]);
                    assert_eq!(law.region_index(g.0[l]), law.region(g.0[l]) as usize, "{law:?} at {}", g.0[l]);
                }
                // The inverse, at torques in every region, and each region's (k, c).
                let torques = law.torque_of(g) * F::splat(1.5);
                let back = law.twist_for_of(torques);
                let (k, c) = law.affine_of(r);
                for l in 0..W {
                    assert_eq!(back.0[l].to_bits(), law.twist_for(torques.0[l]).to_bits(), "{law:?} at {}", g.0[l]);
                    let want = law.affine(Region::ALL[r.0[l] as usize]);
                    assert_eq!((k.0[l].to_bits(), c.0[l].to_bits()), (want.0.to_bits(), want.1.to_bits()));
                }
            }
        }
    }

    #[test]
    fn continuous_at_the_knees() {
        for law in [CLUTCH, LASH] {
            let SpringLaw::TwoStage { m1, alpha, .. } = law else { unreachable!() };
            for a in [alpha, -alpha] {
                let eps = 1e-12;
                let left = law.torque(a - eps);
                let right = law.torque(a + eps);
                assert!((left - right).abs() < 1e-6, "jump at {a}: {left} vs {right}");
                assert!((law.torque(a) - m1 * a).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn odd_symmetric() {
        for law in [CLUTCH, LASH] {
            for x in [0.0, 1e-4, 0.0009, 0.001, 0.002, 0.05, 0.0873, 0.1, 0.5] {
                assert_eq!(law.torque(-x), -law.torque(x), "x = {x}");
            }
        }
    }

    #[test]
    fn slopes_on_each_side() {
        for law in [CLUTCH, LASH] {
            let SpringLaw::TwoStage { m1, m2, alpha } = law else { unreachable!() };
            let d = alpha * 1e-3;
            let slope = |x: f64| (law.torque(x + d) - law.torque(x - d)) / (2.0 * d);
            for (x, want) in [(0.0, m1), (0.5 * alpha, m1), (-0.5 * alpha, m1), (2.0 * alpha, m2), (-2.0 * alpha, m2)] {
                let got = slope(x);
                assert!((got - want).abs() <= 1e-6 * want.max(1.0), "slope at {x}: {got} vs {want}");
            }
            // Corrected negative branch: M2 (Δθ + α) − M1 α, not the misprinted (Δθ − α).
            let x = -3.0 * alpha;
            assert!((law.torque(x) - (m2 * (x + alpha) - m1 * alpha)).abs() < 1e-9);
        }
    }

    #[test]
    fn inverse_and_energy() {
        for law in [CLUTCH, LASH, SpringLaw::Linear { k: 527.12 }] {
            for t in [-400.0, -1.0, -1e-6, 0.0, 5e-6, 0.003, 2.0, 900.0] {
                let x = law.twist_for(t);
                assert!((law.torque(x) - t).abs() <= 1e-9 * t.abs().max(1.0), "{law:?} {t}");
            }
            // Energy is the integral of torque: check by finite difference.
            for x in [-0.3, -0.0005, 0.0002, 0.01, 0.2] {
                let d = 1e-7;
                let de = (law.energy(x + d) - law.energy(x - d)) / (2.0 * d);
                assert!((de - law.torque(x)).abs() <= 1e-4 * law.torque(x).abs().max(1e-3));
            }
        }
    }

    #[test]
    fn boundaries_and_transitions() {
        assert_eq!(LASH.region(0.0), Region::Inner);
        assert_eq!(LASH.region(0.1), Region::Upper);
        assert_eq!(LASH.region(-0.1), Region::Lower);
        assert_eq!(LASH.exit_boundary(Region::Inner, 1.0), Some(0.0873));
        assert_eq!(LASH.exit_boundary(Region::Upper, 1.0), None);
        assert_eq!(SpringLaw::region_after(Region::Inner, 1.0), Region::Upper);
        assert_eq!(SpringLaw::region_after(Region::Upper, -1.0), Region::Inner);
        assert_eq!(SpringLaw::region_after(Region::Inner, -1.0), Region::Lower);
        assert_eq!(SpringLaw::region_after(Region::Lower, 1.0), Region::Inner);
        let lin = SpringLaw::Linear { k: 3.0 };
        assert_eq!(lin.region(5.0), Region::Inner);
        assert_eq!(lin.exit_boundary(Region::Inner, 1.0), None);
    }
}

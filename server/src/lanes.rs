//! One arithmetic for one instance and for [`W`] instances at once.
//!
//! The hot kernels (a mode's propagator, the outputs, the rigid reference, the pedal filter) are
//! written once, generic over [`Real`]: `f64` is one instance, [`F`] is [`W`] instances side by
//! side (structure of arrays), whose element-wise loops the compiler turns into vector
//! instructions. Every lane of an [`F`] operation is the `f64` operation on that lane, in the same
//! order and never fused, so a batch's lanes give the same bits as single instances.

use std::ops::{Add, BitAnd, BitOr, Div, Mul, Neg, Not, Sub};

/// Instances per lane vector: one AVX-512 register of f64, two AVX2 ones.
pub const W: usize = 8;

/// The arithmetic the generic kernels use.
pub trait Real:
    Copy + Add<Output = Self> + Sub<Output = Self> + Mul<Output = Self> + Div<Output = Self> + Neg<Output = Self>
{
    /// A per-lane truth value.
    type Mask: Copy + BitAnd<Output = Self::Mask> + BitOr<Output = Self::Mask> + Not<Output = Self::Mask>;
    fn splat(v: f64) -> Self;
    fn abs(self) -> Self;
    /// [`f64::max`] per lane.
    fn max(self, other: Self) -> Self;
    /// [`f64::min`] per lane.
    fn min(self, other: Self) -> Self;
    /// [`f64::clamp`] per lane.
    fn clamp(self, lo: f64, hi: f64) -> Self;
    /// `self` where it is below `other`, else `other` (also where either is NaN): one vector
    /// instruction, where [`Real::min`]'s NaN rule takes three.
    fn lesser(self, other: Self) -> Self;
    /// `self` where it is above `other`, else `other` (also where either is NaN).
    fn greater(self, other: Self) -> Self;
    fn gt(self, other: Self) -> Self::Mask;
    fn lt(self, other: Self) -> Self::Mask;
    fn ge(self, other: Self) -> Self::Mask;
    fn eq(self, other: Self) -> Self::Mask;
    /// `a` where `m` holds, else `b`.
    fn select(m: Self::Mask, a: Self, b: Self) -> Self;
}

impl Real for f64 {
    type Mask = bool;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn abs(self) -> Self {
        f64::abs(self)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        f64::max(self, other)
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        f64::min(self, other)
    }
    #[inline(always)]
    fn clamp(self, lo: f64, hi: f64) -> Self {
        f64::clamp(self, lo, hi)
    }
    #[inline(always)]
    fn lesser(self, other: Self) -> Self {
        if self < other { self } else { other }
    }
    #[inline(always)]
    fn greater(self, other: Self) -> Self {
        if self > other { self } else { other }
    }
    #[inline(always)]
    fn gt(self, other: Self) -> bool {
        self > other
    }
    #[inline(always)]
    fn lt(self, other: Self) -> bool {
        self < other
    }
    #[inline(always)]
    fn ge(self, other: Self) -> bool {
        self >= other
    }
    #[inline(always)]
    fn eq(self, other: Self) -> bool {
        self == other
    }
    #[inline(always)]
    fn select(m: bool, a: Self, b: Self) -> Self {
        if m { a } else { b }
    }
}

/// [`W`] f64 lanes.
#[derive(Clone, Copy, Debug, PartialEq)]
#[repr(align(64))]
pub struct F(pub [f64; W]);

/// [`W`] truth values, all bits set in a true lane (the layout of a vector comparison's result, so
/// comparisons, logic and selects stay vector instructions).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(align(64))]
pub struct M(pub [i64; W]);

impl F {
    #[inline(always)]
    fn map(self, f: impl Fn(f64) -> f64) -> F {
        let mut o = self;
        for (o, a) in o.0.iter_mut().zip(self.0) {
            *o = f(a);
        }
        o
    }
    #[inline(always)]
    fn zip(self, b: F, f: impl Fn(f64, f64) -> f64) -> F {
        let mut o = self;
        for ((o, a), b) in o.0.iter_mut().zip(self.0).zip(b.0) {
            *o = f(a, b);
        }
        o
    }
    #[inline(always)]
    fn test(self, b: F, f: impl Fn(f64, f64) -> bool) -> M {
        let mut m = M::NONE;
        for ((m, a), b) in m.0.iter_mut().zip(self.0).zip(b.0) {
            *m = -i64::from(f(a, b));
        }
        m
    }
    /// The lanes that hold finite numbers.
    #[inline(always)]
    pub fn finite(self) -> M {
        self.abs().test(F::splat(f64::INFINITY), |a, inf| a < inf)
    }
    /// The lanes from a function of the lane index.
    #[inline(always)]
    pub fn from_fn(mut f: impl FnMut(usize) -> f64) -> F {
        let mut o = F([0.0; W]);
        for (l, o) in o.0.iter_mut().enumerate() {
            *o = f(l);
        }
        o
    }
}

impl M {
    pub const ALL: M = M([-1; W]);
    pub const NONE: M = M([0; W]);

    #[inline(always)]
    pub fn lane(self, l: usize) -> bool {
        self.0[l] != 0
    }
    /// This mask with lane `l` set.
    #[inline(always)]
    pub fn with(mut self, l: usize) -> M {
        self.0[l] = -1;
        self
    }
    #[inline(always)]
    pub fn any(self) -> bool {
        self.0.iter().fold(0, |a, &b| a | b) != 0
    }
    #[inline(always)]
    pub fn all(self) -> bool {
        // Masks hold 0 or −1, so this is `fold(-1, &) != 0`; tested as `any`, it compiles to a
        // vector test (the fold became a shuffle reduction that read its operand back from the
        // stack, stalling on the store just before it: 6 % of a TipIn step's profile samples).
        !(!self).any()
    }
    /// The lowest lane set.
    #[inline(always)]
    pub fn first(self) -> Option<usize> {
        self.0.iter().position(|&b| b != 0)
    }
    /// The lanes set, lowest first.
    #[inline(always)]
    pub fn lanes(self) -> impl Iterator<Item = usize> {
        (0..W).filter(move |&l| self.lane(l))
    }
    /// The mask of the lanes where `f` holds.
    #[inline(always)]
    pub fn from_fn(f: impl Fn(usize) -> bool) -> M {
        let mut m = M::NONE;
        for (l, m) in m.0.iter_mut().enumerate() {
            *m = -i64::from(f(l));
        }
        m
    }
    #[inline(always)]
    fn zip(self, b: M, f: impl Fn(i64, i64) -> i64) -> M {
        let mut o = self;
        for ((o, a), b) in o.0.iter_mut().zip(self.0).zip(b.0) {
            *o = f(a, b);
        }
        o
    }
}

impl BitAnd for M {
    type Output = M;
    #[inline(always)]
    fn bitand(self, b: M) -> M {
        self.zip(b, |a, b| a & b)
    }
}
impl BitOr for M {
    type Output = M;
    #[inline(always)]
    fn bitor(self, b: M) -> M {
        self.zip(b, |a, b| a | b)
    }
}
impl Not for M {
    type Output = M;
    #[inline(always)]
    fn not(self) -> M {
        self.zip(self, |a, _| !a)
    }
}

impl Add for F {
    type Output = F;
    #[inline(always)]
    fn add(self, b: F) -> F {
        self.zip(b, |a, b| a + b)
    }
}
impl Sub for F {
    type Output = F;
    #[inline(always)]
    fn sub(self, b: F) -> F {
        self.zip(b, |a, b| a - b)
    }
}
impl Mul for F {
    type Output = F;
    #[inline(always)]
    fn mul(self, b: F) -> F {
        self.zip(b, |a, b| a * b)
    }
}
impl Div for F {
    type Output = F;
    #[inline(always)]
    fn div(self, b: F) -> F {
        self.zip(b, |a, b| a / b)
    }
}
impl Neg for F {
    type Output = F;
    #[inline(always)]
    fn neg(self) -> F {
        self.map(|a| -a)
    }
}

impl Real for F {
    type Mask = M;
    #[inline(always)]
    fn splat(v: f64) -> Self {
        F([v; W])
    }
    #[inline(always)]
    fn abs(self) -> Self {
        self.map(f64::abs)
    }
    #[inline(always)]
    fn max(self, other: Self) -> Self {
        self.zip(other, f64::max)
    }
    #[inline(always)]
    fn min(self, other: Self) -> Self {
        self.zip(other, f64::min)
    }
    #[inline(always)]
    fn clamp(self, lo: f64, hi: f64) -> Self {
        self.map(|a| a.clamp(lo, hi))
    }
    #[inline(always)]
    fn lesser(self, other: Self) -> Self {
        self.zip(other, f64::lesser)
    }
    #[inline(always)]
    fn greater(self, other: Self) -> Self {
        self.zip(other, f64::greater)
    }
    #[inline(always)]
    fn gt(self, other: Self) -> M {
        self.test(other, |a, b| a > b)
    }
    #[inline(always)]
    fn lt(self, other: Self) -> M {
        self.test(other, |a, b| a < b)
    }
    #[inline(always)]
    fn ge(self, other: Self) -> M {
        self.test(other, |a, b| a >= b)
    }
    #[inline(always)]
    fn eq(self, other: Self) -> M {
        self.test(other, |a, b| a == b)
    }
    #[inline(always)]
    fn select(m: M, a: Self, b: Self) -> Self {
        // On the bits, so that it is a blend whatever the values.
        let mut o = b;
        for ((o, a), m) in o.0.iter_mut().zip(a.0).zip(m.0) {
            *o = f64::from_bits((a.to_bits() & m as u64) | (o.to_bits() & !m as u64));
        }
        o
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_are_the_scalar_operations() {
        let a = F::from_fn(|i| i as f64 - 3.5);
        let b = F::from_fn(|i| 0.25 * i as f64 + f64::from(i == 2) * f64::NAN);
        let check = |got: F, want: &dyn Fn(f64, f64) -> f64| {
            for i in 0..W {
                let w = want(a.0[i], b.0[i]);
                assert!(got.0[i].to_bits() == w.to_bits(), "lane {i}: {} vs {w}", got.0[i]);
            }
        };
        check(a + b, &|x, y| x + y);
        check(a - b, &|x, y| x - y);
        check(a * b, &|x, y| x * y);
        check(a / b, &|x, y| x / y);
        check(-a, &|x, _| -x);
        check(Real::abs(a), &|x, _| x.abs());
        check(Real::max(a, b), &|x, y| x.max(y));
        check(Real::min(a, b), &|x, y| x.min(y));
        check(Real::clamp(a, -1.0, 2.0), &|x, _| x.clamp(-1.0, 2.0));
        check(F::select(a.gt(b), a, b), &|x, y| if x > y { x } else { y });
        check(F::select(a.lt(b) | a.eq(b), a, b), &|x, y| if x <= y { x } else { y });
        // NaN lanes compare false both ways.
        let below = |x: f64, y: f64| x.partial_cmp(&y).is_none_or(|o| o.is_lt());
        check(F::select(!a.ge(b) & a.lt(F::splat(0.0)), a, b), &|x, y| if below(x, y) && x < 0.0 { x } else { y });
        let fin = F::from_fn(|i| [1.0, f64::NAN, f64::INFINITY, -f64::INFINITY, -2.0, 0.0, 1e308, -0.0][i]);
        assert_eq!(fin.finite(), M([-1, 0, 0, 0, -1, -1, -1, -1]));
        assert!(M::ALL.all() && !M::NONE.any() && M::NONE.with(3).first() == Some(3));
    }
}

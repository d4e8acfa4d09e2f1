//! Piecewise-exact exponential integration with located mode switches.
//!
//! Inside one spring mode the plant is `dx/dt = A x + c + b·te − d·Tl(ωw)`: affine but for the
//! drag, which is tiny at driveline speeds. Over a substep of length `h` with `te` held, the
//! affine part is propagated exactly by `x ← Φ x + Γc + Γb·te` (`Φ = e^{Ah}`, `Γ = ∫₀ʰ e^{As} ds`,
//! precomputed per mode), and the drag by the trapezoidal rule on `Γd` (local error O(h³)). So the
//! stiff −11 800 s⁻¹ mode costs nothing and the substep is limited only by mode switches: when a
//! clutch or backlash twist leaves its region during a substep, the exit time is found (cubic
//! Hermite estimate from the endpoint twists and rates, then Newton on the exact flow), the
//! state is propagated exactly to it, and the rest of the substep continues in the new mode.
//! Those partial substeps take no new exponential: each mode keeps its propagators over `h/2`,
//! `h/4`, …, `h/2ˢ` (the squarings its exponential over `h` makes anyway; kept from the mode's
//! first switch on), taken greedily, and a Taylor series moves the state over what is left
//! (shorter than `h/2ˢ`, so within its reach).

use std::sync::OnceLock;

use nalgebra::SMatrix;

use super::{Integrator, substeps};
use crate::lanes::{F, M, Real};
use crate::model::{Driveline, Matrix, Mode, NX, State, idx};
use crate::spring::{Region, SpringLaw};

/// Exact propagator of one mode's affine dynamics over a fixed interval.
#[derive(Clone, Debug)]
pub struct ModePropagator {
    /// `e^{A dt}`.
    pub phi: Matrix,
    /// `Γ c`: the mode's spring offsets integrated over the interval.
    pub gc: State,
    /// `Γ b`: response to one N·m of held engine torque.
    pub gb: State,
    /// `Γ d`: response to one N·m of held drag torque (subtracted).
    pub gd: State,
    /// `½ Γ d`, the trapezoidal rule's weight, kept so that a pass does not halve `Γ d` each time
    /// (exact: a power of two).
    half_gd: State,
}

impl ModePropagator {
    /// The propagator of `model` in `mode` over `dt` seconds (one 10×10 matrix exponential of
    /// the system augmented with its three constant inputs).
    pub fn new(model: &Driveline, mode: Mode, dt: f64) -> Self {
        let (m, d) = augmented(model, mode, dt);
        Self::unscaled(&expm(&m, None), d)
    }

    /// The propagators over `dt`, `dt/2`, `dt/4`, …, `dt/2ˢ` (longest first), `s` the exponential's
    /// squarings: its intermediate squares, so no more work than [`ModePropagator::new`] and the
    /// first entry has its bits.
    pub fn ladder(model: &Driveline, mode: Mode, dt: f64) -> Vec<Self> {
        let (m, d) = augmented(model, mode, dt);
        let mut chain = Vec::new();
        let last = expm(&m, Some(&mut chain));
        std::iter::once(last).chain(chain.into_iter().rev()).map(|e| Self::unscaled(&e, d)).collect()
    }

    fn unscaled(e: &Aug, d: f64) -> Self {
        let sc = |i: usize| if i < 3 { d } else { 1.0 };
        let phi = Matrix::from_fn(|i, j| e[(i, j)] * sc(i) / sc(j));
        let col = |k: usize| State::from_fn(|i, _| e[(i, k)] * sc(i));
        let gd = col(9);
        Self { phi, gc: col(7), gb: col(8), gd, half_gd: gd * 0.5 }
    }

    /// The state after the interval, starting from `x` under held `te`; `drag` is the drag factor
    /// `½ Cd ρ A rw³`. [`ModePropagator::apply_into`] on one instance.
    #[inline(always)]
    pub fn apply(&self, drag: f64, x: &State, te: f64) -> State {
        let mut y = [0.0; NX];
        self.apply_into(drag, &x.data.0[0], te, &mut y);
        State::from(y)
    }

    /// [`ModePropagator::apply`] to a lane vector of states (all in this mode), with its bits
    /// (`apply_to_lanes_gives_the_bits_of_apply`).
    #[inline(always)]
    pub fn apply_to<T: Real>(&self, drag: f64, x: &[T; NX], te: T) -> [T; NX] {
        let mut pred = [T::splat(0.0); NX];
        self.apply_into(drag, x, te, &mut pred);
        pred
    }

    /// [`ModePropagator::apply_to`] into `pred`, which the lanes' substep passes as their state
    /// (a result built over a copy of `x` and moved out cost two copies of the state a pass).
    ///
    /// The drag's trapezoidal rule is `y = a − ½Γd·(Tl(x) + Tl(p))` with `a = Φx + Γc + Γb·te`
    /// and the predictor `p = a − Γd·Tl(x)`, of which only the wheel speed is needed. Written so
    /// that the chain of dependent operations from the wheel speed at the start to the one at
    /// the end is short (about 8; the next substep waits for it): each row's products are summed
    /// as a tree, and the drag at the start enters only after them. Summed in column order
    /// after the start's drag (about 17), a pass took 1.3× the time on its own.
    #[inline(always)]
    pub fn apply_into<T: Real>(&self, drag: f64, x: &[T; NX], te: T, pred: &mut [T; NX]) {
        let w = idx::WHEEL_SPEED;
        let c = T::splat;
        let tl0 = c(drag) * x[w] * x[w].abs();
        #[allow(clippy::needless_range_loop)]
        for r in 0..NX {
            let m = |j: usize| c(self.phi[(r, j)]) * x[j];
            let s = ((m(0) + m(1)) + (m(2) + m(3))) + ((m(4) + m(5)) + m(6));
            pred[r] = (c(self.gc[r]) + c(self.gb[r]) * te) + s;
        }
        let p = pred[w] - c(self.gd[w]) * tl0;
        let tl1 = c(drag) * p * p.abs();
        #[allow(clippy::needless_range_loop)]
        for r in 0..NX {
            let h = c(self.half_gd[r]);
            pred[r] = (pred[r] - h * tl0) - h * tl1;
        }
    }
}

/// The system of `mode` augmented with its three constant inputs (offsets, engine torque, drag)
/// over `dt`, balanced, and its twist scale.
fn augmented(model: &Driveline, mode: Mode, dt: f64) -> (Aug, f64) {
    let (a, c) = model.affine(mode);
    // Balance first: in rad and rad/s the spring terms (K/J ~ 1e6) dwarf the kinematic ones
    // (1), which costs the scaling-and-squaring exponential many squarings. Twists are scaled
    // by d = sqrt(max |A_twist,speed| / max |A_speed,twist|) (e^{A} = D e^{D⁻¹AD} D⁻¹).
    let d = balance(&a);
    // Scale factor of variable i (twists d, speeds and the augmented inputs 1).
    let sc = |i: usize| if i < 3 { d } else { 1.0 };
    let mut m = Aug::zeros();
    let b = model.torque_input();
    let dr = model.drag_input();
    for i in 0..7 {
        for j in 0..7 {
            m[(i, j)] = a[(i, j)] * dt * sc(j) / sc(i);
        }
        m[(i, 7)] = c[i] * dt / sc(i);
        m[(i, 8)] = b[i] * dt / sc(i);
        m[(i, 9)] = dr[i] * dt / sc(i);
    }
    (m, d)
}

/// The two nonlinear elements, by the twist they act on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Element {
    Clutch,
    Backlash,
}

impl Element {
    const BOTH: [Element; 2] = [Element::Clutch, Element::Backlash];

    fn twist_index(self) -> usize {
        match self {
            Element::Clutch => idx::CLUTCH_TWIST,
            Element::Backlash => idx::BACKLASH_TWIST,
        }
    }
}

/// A located exit from a spring region during a segment.
#[derive(Clone, Copy, Debug)]
struct Exit {
    element: Element,
    /// Fraction of the segment at which the exit happens, in (0, 1].
    s: f64,
    boundary: f64,
    next: Region,
}

/// At most this many mode switches are located inside one substep; beyond that (a pathological
/// chatter) the substep finishes in its current mode.
const MAX_EVENTS: usize = 16;
/// Samples of the cubic twist estimate searched for a boundary crossing.
const SCAN_POINTS: usize = 16;

/// One mode's means of moving the state by part of a substep: its propagators over `h/2`,
/// `h/4`, …, `h/2ˢ` and its Taylor series.
#[derive(Clone, Debug)]
struct PartialFlow {
    halves: Vec<ModePropagator>,
    taylor: TaylorShift,
}

/// The production integrator: exact per-mode propagation with located mode switches.
#[derive(Clone, Debug)]
pub struct PiecewiseExact {
    model: Driveline,
    h: f64,
    /// Propagators over `h`, indexed by [`Mode::index`]; `None` for modes this twin cannot reach.
    table: Vec<Option<ModePropagator>>,
    /// What moves the state by a fraction of `h` in each mode (mode switches inside a substep),
    /// built on the first switch in the mode: an instance with randomised parameters owns its
    /// integrator, and these are ~5 KB a mode against the 0.6 KB of its propagator.
    partial: Vec<OnceLock<PartialFlow>>,
    locate_events: bool,
    /// `1 / tr` (the backlash twist rate, in the hot path).
    inv_tr: f64,
}

impl PiecewiseExact {
    /// Default substep [s]: one output sample at 1 kHz, a tenth of the 10 ms control period.
    pub const DEFAULT_SUBSTEP: f64 = 1e-3;

    /// The integrator for `model` with substeps of at most `h` seconds.
    pub fn new(model: Driveline, h: f64) -> Self {
        let table = Self::table_for(&model, h);
        let partial = (0..Mode::COUNT).map(|_| OnceLock::new()).collect();
        Self { model, h, table, partial, locate_events: true, inv_tr: 1.0 / model.params.tr }
    }

    fn table_for(model: &Driveline, h: f64) -> Vec<Option<ModePropagator>> {
        let mut table = vec![None; Mode::COUNT];
        for mode in model.modes() {
            table[mode.index()] = Some(ModePropagator::new(model, mode, h));
        }
        table
    }

    /// The partial flow of `mode` (`None` for modes this twin cannot reach).
    fn partial(&self, mode: Mode) -> Option<&PartialFlow> {
        self.table[mode.index()].as_ref()?;
        Some(self.partial[mode.index()].get_or_init(|| {
            // The ladder's first entry is the table's propagator (same bits); the rest are kept.
            let halves = ModePropagator::ladder(&self.model, mode, self.h).into_iter().skip(1).collect();
            PartialFlow { halves, taylor: TaylorShift::new(&self.model, mode) }
        }))
    }

    /// Takes each substep wholly in the mode it starts in (no switch location); only for
    /// measuring what the location buys.
    pub fn without_events(mut self) -> Self {
        self.locate_events = false;
        self
    }

    /// The rate of change of an element's twist (a relative speed) at `x`.
    #[inline]
    fn twist_rate(&self, element: Element, x: &State) -> f64 {
        self.twist_rate_of(element, &x.data.0[0])
    }

    #[inline(always)]
    fn twist_rate_of<T: Real>(&self, element: Element, x: &[T; NX]) -> T {
        match element {
            Element::Clutch => x[idx::ENGINE_SPEED] - x[idx::TRANS_SPEED],
            Element::Backlash => x[idx::TRANS_SPEED] * T::splat(self.inv_tr) - x[idx::COUPLING_SPEED],
        }
    }

    #[inline]
    fn law(&self, element: Element) -> &SpringLaw {
        match element {
            Element::Clutch => &self.model.clutch,
            Element::Backlash => &self.model.backlash,
        }
    }

    /// One substep of length `hs` from `x`, with `full` giving the propagator over `hs` per mode.
    #[inline(always)]
    fn substep(&self, x: &mut State, hs: f64, te: f64, full: &mut Propagators<'_>) {
        let mode = self.model.mode_of(x);
        let first = full.get(&self.model, mode).apply(self.model.drag_coefficient(), x, te);
        self.substep_from(x, mode, first, hs, te);
    }

    /// [`PiecewiseExact::substep`] from `x` in `mode`, given `first`, the state `hs` later in
    /// that mode.
    #[inline(always)]
    fn substep_from(&self, x: &mut State, mut mode: Mode, first: State, hs: f64, te: f64) {
        if !self.locate_events {
            *x = first;
            return;
        }
        let Some(mut exit) = self.first_exit(mode, x, &first, hs) else {
            *x = first;
            return;
        };
        // Slow path: at least one switch inside this substep.
        let mut t = 0.0;
        for _ in 0..MAX_EVENTS {
            let rem = hs - t;
            let (tau, xe) = self.propagate_to_exit(mode, x, te, rem, exit);
            *x = xe;
            t += tau;
            match exit.element {
                Element::Clutch => mode.clutch = exit.next,
                Element::Backlash => mode.backlash = exit.next,
            }
            let rem = hs - t;
            if rem <= 1e-15 * hs {
                return;
            }
            let end = self.flow(mode, x, te, rem);
            match self.first_exit(mode, x, &end, rem) {
                Some(next) => exit = next,
                None => {
                    *x = end;
                    return;
                }
            }
        }
        let rem = hs - t;
        *x = self.flow(mode, x, te, rem);
    }

    /// The earliest region exit of either element on the segment `x0 → x1` of length `h`, judged
    /// on each twist's cubic Hermite interpolant (exact endpoints and rates).
    #[inline]
    fn first_exit(&self, mode: Mode, x0: &State, x1: &State, h: f64) -> Option<Exit> {
        // The common case, inline: both twists end in their regions and move monotonically.
        let quiet = Element::BOTH.iter().all(|&element| {
            let law = self.law(element);
            let region = match element {
                Element::Clutch => mode.clutch,
                Element::Backlash => mode.backlash,
            };
            let i = element.twist_index();
            matches!(law, SpringLaw::Linear { .. })
                || (law.region(x1[i]) == region && self.twist_rate(element, x0) * self.twist_rate(element, x1) >= 0.0)
        });
        if quiet { None } else { self.first_exit_slow(mode, x0, x1, h) }
    }

    #[cold]
    #[inline(never)]
    fn first_exit_slow(&self, mode: Mode, x0: &State, x1: &State, h: f64) -> Option<Exit> {
        let mut best: Option<Exit> = None;
        for element in Element::BOTH {
            let law = self.law(element);
            if matches!(law, SpringLaw::Linear { .. }) {
                continue;
            }
            let region = match element {
                Element::Clutch => mode.clutch,
                Element::Backlash => mode.backlash,
            };
            let i = element.twist_index();
            let (g0, g1) = (x0[i], x1[i]);
            let (d0, d1) = (self.twist_rate(element, x0) * h, self.twist_rate(element, x1) * h);
            // Same region at both ends and a monotone twist: no exit (the common case).
            if law.region(g1) == region && d0 * d1 >= 0.0 {
                continue;
            }
            let hull = HermiteHull::new(g0, d0, g1, d1);
            for dir in [1.0, -1.0] {
                let Some(boundary) = law.exit_boundary(region, dir) else { continue };
                if hull.clear_of(boundary, dir) {
                    continue;
                }
                // q > 0 means "beyond the boundary", i.e. outside `region`.
                let q = |s: f64| dir * (hermite(g0, d0, g1, d1, s) - boundary);
                let Some(s) = first_positive(q) else { continue };
                if best.is_none_or(|b| s < b.s) {
                    let next = SpringLaw::region_after(region, dir);
                    best = Some(Exit { element, s, boundary, next });
                }
            }
        }
        best
    }

    /// The state `t ≤ h` seconds after `x` in `mode` (te held): the mode's propagators over `h`,
    /// `h/2`, `h/4`, … taken greedily, then the Taylor series for the rest (shorter than the
    /// shortest of them, so within its reach). Exact as the exponential of `t` up to rounding and
    /// the drag's trapezoidal rule (applied per piece, so no less accurate), at a few
    /// matrix–vector products instead of a 10×10 exponential.
    fn flow(&self, mode: Mode, x: &State, te: f64, t: f64) -> State {
        let drag = self.model.drag_coefficient();
        let exact = || ModePropagator::new(&self.model, mode, t).apply(drag, x, te);
        let (Some(full), Some(part)) = (&self.table[mode.index()], self.partial(mode)) else {
            return exact();
        };
        let (mut y, mut left, mut len) = (*x, t, self.h);
        if left >= len {
            y = full.apply(drag, &y, te);
            left -= len;
        }
        for p in &part.halves {
            len *= 0.5;
            if left >= len {
                y = p.apply(drag, &y, te);
                left -= len;
            }
        }
        if left == 0.0 {
            return y;
        }
        part.taylor.shift(&self.model, &y, te, left).unwrap_or_else(exact)
    }

    /// Propagates `x` exactly (in `mode`) to the located exit within a segment of length `rem`,
    /// refining the time by Newton's method on the exact twist; returns `(time, state)` with the
    /// twist placed on the boundary.
    fn propagate_to_exit(&self, mode: Mode, x: &State, te: f64, rem: f64, exit: Exit) -> (f64, State) {
        let i = exit.element.twist_index();
        let tol = 1e-13 + 1e-10 * exit.boundary.abs();
        let mut tau = exit.s * rem;
        let mut xe = self.flow(mode, x, te, tau);
        for _ in 0..6 {
            let err = xe[i] - exit.boundary;
            if err.abs() <= tol {
                break;
            }
            let rate = self.twist_rate(exit.element, &xe);
            let next = (tau - err / rate).clamp(0.0, rem);
            if !next.is_finite() || next == tau {
                break;
            }
            // Small corrections (the usual case after the cubic estimate) move the exact state
            // by its Taylor series.
            let shifted = self.partial(mode).and_then(|p| p.taylor.shift(&self.model, &xe, te, next - tau));
            xe = shifted.unwrap_or_else(|| self.flow(mode, x, te, next));
            tau = next;
        }
        // Place the twist on the boundary; the residual is at rounding level after convergence
        // and bounded by the cubic estimate's error otherwise.
        if (xe[i] - exit.boundary).abs() <= 1e-6 * exit.boundary.abs().max(1e-6) {
            xe[i] = exit.boundary;
        }
        (tau, xe)
    }
}

type Aug = SMatrix<f64, 10, 10>;

/// `e^m` by scaling and squaring with the [7/7] Padé approximant (Higham 2005: for
/// `‖m/2ˢ‖₁ ≤ 0.95` its backward error is below the unit roundoff). Cheaper than the generic
/// `exp` (no norm estimation of matrix powers, a lower degree) for these small balanced matrices;
/// a test holds it to the generic one. Located switches make two of these each, so the AVX2
/// build is taken where the CPU has it (same bits).
///
/// `chain`, if given, receives the squares before the last one: `e^{m/2ˢ}, …, e^{m/2}`.
fn expm(m: &Aug, chain: Option<&mut Vec<Aug>>) -> Aug {
    #[cfg(target_arch = "x86_64")]
    if crate::cpu::avx2() {
        // SAFETY: the CPU has AVX2 (checked by `avx2`).
        return unsafe { expm_avx2(m, chain) };
    }
    expm_portable(m, chain)
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn expm_avx2(m: &Aug, chain: Option<&mut Vec<Aug>>) -> Aug {
    expm_portable(m, chain)
}

#[inline(always)]
fn expm_portable(m: &Aug, mut chain: Option<&mut Vec<Aug>>) -> Aug {
    const THETA: f64 = 0.95;
    const B: [f64; 8] = [17_297_280.0, 8_648_640.0, 1_995_840.0, 277_200.0, 25_200.0, 1_512.0, 56.0, 1.0];
    let norm = (0..10).map(|j| m.column(j).abs().sum()).fold(0.0, f64::max);
    if !norm.is_finite() {
        return Aug::from_element(f64::NAN);
    }
    let s = if norm > THETA { (norm / THETA).log2().ceil() as i32 } else { 0 };
    let a = m * 2f64.powi(-s);
    let a2 = mul(&a, &a);
    let a4 = mul(&a2, &a2);
    let a6 = mul(&a4, &a2);
    let id = Aug::identity();
    let u = mul(&a, &(a6 * B[7] + a4 * B[5] + a2 * B[3] + id * B[1]));
    let v = a6 * B[6] + a4 * B[4] + a2 * B[2] + id * B[0];
    let mut r = match (v - u).lu().solve(&(v + u)) {
        Some(r) => r,
        None => return m.exp(),
    };
    for _ in 0..s {
        if let Some(c) = chain.as_deref_mut() {
            c.push(r);
        }
        r = mul(&r, &r);
    }
    r
}

/// `a · b` in nalgebra's order of operations (column by column, `c = a₀ b₀ⱼ`, then
/// `c += aₖ bₖⱼ`), so the same bits as its `*`; inlined, so that it takes the caller's vector
/// width (nalgebra's generic product is a call compiled for baseline x86-64).
#[inline(always)]
fn mul(a: &Aug, b: &Aug) -> Aug {
    const N: usize = 10;
    let (a, b) = (a.as_slice(), b.as_slice());
    let mut c = [0.0f64; N * N];
    for (cj, bj) in c.chunks_exact_mut(N).zip(b.chunks_exact(N)) {
        for (ci, &ai) in cj.iter_mut().zip(&a[..N]) {
            *ci = ai * bj[0];
        }
        for (ak, &bkj) in a.chunks_exact(N).zip(bj).skip(1) {
            for (ci, &aik) in cj.iter_mut().zip(ak) {
                *ci += aik * bkj;
            }
        }
    }
    Aug::from_column_slice(&c)
}

/// Short moves of the state inside one mode by the Taylor series of the affine flow:
/// `x(ε) = x + Σₖ εᵏ/k! Aᵏ⁻¹ f(x)`, `f = A x + c + b·te − d·Tl(ωw)` the mode's derivative with
/// the drag held, then the drag's change by the trapezoidal rule on `Γd(ε) = Σₖ εᵏ/k! Aᵏ⁻¹ d`,
/// as [`ModePropagator::apply`] does. Valid while
/// the reach `‖Ã‖ |ε| ≤ 1` in the balanced coordinates of [`ModePropagator::new`] (`‖Ã‖` the
/// smaller of its 1- and ∞-norms); the series is cut where the bound `reachᵏ/k!` of the next term
/// falls below 1e-17 of the move (8 terms at reach 0.05, 18 at reach 1).
#[derive(Clone, Debug)]
struct TaylorShift {
    a: Matrix,
    c: State,
    b: State,
    /// `Aᵏ d` for `k < MAX_TERMS` (the drag response's series).
    ad: Vec<State>,
    /// `‖D⁻¹AD‖`.
    norm: f64,
}

impl TaylorShift {
    const MAX_REACH: f64 = 1.0;
    const TOL: f64 = 1e-17;
    const MAX_TERMS: usize = 24;

    fn new(model: &Driveline, mode: Mode) -> Self {
        let (a, c) = model.affine(mode);
        let d = balance(&a);
        let sc = |i: usize| if i < 3 { d } else { 1.0 };
        let ab = |i: usize, j: usize| (a[(i, j)] * sc(j) / sc(i)).abs();
        let rows = (0..7).map(|i| (0..7).map(|j| ab(i, j)).sum::<f64>()).fold(0.0, f64::max);
        let cols = (0..7).map(|j| (0..7).map(|i| ab(i, j)).sum::<f64>()).fold(0.0, f64::max);
        let b = model.torque_input();
        let ad = std::iter::successors(Some(model.drag_input()), |v| Some(a * v)).take(Self::MAX_TERMS).collect();
        Self { a, c, b, ad, norm: rows.min(cols) }
    }

    fn shift(&self, model: &Driveline, x: &State, te: f64, eps: f64) -> Option<State> {
        let reach = self.norm * eps.abs();
        if reach.is_nan() || reach > Self::MAX_REACH {
            return None;
        }
        let drag = model.drag_coefficient();
        let w = idx::WHEEL_SPEED;
        let tl0 = drag * x[w] * x[w].abs();
        let mut term = (self.a * x + self.c + self.b * te - self.ad[0] * tl0) * eps;
        let mut out = x + term;
        let mut gd = self.ad[0] * eps;
        // `bound` is reachᵏ/k!, the next term's size relative to the first.
        let (mut bound, mut coef) = (reach, eps);
        for k in 2..=Self::MAX_TERMS {
            bound *= reach / k as f64;
            if bound < Self::TOL {
                break;
            }
            term = self.a * term * (eps / k as f64);
            out += term;
            coef *= eps / k as f64;
            gd.axpy(coef, &self.ad[k - 1], 1.0);
        }
        let tl1 = drag * out[w] * out[w].abs();
        out.axpy(-0.5 * (tl1 - tl0), &gd, 1.0);
        Some(out)
    }
}

/// The twist scaling that balances the kinematic and spring entries of `a` (see
/// [`ModePropagator::new`]).
fn balance(a: &Matrix) -> f64 {
    let (mut ts, mut st) = (0.0f64, 0.0f64);
    for i in 0..3 {
        for j in 3..7 {
            ts = ts.max(a[(i, j)].abs());
            st = st.max(a[(j, i)].abs());
        }
    }
    if ts > 0.0 && st > 0.0 { (ts / st).sqrt() } else { 1.0 }
}

/// Cubic Hermite interpolant on s ∈ [0, 1] with values `g0, g1` and slopes `d0, d1` (per unit s).
#[inline]
fn hermite(g0: f64, d0: f64, g1: f64, d1: f64, s: f64) -> f64 {
    let s2 = s * s;
    let s3 = s2 * s;
    (2.0 * s3 - 3.0 * s2 + 1.0) * g0 + (s3 - 2.0 * s2 + s) * d0 + (-2.0 * s3 + 3.0 * s2) * g1 + (s3 - s2) * d1
}

/// Bounds of the cubic Hermite interpolant on [0, 1]: the hull of its Bernstein control points
/// `g0, g0 + d0/3, g1 − d1/3, g1`, which contains the curve. Most slow-path checks are a twist
/// whose rate changed sign far from any boundary; the hull rules those out without the scan.
/// Generic, so that lanes rule them out as vectors (same bits).
struct HermiteHull<T = f64> {
    lo: T,
    hi: T,
    /// Above the rounding of [`hermite`] at any sample (some hundreds of ulp of the data's size).
    margin: T,
}

impl<T: Real> HermiteHull<T> {
    #[inline(always)]
    fn new(g0: T, d0: T, g1: T, d1: T) -> Self {
        let third = T::splat(1.0 / 3.0);
        let (b1, b2) = (g0 + d0 * third, g1 - d1 * third);
        Self {
            lo: g0.lesser(g1).lesser(b1.lesser(b2)),
            hi: g0.greater(g1).greater(b1.greater(b2)),
            margin: T::splat(1e-13) * ((g0.abs() + g1.abs()) + (d0.abs() + d1.abs())),
        }
    }

    /// The interpolant stays below `boundary` (false for NaN data).
    #[inline(always)]
    fn clear_below(&self, boundary: T) -> T::Mask {
        (self.hi + self.margin).lt(boundary)
    }

    /// The interpolant stays above `boundary` (false for NaN data).
    #[inline(always)]
    fn clear_above(&self, boundary: T) -> T::Mask {
        (self.lo - self.margin).gt(boundary)
    }
}

impl HermiteHull {
    /// The interpolant stays on the near side of `boundary` when moving in direction `dir`, so
    /// [`first_positive`] would find no sample beyond it (false for NaN data: scan then).
    #[inline]
    fn clear_of(&self, boundary: f64, dir: f64) -> bool {
        if dir > 0.0 { self.clear_below(boundary) } else { self.clear_above(boundary) }
    }
}

/// The first s in (0, 1] where `q(s) > 0`, taking s = 0 as inside; found by sampling, then to
/// 1e-9 by the Illinois variant of false position on the bracketing interval (a handful of
/// evaluations where bisection takes ~26), falling back to the midpoint where false position
/// would not shrink the interval. Newton on the exact flow refines it.
fn first_positive(q: impl Fn(f64) -> f64) -> Option<f64> {
    let mut lo = 0.0;
    let mut q_lo = q(0.0).min(0.0);
    for k in 1..=SCAN_POINTS {
        let mut hi = k as f64 / SCAN_POINTS as f64;
        let mut q_hi = q(hi);
        if q_hi > 0.0 {
            // +1 after moving `hi`, −1 after moving `lo` (Illinois halves the stale end's value).
            let mut side = 0;
            for _ in 0..60 {
                if hi - lo < 1e-9 {
                    break;
                }
                let mut s = lo - q_lo * (hi - lo) / (q_hi - q_lo);
                if !(s > lo && s < hi) {
                    s = 0.5 * (lo + hi);
                }
                let v = q(s);
                if v > 0.0 {
                    (hi, q_hi) = (s, v);
                    if side == 1 {
                        q_lo *= 0.5;
                    }
                    side = 1;
                } else {
                    (lo, q_lo) = (s, v.min(0.0));
                    if side == -1 {
                        q_hi *= 0.5;
                    }
                    side = -1;
                }
            }
            return Some(hi);
        }
        (lo, q_lo) = (hi, q_hi.min(0.0));
    }
    None
}

/// Per-mode propagators over one substep length: the precomputed table when the length is the
/// integrator's own substep, otherwise computed on first use (allocated only then).
struct Propagators<'a> {
    fixed: Option<&'a [Option<ModePropagator>]>,
    dt: f64,
    cache: Vec<Option<ModePropagator>>,
}

impl Propagators<'_> {
    #[inline(always)]
    fn get(&mut self, model: &Driveline, mode: Mode) -> &ModePropagator {
        if let Some(Some(p)) = self.fixed.map(|t| &t[mode.index()]) {
            return p;
        }
        self.computed(model, mode)
    }

    /// The propagator over a length other than the integrator's own (kept out of line so the
    /// table lookup above inlines into the batch's substep).
    #[inline(never)]
    fn computed(&mut self, model: &Driveline, mode: Mode) -> &ModePropagator {
        let i = mode.index();
        if self.cache.is_empty() {
            self.cache.resize(Mode::COUNT, None);
        }
        self.cache[i].get_or_insert_with(|| ModePropagator::new(model, mode, self.dt))
    }
}

impl PiecewiseExact {
    /// One substep of the integrator's own length `h` (the batch engine's inner loop: no
    /// substep count, no table lookup indirection).
    #[inline(always)]
    pub fn substep_own(&self, x: &mut State, te: f64) {
        if x.iter().all(|v| v.is_finite()) {
            self.substep(x, self.h, te, &mut Propagators { fixed: Some(&self.table), dt: self.h, cache: Vec::new() });
        }
    }
}

/// How [`PiecewiseExact::substep_lanes`] tests its lanes for a switch, and what it saw.
///
/// A twist's lanes are quiet when each ends the substep in its region, moving monotonically; the
/// others need the hull test of their interpolants. Lazy (`eager` false), a twist's hulls are
/// computed only when one of its lanes is not quiet, the cheapest way while that is rare. Under
/// random actions a third of the twist tests have such a lane (836 of 2 555 a step at N = 1024),
/// and the branch on it is mispredicted so often that computing the hulls every time is faster.
/// Measured against lazy tests only (TipIn-v0, N = 1024, one thread, interleaved pairs): hulls
/// always, 0.93 of the step time with random actions and 1.07 with a held command; chosen per
/// step from the last one's counts ([`SwitchWatch::eager_next`]), 0.90 and 1.01. Either way gives
/// the same bits: the hulls only send lanes the long way, which tests them again.
#[derive(Clone, Copy, Debug, Default)]
pub struct SwitchWatch {
    /// Compute the hulls on every substep.
    pub eager: bool,
    /// Vector substeps tested, and those with a lane not quiet.
    pub substeps: u64,
    pub busy: u64,
}

impl SwitchWatch {
    /// Whether the next substeps should be eager, after these counts: when more than a third of
    /// the vector substeps had a lane not quiet (a held command has under 1 %, random actions
    /// over half; a third is about where the lazy way's mispredictions cost what the hulls do).
    pub fn eager_next(busy: u64, substeps: u64) -> bool {
        3 * busy > substeps
    }
}

/// [`W`] instances of one plant stepped together (the batch engine's lanes).
impl PiecewiseExact {
    /// [`PiecewiseExact::substep_own`] of every lane: the lanes' propagators applied as lane
    /// vectors, one pass per mode present; lanes that may switch mode during the substep (and
    /// non-finite ones) are then stepped again from their start by `substep_own`, so every lane
    /// gets the bits it gets alone. `watch` says how to test for switches and counts what it saw.
    #[inline(always)]
    pub fn substep_lanes(&self, x: &mut [F; NX], te: F, watch: &mut SwitchWatch) {
        // The passes write the end `y` over the lanes' state from a copy `x` of the start: one
        // copy of the state a substep (ending in a second array copied back took two, each a
        // `memcpy` call).
        let start = *x;
        let (x, y) = (&start, x);
        let drag = self.model.drag_coefficient();
        let (clutch, backlash) = (&self.model.clutch, &self.model.backlash);
        let codes = [clutch.region_code(x[idx::CLUTCH_TWIST]), backlash.region_code(x[idx::BACKLASH_TWIST])];
        let mode = F::splat(3.0) * codes[0] + codes[1];
        let mut slow = M::NONE;
        let mut left = M::ALL;
        while let Some(l) = left.first() {
            let m = mode.0[l];
            let these = mode.eq(F::splat(m));
            match &self.table[m as usize] {
                Some(p) if these.all() => p.apply_into(drag, x, te, y),
                Some(p) => {
                    let z = p.apply_to(drag, x, te);
                    for (y, z) in y.iter_mut().zip(z) {
                        *y = F::select(these, z, *y);
                    }
                }
                None => slow = slow | these,
            }
            left = left & !these;
        }
        // Non-finite lanes (which `substep_own` leaves as they are): a non-finite start makes the
        // end non-finite (every column of a propagator has a nonzero diagonal), and so its sum;
        // a sum that overflows only sends a finite lane the long way.
        let sum = y.iter().fold(F::splat(0.0), |a, &b| a + b);
        slow = slow | !sum.finite();
        if self.locate_events {
            let (mut tested, mut busy) = (false, false);
            for (element, code) in Element::BOTH.into_iter().zip(codes) {
                let SpringLaw::TwoStage { alpha, .. } = *self.law(element) else { continue };
                let i = element.twist_index();
                let (r0, r1) = (self.twist_rate_of(element, x), self.twist_rate_of(element, y));
                // The quiet case of `first_exit`: the twist ends in its region, moving monotonically.
                let quiet = self.law(element).region_code(y[i]).eq(code) & (r0 * r1).ge(F::splat(0.0));
                let all_quiet = quiet.all();
                (tested, busy) = (true, busy | !all_quiet);
                if all_quiet && !watch.eager {
                    continue;
                }
                // Else the first test of `first_exit_slow`: the interpolant's hull clear of the
                // region's boundaries (an inner twist has two, a second-stage one the knee).
                let h = F::splat(self.h);
                let hull = HermiteHull::new(x[i], r0 * h, y[i], r1 * h);
                let (c, inner) = (F::splat, code.eq(F::splat(1.0)));
                let below = code.eq(c(2.0)) | hull.clear_below(F::select(inner, c(alpha), c(-alpha)));
                let above = code.eq(c(0.0)) | hull.clear_above(F::select(inner, c(-alpha), c(alpha)));
                slow = slow | !(quiet | (below & above));
            }
            // (A plant of linear springs, such as the compensator's twin, has nothing to count.)
            watch.substeps += u64::from(tested);
            watch.busy += u64::from(busy);
        }
        if slow.any() {
            self.substep_lanes_slow(x, y, te, slow);
        }
    }

    /// The lanes `slow` of [`PiecewiseExact::substep_lanes`] one at a time, from their start
    /// `x0`; `x` holds their ends in the mode they start in, where they have propagators.
    #[cold]
    #[inline(never)]
    fn substep_lanes_slow(&self, x0: &[F; NX], x: &mut [F; NX], te: F, slow: M) {
        for l in slow.lanes() {
            // A non-finite lane keeps its start, as `substep_own` leaves it.
            let mut xl = State::from_fn(|v, _| x0[v].0[l]);
            if xl.iter().all(|v| v.is_finite()) {
                let mode = self.model.mode_of(&xl);
                if self.table[mode.index()].is_some() {
                    let first = State::from_fn(|v, _| x[v].0[l]);
                    self.substep_from(&mut xl, mode, first, self.h, te.0[l]);
                } else {
                    self.substep_own(&mut xl, te.0[l]);
                }
            }
            for (v, lanes) in x.iter_mut().enumerate() {
                lanes.0[l] = xl[v];
            }
        }
    }
}

impl Integrator for PiecewiseExact {
    fn advance(&self, x: &mut State, dt: f64, te: f64) {
        if dt.is_nan() || dt <= 0.0 {
            return;
        }
        let n = substeps(dt, self.h);
        let hs = dt / n as f64;
        let own = (hs - self.h).abs() <= 1e-12 * self.h;
        let mut props = Propagators { fixed: own.then_some(self.table.as_slice()), dt: hs, cache: Vec::new() };
        for _ in 0..n {
            if !x.iter().all(|v| v.is_finite()) {
                return;
            }
            self.substep(x, hs, te, &mut props);
        }
    }

    fn model(&self) -> &Driveline {
        &self.model
    }

    fn max_substep(&self) -> f64 {
        self.h
    }

    fn label(&self) -> String {
        let events = if self.locate_events { "" } else { ", no event location" };
        format!("exact h={} ms{events}", self.h * 1e3)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::integrator::Rk4;
    use crate::lanes::W;
    use crate::model::{ModelKind, NX};
    use crate::params::DrivelineParams;

    #[test]
    fn pade_exponential_matches_the_generic_one() {
        for kind in [ModelKind::Nonlinear, ModelKind::Linear] {
            let m = Driveline::new(DrivelineParams::default(), kind).unwrap();
            for mode in m.modes() {
                for dt in [1e-7, 3.3e-5, 4e-4, 1e-3, 1e-2] {
                    let p = ModePropagator::new(&m, mode, dt);
                    // The generic exponential of the unbalanced augmented matrix.
                    let (a, c) = m.affine(mode);
                    let mut big = SMatrix::<f64, 10, 10>::zeros();
                    big.fixed_view_mut::<7, 7>(0, 0).copy_from(&(a * dt));
                    big.fixed_view_mut::<7, 1>(0, 7).copy_from(&(c * dt));
                    big.fixed_view_mut::<7, 1>(0, 8).copy_from(&(m.torque_input() * dt));
                    big.fixed_view_mut::<7, 1>(0, 9).copy_from(&(m.drag_input() * dt));
                    let e = big.exp();
                    let rel = |x: f64, y: f64, scale: f64| (x - y).abs() / scale.max(1e-300);
                    let phi_scale = e.fixed_view::<7, 7>(0, 0).abs().max();
                    for i in 0..7 {
                        for j in 0..7 {
                            assert!(
                                rel(p.phi[(i, j)], e[(i, j)], phi_scale) < 1e-10,
                                "{mode:?} {dt} phi {i},{j}: {} vs {} (scale {phi_scale})",
                                p.phi[(i, j)],
                                e[(i, j)]
                            );
                        }
                        for (k, g) in [(7, &p.gc), (8, &p.gb), (9, &p.gd)] {
                            let scale = e.fixed_view::<7, 1>(0, k).abs().max();
                            assert!(rel(g[i], e[(i, k)], scale) < 1e-10, "{mode:?} {dt} col {k} row {i}");
                        }
                    }
                }
            }
        }
    }

    #[test]
    fn product_has_nalgebras_bits() {
        let mut rng = crate::rng::Rng::new(11);
        for _ in 0..200 {
            let a = Aug::from_fn(|_, _| rng.range(-1.0, 1.0) * 10f64.powf(rng.range(-6.0, 6.0)));
            let b = Aug::from_fn(|_, _| rng.range(-1.0, 1.0) * 10f64.powf(rng.range(-6.0, 6.0)));
            let (ours, theirs) = (mul(&a, &b), a * b);
            assert!(ours.iter().zip(theirs.iter()).all(|(x, y)| x.to_bits() == y.to_bits()));
        }
    }

    #[test]
    fn exponential_builds_give_the_same_bits() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        for mode in m.modes() {
            for dt in [3.3e-5, 4e-4, 1e-3, 1e-2] {
                let fast = ModePropagator::new(&m, mode, dt);
                crate::cpu::PORTABLE_ONLY.store(true, std::sync::atomic::Ordering::Relaxed);
                let portable = ModePropagator::new(&m, mode, dt);
                crate::cpu::PORTABLE_ONLY.store(false, std::sync::atomic::Ordering::Relaxed);
                let bits = |p: &ModePropagator| {
                    p.phi
                        .iter()
                        .chain(p.gc.iter())
                        .chain(p.gb.iter())
                        .chain(p.gd.iter())
                        .map(|v| v.to_bits())
                        .collect::<Vec<_>>()
                };
                assert_eq!(bits(&fast), bits(&portable), "{mode:?} {dt}");
            }
        }
    }

    #[test]
    fn ladder_halves_the_substep_and_starts_with_its_propagator() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        for mode in m.modes() {
            let ladder = ModePropagator::ladder(&m, mode, 1e-3);
            let full = ModePropagator::new(&m, mode, 1e-3);
            assert!(full.phi.iter().zip(ladder[0].phi.iter()).all(|(a, b)| a.to_bits() == b.to_bits()), "{mode:?}");
            for (k, p) in ladder.iter().enumerate() {
                let direct = ModePropagator::new(&m, mode, 1e-3 / f64::from(1u32 << k));
                assert!((p.phi - direct.phi).abs().max() <= 1e-12 * direct.phi.abs().max(), "{mode:?} level {k}");
                assert!((p.gb - direct.gb).norm() <= 1e-12 * direct.gb.norm(), "{mode:?} level {k}");
            }
        }
    }

    #[test]
    fn partial_flow_matches_the_exponential_of_its_length() {
        // The switch path's ladder-and-Taylor move against one exponential over the same time,
        // for lengths across the ladder's levels and the Taylor remainder.
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        let exact = PiecewiseExact::new(m, 1e-3);
        let mut rng = crate::rng::Rng::new(3);
        let drag = m.drag_coefficient();
        let mut worst = 0.0f64;
        for mode in m.modes() {
            for _ in 0..200 {
                let x = State::from([
                    rng.range(-0.02, 0.02),
                    rng.range(-0.1, 0.1),
                    rng.range(-0.01, 0.01),
                    rng.range(50.0, 300.0),
                    rng.range(50.0, 300.0),
                    rng.range(3.0, 25.0),
                    rng.range(3.0, 25.0),
                ]);
                let t = 1e-3 * rng.range(0.0, 1.0).powi(3);
                let te = rng.range(-100.0, 300.0);
                let ours = exact.flow(mode, &x, te, t);
                let single = ModePropagator::new(&m, mode, t).apply(drag, &x, te);
                // The reference: the same exact affine flow with the drag's trapezoidal rule on
                // 256 pieces (its error is then far below either move's).
                let piece = ModePropagator::new(&m, mode, t / 256.0);
                let mut reference = x;
                for _ in 0..256 {
                    reference = piece.apply(drag, &reference, te);
                }
                // Scaled per variable (twists and speeds move by very different amounts), with room
                // for the reference's own rounding over its 256 pieces.
                for i in 0..NX {
                    let scale = (reference[i] - x[i]).abs() + 1e-12 * x[i].abs().max(1e-3);
                    let (e_ours, e_single) = ((ours[i] - reference[i]).abs(), (single[i] - reference[i]).abs());
                    worst = worst.max(e_ours / (1e-9 * scale + e_single + 1e-12 * x[i].abs()));
                    assert!(
                        e_ours <= 1e-9 * scale + 3.0 * e_single + 1e-12 * x[i].abs(),
                        "{mode:?} t={t:e} var {i}: error {e_ours:e} (one exponential {e_single:e}, move {scale:e})"
                    );
                }
            }
            assert_eq!(exact.flow(mode, &State::zeros(), 0.0, 0.0), State::zeros());
        }
        eprintln!("worst error of the partial flow against the exponential's: {worst}");
    }

    #[test]
    fn apply_to_lanes_gives_the_bits_of_apply() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        let mut rng = crate::rng::Rng::new(3);
        let drag = m.drag_coefficient();
        for mode in m.modes() {
            let p = ModePropagator::new(&m, mode, 1e-3);
            for _ in 0..300 {
                let xs: Vec<State> = (0..W).map(|_| State::from_fn(|_, _| rng.range(-50.0, 50.0))).collect();
                let te = F::from_fn(|_| rng.range(-200.0, 300.0));
                let lanes: [F; NX] = std::array::from_fn(|v| F::from_fn(|l| xs[l][v]));
                let got = p.apply_to(drag, &lanes, te);
                for (l, x) in xs.iter().enumerate() {
                    let want = p.apply(drag, x, te.0[l]);
                    for v in 0..NX {
                        assert_eq!(got[v].0[l].to_bits(), want[v].to_bits(), "{mode:?} lane {l} var {v}");
                    }
                }
            }
        }
    }

    #[test]
    fn hermite_interpolates() {
        assert_eq!(hermite(1.0, 5.0, 2.0, -3.0, 0.0), 1.0);
        assert!((hermite(1.0, 5.0, 2.0, -3.0, 1.0) - 2.0).abs() < 1e-15);
        // Reproduces a cubic exactly.
        let f = |s: f64| 0.3 - 1.2 * s + 2.0 * s * s - 0.7 * s * s * s;
        let df = |s: f64| -1.2 + 4.0 * s - 2.1 * s * s;
        for s in [0.1, 0.5, 0.77] {
            assert!((hermite(f(0.0), df(0.0), f(1.0), df(1.0), s) - f(s)).abs() < 1e-14);
        }
    }

    #[test]
    fn first_positive_finds_the_first_crossing() {
        // Random cubics against a plain bisection from the same first positive sample.
        let mut rng = crate::rng::Rng::new(9);
        let mut found = 0;
        for _ in 0..20_000 {
            let (g0, g1) = (rng.range(-1.0, 0.0), rng.range(-1.0, 1.0));
            let (d0, d1) = (rng.range(-4.0, 4.0), rng.range(-4.0, 4.0));
            let q = |s: f64| hermite(g0, d0, g1, d1, s);
            let first_sample = (1..=SCAN_POINTS).map(|k| k as f64 / SCAN_POINTS as f64).find(|&s| q(s) > 0.0);
            let got = first_positive(q);
            assert_eq!(got.is_some(), first_sample.is_some());
            let (Some(s), Some(hi)) = (got, first_sample) else { continue };
            found += 1;
            let (mut a, mut b) = (hi - 1.0 / SCAN_POINTS as f64, hi);
            while b - a > 1e-13 {
                let m = 0.5 * (a + b);
                if q(m) > 0.0 { b = m } else { a = m }
            }
            assert!(q(s) > 0.0 && (s - b).abs() < 2e-9, "{s} vs {b}");
        }
        assert!(found > 5_000, "{found}");
    }

    #[test]
    fn hermite_hull_never_hides_a_crossing() {
        // Random data near a boundary: whenever the hull says clear, the scan finds nothing (with
        // the endpoints alone in place of the hull, this finds crossings it would hide).
        let mut rng = crate::rng::Rng::new(5);
        let mut cleared = 0;
        for _ in 0..200_000 {
            let (g0, g1) = (rng.range(-1.0, 1.0), rng.range(-1.0, 1.0));
            let (d0, d1) = (rng.range(-3.0, 3.0), rng.range(-3.0, 3.0));
            let hull = HermiteHull::new(g0, d0, g1, d1);
            for (boundary, dir) in [(rng.range(0.5, 2.0), 1.0), (rng.range(-2.0, -0.5), -1.0)] {
                if hull.clear_of(boundary, dir) {
                    cleared += 1;
                    let q = |s: f64| dir * (hermite(g0, d0, g1, d1, s) - boundary);
                    assert!(first_positive(q).is_none(), "hull cleared a crossing: {g0} {d0} {g1} {d1} {boundary}");
                }
            }
        }
        // It rules out most cases (the point of it).
        assert!(cleared > 200_000, "cleared {cleared} of 400000");
        let nan = HermiteHull::new(f64::NAN, 0.0, 0.0, 0.0);
        assert!(!nan.clear_of(1.0, 1.0) && !nan.clear_of(-1.0, -1.0));
    }

    #[test]
    fn linear_twin_matches_fine_rk4() {
        // No switches in the linear twin: the exact scheme is exact up to drag and rounding.
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Linear).unwrap();
        let exact = PiecewiseExact::new(m, 1e-3);
        let rk4 = Rk4::new(m, 1e-5);
        let (mut a, mut b) = (State::zeros(), State::zeros());
        for k in 0..200 {
            let te = if k < 100 { 150.0 } else { -40.0 };
            exact.advance(&mut a, 0.01, te);
            rk4.advance(&mut b, 0.01, te);
        }
        let (oa, ob) = (m.outputs(&a), m.outputs(&b));
        assert!((oa.accel - ob.accel).abs() < 1e-6, "{} vs {}", oa.accel, ob.accel);
        assert!((a - b).norm() < 1e-6 * b.norm());
    }

    #[test]
    fn odd_substep_lengths_use_local_propagators() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        let exact = PiecewiseExact::new(m, 1e-3);
        let (mut a, mut b) = (State::zeros(), State::zeros());
        // 7 ms in one call (7 own substeps) vs 3.5 ms twice (4 substeps of 0.875 ms each).
        exact.advance(&mut a, 0.007, 80.0);
        exact.advance(&mut b, 0.0035, 80.0);
        exact.advance(&mut b, 0.0035, 80.0);
        assert!((a - b).norm() <= 1e-9 * a.norm(), "{a:?} vs {b:?}");
    }

    #[test]
    fn nan_state_does_not_panic() {
        let m = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
        let exact = PiecewiseExact::new(m, 1e-3);
        let mut x = State::from([f64::NAN, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0]);
        exact.advance(&mut x, 0.01, 10.0);
        assert!(x.iter().any(|v| v.is_nan()));
    }
}

//! Per-episode scenarios: the driver's pedal for TipIn, the speed reference for SpeedTracking,
//! both drawn from an instance's own RNG at reset.

use nalgebra::Matrix2;

use crate::input::{second_order_step, second_order_step_state};
use crate::lanes::{F, M, Real, W};
use crate::rigid::RigidDriveline;
use crate::rng::Rng;
use crate::tasks::TORQUE_LIMITS;

/// A TipIn episode: steady state at `t0`, then at `onset` the demand moves to `t1` through the
/// pedal filter `ωn²/(s² + 2ζωn s + ωn²)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct TipInScenario {
    /// Initial constant torque [N·m], U[0, 150].
    pub t0: f64,
    /// Final demand [N·m], U[−80, 400].
    pub t1: f64,
    /// Time the pedal moves [s], U[0.2, 1.0].
    pub onset: f64,
    /// Pedal filter damping ratio, U[0.5912, 1.2] (the paper's range).
    pub zeta: f64,
    /// Pedal filter natural frequency [rad/s]: U[2.6667, 3.3832] (the paper's range) for two
    /// thirds of the episodes, U[3.3832, 20] (a faster pedal) for the rest.
    pub omega_n: f64,
}

impl TipInScenario {
    /// Draws a scenario.
    pub fn sample(rng: &mut Rng) -> Self {
        let t0 = rng.range(0.0, 150.0);
        let t1 = rng.range(-80.0, 400.0);
        let onset = rng.range(0.2, 1.0);
        let zeta = rng.range(0.5912, 1.2);
        let fast = rng.uniform() < 1.0 / 3.0;
        let omega_n = if fast { rng.range(3.3832, 20.0) } else { rng.range(2.6667, 3.3832) };
        Self { t0, t1, onset, zeta, omega_n }
    }

    /// The rule for a scenario from outside (a configuration, a snapshot): torques within the
    /// engine's limits, a pedal filter between a slow and a practically instantaneous one
    /// (beyond these its transition matrix takes unbounded work), an onset within a day.
    pub fn check(&self) -> Result<(), String> {
        let (lo, hi) = TORQUE_LIMITS;
        if [self.t0, self.t1].iter().any(|t| !(lo..=hi).contains(t)) {
            return Err(format!("t0 and t1 must be engine torques in [{lo}, {hi}] N*m"));
        }
        if !(0.0..=86_400.0).contains(&self.onset) {
            return Err("onset must be in [0, 86400] s".into());
        }
        if !(self.zeta > 0.0 && self.zeta <= 100.0 && self.omega_n > 0.0 && self.omega_n <= 1000.0) {
            return Err("zeta must be in (0, 100] and omega_n in (0, 1000] rad/s".into());
        }
        Ok(())
    }

    /// The driver's torque demand [N·m] at episode time `t` [s].
    #[inline]
    pub fn demand(&self, t: f64) -> f64 {
        if t < self.onset {
            self.t0
        } else {
            self.t0 + (self.t1 - self.t0) * second_order_step(self.zeta, self.omega_n, t - self.onset)
        }
    }

    /// A sampler of the demand on the grid `t, t + dt, t + 2 dt, ...` (see [`PedalSampler`]).
    #[inline]
    pub fn sampler(&self, transition: &PedalTransition, t: f64) -> PedalSampler {
        let mut s =
            PedalSampler { t, dt: transition.dt, m: transition.m, y: 0.0, dy: 0.0, moving: false, scenario: *self };
        s.sync();
        s
    }

    /// The sampler from `t` on, continuing from the filter's `state` there (a sampler's
    /// [`PedalSampler::state`] at `t`): the closed form is evaluated only until the pedal moves.
    #[inline]
    pub fn resume(&self, transition: &PedalTransition, t: f64, state: PedalState) -> PedalSampler {
        if !state.moving {
            return self.sampler(transition, t);
        }
        let PedalState { y, dy, .. } = state;
        PedalSampler { t, dt: transition.dt, m: transition.m, y, dy, moving: true, scenario: *self }
    }
}

/// The pedal filter's state between control periods, carried by the batch so that a period's
/// sampler starts from it instead of the closed form's `exp` and `sin_cos`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct PedalState {
    /// `y − 1` and `y'` once the pedal moves (zeros before).
    pub y: f64,
    pub dy: f64,
    pub moving: bool,
}

/// The exact transition of the pedal filter's state `(y − 1, y')` over `dt` (`e^{A dt}` of the
/// filter's companion matrix), computed once per episode.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PedalTransition {
    dt: f64,
    m: Matrix2<f64>,
}

impl PedalTransition {
    pub fn new(s: &TipInScenario, dt: f64) -> Self {
        let w = s.omega_n;
        let a = Matrix2::new(0.0, 1.0, -w * w, -2.0 * s.zeta * w);
        Self { dt, m: (a * dt).exp() }
    }
}

/// The demand at successive grid points, by the filter's exact transition instead of the
/// closed form (one `exp`/`sin_cos` at the onset, or at the sampler's start if later, instead of
/// one per sample; agrees with [`TipInScenario::demand`] to rounding).
#[derive(Clone, Copy, Debug)]
pub struct PedalSampler {
    t: f64,
    dt: f64,
    m: Matrix2<f64>,
    /// Filter state `(y − 1, y')` at `t` once the pedal moves.
    y: f64,
    dy: f64,
    moving: bool,
    scenario: TipInScenario,
}

impl PedalSampler {
    fn sync(&mut self) {
        self.moving = self.t >= self.scenario.onset;
        if self.moving {
            (self.y, self.dy) = moving_state(self.scenario.zeta, self.scenario.omega_n, self.t - self.scenario.onset);
        }
    }

    /// The demand at the current grid point.
    #[inline]
    pub fn value(&self) -> f64 {
        let s = &self.scenario;
        demand(self.moving, s.t0, s.t1, self.y)
    }

    /// The filter's state at the current grid point (to resume from, [`TipInScenario::resume`]).
    #[inline]
    pub fn state(&self) -> PedalState {
        PedalState { y: self.y, dy: self.dy, moving: self.moving }
    }

    /// Moves to the next grid point.
    #[inline]
    pub fn advance(&mut self) {
        self.t += self.dt;
        if self.moving {
            let m = &self.m;
            (self.y, self.dy) = filter_step([m[(0, 0)], m[(0, 1)], m[(1, 0)], m[(1, 1)]], self.y, self.dy);
        } else if self.t >= self.scenario.onset {
            self.sync();
        }
    }
}

/// The filter state `(y − 1, y')` a time `since` after the onset, by the closed form.
#[inline]
fn moving_state(zeta: f64, omega_n: f64, since: f64) -> (f64, f64) {
    let (y, dy) = second_order_step_state(zeta, omega_n, since);
    (y - 1.0, dy)
}

/// The demand from the filter state `y − 1` (the sampler's `y`).
#[inline(always)]
fn demand<T: Real>(moving: T::Mask, t0: T, t1: T, y: T) -> T {
    T::select(moving, t1 + (t1 - t0) * y, t0)
}

/// The filter state `(y − 1, y')` one grid step on, `m` its transition row by row.
#[inline(always)]
fn filter_step<T: Real>(m: [T; 4], y: T, dy: T) -> (T, T) {
    (m[0] * y + m[1] * dy, m[2] * y + m[3] * dy)
}

/// [`W`] samplers advanced together (the batch's lane vectors): the lanes whose pedal moves by
/// the filter's transition on lane vectors, the others wait for their onset (as
/// [`PedalSampler::advance`] does, lane by lane).
#[derive(Clone, Copy, Debug)]
pub struct PedalLanes {
    y: F,
    dy: F,
    m: [F; 4],
    t0: F,
    t1: F,
    moving: M,
    /// Each lane's time and onset (the waiting lanes' clocks) and the grid step.
    t: F,
    onset: F,
    dt: F,
    /// The filter's damping and natural frequency (a waiting lane's closed form at its onset).
    zeta: F,
    omega_n: F,
}

impl PedalLanes {
    /// The samplers side by side, read in place (gathering copies of the whole samplers first
    /// took 4 % of a TipIn step's profile samples).
    #[inline(always)]
    pub fn new(each: [&PedalSampler; W]) -> Self {
        let lanes = |f: &dyn Fn(&PedalSampler) -> f64| F::from_fn(|l| f(each[l]));
        Self {
            y: lanes(&|s| s.y),
            dy: lanes(&|s| s.dy),
            m: [lanes(&|s| s.m[(0, 0)]), lanes(&|s| s.m[(0, 1)]), lanes(&|s| s.m[(1, 0)]), lanes(&|s| s.m[(1, 1)])],
            t0: lanes(&|s| s.scenario.t0),
            t1: lanes(&|s| s.scenario.t1),
            moving: M::from_fn(|l| each[l].moving),
            t: lanes(&|s| s.t),
            onset: lanes(&|s| s.scenario.onset),
            dt: lanes(&|s| s.dt),
            zeta: lanes(&|s| s.scenario.zeta),
            omega_n: lanes(&|s| s.scenario.omega_n),
        }
    }

    /// The demands at the current grid point.
    #[inline(always)]
    pub fn value(&self) -> F {
        demand(self.moving, self.t0, self.t1, self.y)
    }

    /// Every lane's [`PedalSampler::state`] (waiting lanes keep zeros), all at once: read lane by
    /// lane inside the caller's write-back loop, the mask was copied whole for each lane.
    #[inline(always)]
    pub fn states(&self) -> [PedalState; W] {
        std::array::from_fn(|l| PedalState { y: self.y.0[l], dy: self.dy.0[l], moving: self.moving.lane(l) })
    }

    /// Moves every lane to the next grid point.
    #[inline(always)]
    pub fn advance(&mut self) {
        // Waiting lanes keep their state (zeros) through the transition, and the clocks matter
        // only to them, as in `PedalSampler::advance`.
        (self.y, self.dy) = filter_step(self.m, self.y, self.dy);
        self.t = self.t + self.dt;
        if !self.moving.all() {
            let starting = !self.moving & self.t.ge(self.onset);
            if starting.any() {
                self.start(starting);
            }
        }
    }

    /// The lanes whose onset has come start moving (from the closed form, as
    /// [`PedalSampler::sync`] does).
    #[cold]
    #[inline(never)]
    fn start(&mut self, lanes: M) {
        for l in lanes.lanes() {
            (self.y.0[l], self.dy.0[l]) =
                moving_state(self.zeta.0[l], self.omega_n.0[l], self.t.0[l] - self.onset.0[l]);
            self.moving = self.moving.with(l);
        }
    }
}

/// A piecewise-linear vehicle-speed reference [m/s] over episode time [s].
#[derive(Clone, Debug, PartialEq)]
pub struct SpeedProfile {
    /// Breakpoints `(t, v)` with increasing t, starting at t = 0; held after the last.
    pub points: Vec<(f64, f64)>,
}

/// Speed range of the stop-and-go references [m/s] (first gear).
pub const SPEED_MAX: f64 = 8.0;
/// Largest reference acceleration magnitude [m/s²].
pub const ACCEL_MAX: f64 = 1.5;

impl SpeedProfile {
    /// Draws a random stop-and-go cycle covering `[0, horizon]` s: a stop, then ramps with
    /// |accel| in [0.5, 1.5] m/s² to speeds in [1, 8] m/s (a full stop one time in four) and
    /// holds of 1–4 s.
    pub fn sample(rng: &mut Rng, horizon: f64) -> Self {
        let mut points = vec![(0.0, 0.0)];
        let mut t = rng.range(0.5, 2.0);
        let mut v = 0.0;
        points.push((t, v));
        while t < horizon {
            let mut target = v;
            for _ in 0..8 {
                target = if v > 0.0 && rng.uniform() < 0.25 { 0.0 } else { rng.range(1.0, SPEED_MAX) };
                if (target - v).abs() >= 0.5 {
                    break;
                }
            }
            let accel = rng.range(0.5, ACCEL_MAX);
            t += (target - v).abs() / accel;
            v = target;
            points.push((t, v));
            t += rng.range(1.0, 4.0);
            points.push((t, v));
        }
        Self { points }
    }

    /// The rule for a profile from outside (a configuration, a snapshot): at most 100 000
    /// points, the first at t = 0, strictly increasing times, speeds within ±100 m/s.
    pub fn check(&self) -> Result<(), String> {
        let p = &self.points;
        if p.len() > 100_000 {
            return Err("at most 100000 points".into());
        }
        if p.iter().any(|&(t, v)| !t.is_finite() || !(-100.0..=100.0).contains(&v)) {
            return Err("times must be finite and speeds in [-100, 100] m/s".into());
        }
        if p.first().is_none_or(|p| p.0 != 0.0) || p.windows(2).any(|w| w[1].0 <= w[0].0) {
            return Err("points must start at t = 0 with strictly increasing times".into());
        }
        Ok(())
    }

    /// Reference speed [m/s] at time `t`.
    pub fn value(&self, t: f64) -> f64 {
        let p = &self.points;
        match p.partition_point(|&(pt, _)| pt <= t) {
            0 => p[0].1,
            k if k == p.len() => p[k - 1].1,
            k => {
                let ((t0, v0), (t1, v1)) = (p[k - 1], p[k]);
                v0 + (v1 - v0) * (t - t0) / (t1 - t0)
            }
        }
    }

    /// Reference acceleration [m/s²] at time `t` (slope of the segment containing t).
    pub fn slope(&self, t: f64) -> f64 {
        let p = &self.points;
        match p.partition_point(|&(pt, _)| pt <= t) {
            0 => 0.0,
            k if k == p.len() => 0.0,
            k => {
                let ((t0, v0), (t1, v1)) = (p[k - 1], p[k]);
                (v1 - v0) / (t1 - t0)
            }
        }
    }

    /// The engine torque [N·m] the rigid driveline needs to follow the reference at time `t`
    /// (the driver model's feedforward, see [`super::DriverModel`]).
    pub fn feedforward(&self, rigid: &RigidDriveline, t: f64) -> f64 {
        let (vr, ar) = (self.value(t), self.slope(t));
        let w = vr / rigid.rw;
        (rigid.inertia * ar / rigid.rw + rigid.damping * w + rigid.drag * w * w.abs()) / rigid.tr
    }
}

/// The scenario of one episode.
#[derive(Clone, Debug, PartialEq)]
pub enum Scenario {
    TipIn(TipInScenario),
    Speed(SpeedProfile),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tip_in_ranges() {
        let mut rng = Rng::new(3);
        let mut fast = 0;
        for _ in 0..3000 {
            let s = TipInScenario::sample(&mut rng);
            assert!((0.0..150.0).contains(&s.t0) && (-80.0..400.0).contains(&s.t1));
            assert!((0.2..1.0).contains(&s.onset) && (0.5912..1.2).contains(&s.zeta));
            assert!((2.6667..20.0).contains(&s.omega_n));
            fast += (s.omega_n > 3.3832) as usize;
            assert_eq!(s.demand(0.0), s.t0);
            assert!((s.demand(60.0) - s.t1).abs() < 1e-6);
        }
        assert!((900..1100).contains(&fast), "{fast}");
    }

    #[test]
    fn pedal_sampler_follows_the_closed_form() {
        let mut rng = Rng::new(9);
        let mut cases: Vec<TipInScenario> = (0..200).map(|_| TipInScenario::sample(&mut rng)).collect();
        // Critically damped and exactly-on-grid onsets too.
        cases.push(TipInScenario { t0: 10.0, t1: 300.0, onset: 0.5, zeta: 1.0, omega_n: 3.0 });
        cases.push(TipInScenario { t0: 100.0, t1: -50.0, onset: 0.25, zeta: 1.2, omega_n: 19.0 });
        for s in cases {
            let dt = 5e-4;
            // One sampler per 10 ms period over 5 s, as the batch engine uses it.
            for period in 0..500 {
                let t = period as f64 * 0.01;
                let mut sampler = s.sampler(&PedalTransition::new(&s, dt), t);
                for j in 0..=20 {
                    let want = s.demand(t + j as f64 * dt);
                    assert!((sampler.value() - want).abs() < 1e-9 * (1.0 + want.abs()), "{s:?} t={t} j={j}");
                    sampler.advance();
                }
            }
        }
    }

    #[test]
    fn resumed_sampler_follows_the_closed_form_over_an_episode() {
        // The batch carries the filter's state from period to period: 30 s of 10 ms periods, each
        // a sampler resumed from the last one's state (the closed form only until the onset).
        let mut rng = Rng::new(3);
        let mut cases: Vec<TipInScenario> = (0..50).map(|_| TipInScenario::sample(&mut rng)).collect();
        cases.push(TipInScenario { t0: 10.0, t1: 300.0, onset: 0.5, zeta: 1.0, omega_n: 3.0 });
        let dt = 5e-4;
        let mut worst = 0.0f64;
        for s in cases {
            let transition = PedalTransition::new(&s, dt);
            let mut state = PedalState::default();
            for period in 0..3000 {
                let t = period as f64 * 0.01;
                let mut sampler = s.resume(&transition, t, state);
                for j in 0..20 {
                    let want = s.demand(t + j as f64 * dt);
                    worst = worst.max((sampler.value() - want).abs() / (1.0 + want.abs()));
                    sampler.advance();
                }
                state = sampler.state();
                assert!(state.moving || t + 0.01 <= s.onset, "{s:?} at {t}: the pedal should move");
            }
        }
        assert!(worst < 1e-9, "resumed demand off the closed form by {worst:e}");
    }

    #[test]
    fn speed_profiles_respect_limits() {
        let mut rng = Rng::new(5);
        for _ in 0..200 {
            let p = SpeedProfile::sample(&mut rng, 31.0);
            assert!(p.points.last().unwrap().0 >= 31.0);
            for w in p.points.windows(2) {
                assert!(w[1].0 > w[0].0);
                let slope = (w[1].1 - w[0].1) / (w[1].0 - w[0].0);
                assert!(slope.abs() <= ACCEL_MAX + 1e-12);
            }
            for k in 0..310 {
                let v = p.value(k as f64 * 0.1);
                assert!((0.0..=SPEED_MAX).contains(&v));
            }
        }
    }
}

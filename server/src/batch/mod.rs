//! The vectorised environment engine: N driveline instances stepped in one call.
//!
//! ```text
//! actions [N] ──▶ BatchEnv::step ──▶ chunks of whole lane blocks ──▶ thread pool workers
//!                                     (per instance: delay → [compensator] → lag → integrator
//!                                      substeps → reference,
//!                                      jerk/tracking accumulation → observation, reward)
//!             ◀── obs [N×D] f32, reward [N] f64, terminated/truncated [N], info [N×K] f64
//! ```
//!
//! Plant state is stored structure-of-arrays in blocks of [`LANES`] instances (for each block, each
//! state variable's lanes are contiguous). TipIn periods of the nominal plant (with or without the
//! compensator) run [`W`] instances at a time as lane vectors ([`step_lanes`]), grouped by the
//! spring mode they start the period in (a vector pays one propagator pass per mode among its
//! lanes); the rest, and groups of fewer than [`MIN_LANES`] instances, one at a time. Both give
//! the same bits (the kernels are generic over one instance and a lane vector, see
//! [`crate::lanes`]). Every instance owns its RNG (seeded from the batch seed plus its index, as
//! Gymnasium seeds sub-environments), its scenario and clocks, so results are bit-identical for
//! any thread count and any split. Stepping allocates nothing per instance.

use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};

use serde_json::Value;
use thiserror::Error;

use crate::compensator::{Compensator, CompensatorConfig, CompensatorState};
use crate::integrator::{Integrator, PiecewiseExact, SwitchWatch};
use crate::lanes::{F, Real, W};
use crate::model::{Driveline, Mode, ModelKind, NX, Outputs, State, idx};
use crate::rigid::{RigidDriveline, RigidStep};
use crate::rng::Rng;
use crate::steady::steady_state;
use crate::tasks::{
    AutoresetMode, Channel, ConfigError, DRIVER_V0, Family, INFO_FIELDS, PedalFilter, PedalFilterState, PedalLanes,
    PedalSampler, PedalState, PedalTransition, Scenario, SpeedProfile, TORQUE_LIMITS, TaskConfig, TipInScenario,
    channels,
};

/// Instances per structure-of-arrays block.
pub const LANES: usize = 16;
/// Number of per-step info values per instance (see [`INFO_FIELDS`]).
pub const INFO_LEN: usize = INFO_FIELDS.len();
/// Largest batch accepted.
pub const MAX_ENVS: usize = 1 << 24;
/// Groups of fewer instances than this are stepped one at a time, not as lanes: a lane vector
/// costs about as much as two or three single instances (same bits either way).
const MIN_LANES: usize = 3;
/// Batches smaller than this run on the calling thread (no thread wake-ups for tiny batches).
const MIN_PARALLEL: usize = 128;
/// Instances sorted into lane groups by mode at a time (on the stack; a window's last group of
/// each mode may be partial).
const WINDOW: usize = 256;

/// A batch request that cannot be served; the batch is unchanged.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum EnvError {
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{what}: expected {expected} values, got {got}")]
    Shape { what: &'static str, expected: usize, got: usize },
    #[error("action of env {index} is {value}: actions must be finite")]
    NonFiniteAction { index: usize, value: f32 },
    #[error("num_envs must be in 1..={MAX_ENVS}, got {0}")]
    NumEnvs(usize),
    /// Front ends that take a signed count report a negative one here too.
    #[error("threads must be at least 1 (None: one per core), got {0}")]
    Threads(i64),
    #[error("call reset() before step()")]
    NotReset,
    #[error("env {0} has ended its episode and autoreset is disabled: reset it (reset with a mask) before stepping")]
    NeedsReset(usize),
    #[error("cannot restore this snapshot: {0}")]
    Snapshot(String),
    #[error("cannot fork: {0}")]
    Fork(String),
}

/// Caller-provided output buffers of one step (row-major, `N` rows).
pub struct StepOut<'a> {
    /// Observations `N × obs_dim`.
    pub obs: &'a mut [f32],
    pub reward: &'a mut [f64],
    pub terminated: &'a mut [bool],
    pub truncated: &'a mut [bool],
    /// Info values `N × INFO_LEN`, columns as in [`INFO_FIELDS`].
    pub info: &'a mut [f64],
    /// Same-step autoreset only: final observations of the instances that ended (`N × obs_dim`,
    /// rows of other instances untouched) and which rows were written.
    pub final_obs: Option<(&'a mut [f32], &'a mut [bool])>,
}

/// Owned output buffers of one step, sized for a batch (what front ends hand back to callers).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct StepBuffers {
    /// Observations `N × obs_dim`.
    pub obs: Vec<f32>,
    pub reward: Vec<f64>,
    pub terminated: Vec<bool>,
    pub truncated: Vec<bool>,
    /// Info values `N × INFO_LEN`.
    pub info: Vec<f64>,
    /// Same-step autoreset only (else empty): final observations and which rows hold one.
    pub final_obs: Vec<f32>,
    pub final_mask: Vec<bool>,
}

impl StepBuffers {
    /// Zeroed buffers for `env`.
    pub fn for_env(env: &BatchEnv) -> Self {
        let (n, d) = (env.num_envs(), env.obs_dim());
        let same = env.config().autoreset_mode == AutoresetMode::SameStep;
        Self {
            obs: vec![0.0; n * d],
            reward: vec![0.0; n],
            terminated: vec![false; n],
            truncated: vec![false; n],
            info: vec![0.0; n * INFO_LEN],
            final_obs: vec![0.0; if same { n * d } else { 0 }],
            final_mask: vec![false; if same { n } else { 0 }],
        }
    }

    /// The buffers as a [`StepOut`].
    pub fn out(&mut self) -> StepOut<'_> {
        let finals = (!self.final_mask.is_empty()).then_some((&mut self.final_obs[..], &mut self.final_mask[..]));
        StepOut {
            obs: &mut self.obs,
            reward: &mut self.reward,
            terminated: &mut self.terminated,
            truncated: &mut self.truncated,
            info: &mut self.info,
            final_obs: finals,
        }
    }
}

/// Per-instance episode data besides the plant state.
#[derive(Clone, Debug)]
struct Instance {
    rng: Rng,
    /// Own integrator when the parameters are randomised, else the batch's shared one.
    model: Option<Arc<PiecewiseExact>>,
    rigid: RigidDriveline,
    scenario: Scenario,
    /// The TipIn pedal filter's transition over half a substep (the demand's sampling grid).
    pedal: PedalTransition,
    /// Episode time [s] and control periods elapsed.
    t: f64,
    steps: u32,
    /// The episode has ended and the instance awaits a reset.
    ended: bool,
    /// Rigid reference's wheel speed [rad/s].
    w_rigid: f64,
    prev_cmd: f64,
    /// Engine torque after the actuator lag [N·m].
    te: f64,
    /// Delay line of torque commands (length `delay_steps`) and its head.
    delay: Vec<f64>,
    head: usize,
    /// The compensator's memory (unused without it).
    comp: CompensatorState,
    /// The TipIn pedal filter's state at `t` (the next period's sampler resumes from it).
    pedal_state: PedalState,
    /// SpeedTracking-v1: the driver's pedal at `t` (its output is the demand observed now).
    driver: PedalFilterState,
}

/// Read-only context shared by every worker.
struct Ctx<'a> {
    cfg: &'a TaskConfig,
    shared: &'a PiecewiseExact,
    nominal_rigid: RigidDriveline,
    channels: &'a [Channel],
    comp: Option<&'a Compensator>,
    sub: &'a Substeps,
    /// Periods run [`W`] instances at a time (see [`runs_in_lanes`]).
    lanes: bool,
    /// The lanes' switch tests: eager or not (see [`SwitchWatch`]), and the vector substeps the
    /// step's jobs tested and found busy, summed.
    eager: bool,
    seen: &'a [AtomicU64; 2],
}

/// The time grid of a batch and the factors it makes constant for the batch (computed once
/// instead of per instance and period).
#[derive(Clone, Debug)]
struct Substeps {
    /// Control periods per episode.
    episode_steps: usize,
    /// Integration substeps per control period, their length and the period they make [s].
    n: usize,
    h: f64,
    period: f64,
    /// Actuator lag factors `e^{−(k+½)h/τ}` at the substep midpoints, and `e^{−period/τ}`.
    lag_decay: Vec<f64>,
    period_decay: f64,
    /// The compensated actuator's factors over half a substep and a whole one.
    decay_half: f64,
    decay: f64,
    /// The nominal rigid reference's step over one substep.
    rigid: RigidStep,
    /// The SpeedTracking driver's pedal over one control period (v1; `None`: no pedal).
    driver_pedal: Option<PedalFilter>,
}

impl Substeps {
    fn new(cfg: &TaskConfig, rigid: &RigidDriveline) -> Self {
        let n = crate::integrator::substeps(cfg.control_period, cfg.substep);
        let h = cfg.control_period / n as f64;
        let period = h * n as f64;
        let lag = cfg.lag_tau;
        let factor = |t: f64| if lag > 0.0 { (-t / lag).exp() } else { 0.0 };
        Self {
            episode_steps: cfg.episode_steps(),
            n,
            h,
            period,
            lag_decay: (0..n).map(|k| factor((k as f64 + 0.5) * h)).collect(),
            period_decay: factor(period),
            decay_half: factor(0.5 * h),
            decay: factor(h),
            rigid: rigid.step(h),
            driver_pedal: cfg.task.driver().and_then(|d| d.pedal).map(|p| PedalFilter::new(p, period)),
        }
    }
}

/// A batch of driveline environments of one task.
pub struct BatchEnv {
    cfg: TaskConfig,
    n: usize,
    channels: Vec<Channel>,
    shared: Arc<PiecewiseExact>,
    nominal_rigid: RigidDriveline,
    /// Plant state, `[block][variable][lane]`.
    state: Vec<f64>,
    inst: Vec<Instance>,
    /// Last observation of every instance (returned for rows a masked reset leaves alone).
    last_obs: Vec<f32>,
    pool: Option<Arc<rayon::ThreadPool>>,
    threads: usize,
    /// Keeps an own pool's helpers polling between back-to-back steps (`None`: no own pool).
    warm: Option<crew::Warm>,
    started: bool,
    sub: Substeps,
    /// The inverse-simulation compensator of the nominal plant, if configured.
    comp: Option<Arc<Compensator>>,
    /// Whether the lanes' switch tests are eager this step, from the last step's counts (speed
    /// only: either way gives the same bits).
    eager: bool,
}

/// Where a batch runs its parallel chunks.
#[derive(Clone, Debug)]
pub enum Threads {
    /// This many threads: the calling thread and a pool of the others (1: the calling thread only).
    Own(usize),
    /// A pool shared with other batches (the gRPC server's): as many threads as it has, the
    /// caller included.
    Shared(Arc<rayon::ThreadPool>),
}

impl BatchEnv {
    /// A batch of `num_envs` instances of `task` with the JSON `options` (see [`TaskConfig`]).
    /// Instance `i` is seeded with `seed + i` at the first reset unless `reset` is given seeds;
    /// with no seed, one is drawn from the OS. `threads`: threads that step it, the caller
    /// included (default: all cores; 0 is an error).
    pub fn new(
        task: &str,
        num_envs: usize,
        seed: Option<u64>,
        options: &Value,
        threads: Option<usize>,
    ) -> Result<Self, EnvError> {
        if threads == Some(0) {
            return Err(EnvError::Threads(0));
        }
        let cfg = TaskConfig::from_json(task, options)?;
        let threads = threads.unwrap_or_else(|| std::thread::available_parallelism().map_or(1, |p| p.get()));
        Self::from_config(cfg, num_envs, seed, Threads::Own(threads))
    }

    /// A batch from a resolved configuration.
    pub fn from_config(cfg: TaskConfig, n: usize, seed: Option<u64>, threads: Threads) -> Result<Self, EnvError> {
        if n == 0 || n > MAX_ENVS {
            return Err(EnvError::NumEnvs(n));
        }
        cfg.validate()?;
        let model = Driveline::new(cfg.params, ModelKind::Nonlinear).map_err(ConfigError::from)?;
        let nominal_rigid = RigidDriveline::of(&model);
        let sub = Substeps::new(&cfg, &nominal_rigid);
        let h = sub.h;
        let shared = Arc::new(PiecewiseExact::new(model, h));
        let comp = if cfg.compensator {
            // The inverse cannot be faster than the actuator it drives: ωb is capped at 1/lag_tau
            // (faster, a feedback controller on top of the compensated plant goes unstable).
            let wb = if cfg.lag_tau > 0.0 { cfg.omega_b.min(1.0 / cfg.lag_tau) } else { cfg.omega_b };
            let c = CompensatorConfig::new(wb, TORQUE_LIMITS).map_err(ConfigError::from)?;
            Some(Arc::new(Compensator::new(compensator_model(&cfg), c, h).map_err(ConfigError::from)?))
        } else {
            None
        };
        let channels = channels(cfg.task.family, cfg.observe);
        let base = seed.unwrap_or_else(entropy_seed);
        let blank_pedal = TipInScenario { t0: 0.0, t1: 0.0, onset: 0.0, zeta: 1.0, omega_n: 1.0 };
        let blank = Instance {
            rng: Rng::new(0),
            model: None,
            rigid: nominal_rigid,
            scenario: Scenario::TipIn(blank_pedal),
            pedal: PedalTransition::new(&blank_pedal, 0.5 * h),
            t: 0.0,
            steps: 0,
            ended: true,
            w_rigid: 0.0,
            prev_cmd: 0.0,
            te: 0.0,
            delay: vec![0.0; cfg.delay_steps],
            head: 0,
            comp: CompensatorState { model: State::zeros(), twin: State::zeros(), side: crate::spring::Region::Inner },
            pedal_state: PedalState::default(),
            driver: PedalFilterState::default(),
        };
        let inst = (0..n).map(|i| Instance { rng: Rng::new(base.wrapping_add(i as u64)), ..blank.clone() }).collect();
        // A shared pool's helpers do not poll between steps (`Warm`): one batch must not hold
        // threads the others need.
        let (pool, threads, warm) = match threads {
            // The calling thread is one of the `t` (see `run_jobs`).
            Threads::Own(t) if t > 1 => {
                let pool = rayon::ThreadPoolBuilder::new().num_threads(t - 1).build().ok().map(Arc::new);
                let warm = pool.is_some().then(crew::Warm::default);
                (pool, t, warm)
            }
            Threads::Shared(pool) if pool.current_num_threads() > 1 => {
                let t = pool.current_num_threads();
                (Some(pool), t, None)
            }
            // One thread: the caller alone, no pool.
            Threads::Own(_) | Threads::Shared(_) => (None, 1, None),
        };
        let blocks = n.div_ceil(LANES);
        let dim = channels.len();
        Ok(Self {
            cfg,
            n,
            channels,
            shared,
            nominal_rigid,
            state: vec![0.0; blocks * NX * LANES],
            inst,
            last_obs: vec![0.0; n * dim],
            warm,
            pool,
            threads,
            started: false,
            eager: false,
            sub,
            comp,
        })
    }

    pub fn num_envs(&self) -> usize {
        self.n
    }

    pub fn obs_dim(&self) -> usize {
        self.channels.len()
    }

    /// Integration substeps per control period.
    pub fn substeps_per_period(&self) -> usize {
        self.sub.n
    }

    /// Observation channels (names, units, bounds).
    pub fn channels(&self) -> &[Channel] {
        &self.channels
    }

    pub fn config(&self) -> &TaskConfig {
        &self.cfg
    }

    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Resets the instances selected by `mask` (all if `None`); with `seeds` (one per instance)
    /// each reset instance restarts its RNG from its seed, otherwise its stream continues. Writes
    /// every instance's current observation into `obs` (`N × obs_dim`).
    pub fn reset(&mut self, seeds: Option<&[u64]>, mask: Option<&[bool]>, obs: &mut [f32]) -> Result<(), EnvError> {
        let (n, d) = (self.n, self.obs_dim());
        check_len("seeds", seeds.map(<[u64]>::len), n)?;
        check_len("reset_mask", mask.map(<[bool]>::len), n)?;
        check_len("observations", Some(obs.len()), n * d)?;
        if !self.started && mask.is_some_and(|m| m.iter().any(|b| !b)) {
            // The first reset must start every instance.
            return Err(EnvError::NotReset);
        }
        let ctx = Ctx {
            cfg: &self.cfg,
            shared: &self.shared,
            nominal_rigid: self.nominal_rigid,
            channels: &self.channels,
            comp: self.comp.as_deref(),
            sub: &self.sub,
            lanes: runs_in_lanes(&self.cfg) && !crate::cpu::one_at_a_time(),
            eager: self.eager,
            seen: &Default::default(),
        };
        for i in 0..n {
            if mask.is_none_or(|m| m[i]) {
                let mut x = State::zeros();
                let row = &mut self.last_obs[i * d..(i + 1) * d];
                reset_instance(&ctx, &mut self.inst[i], &mut x, seeds.map(|s| s[i]), row);
                store_state(&mut self.state, i, &x);
            }
        }
        obs.copy_from_slice(&self.last_obs);
        self.started = true;
        Ok(())
    }

    /// Steps every instance with its action (`N` values in [−1, 1]; values outside are clipped,
    /// non-finite values are an error and nothing is stepped).
    pub fn step(&mut self, actions: &[f32], out: StepOut<'_>) -> Result<(), EnvError> {
        let (n, d) = (self.n, self.obs_dim());
        if !self.started {
            return Err(EnvError::NotReset);
        }
        check_len("actions", Some(actions.len()), n)?;
        check_len("observations", Some(out.obs.len()), n * d)?;
        check_len("rewards", Some(out.reward.len()), n)?;
        check_len("terminated", Some(out.terminated.len()), n)?;
        check_len("truncated", Some(out.truncated.len()), n)?;
        check_len("info", Some(out.info.len()), n * INFO_LEN)?;
        if let Some((fo, fm)) = &out.final_obs {
            check_len("final_obs", Some(fo.len()), n * d)?;
            check_len("final_mask", Some(fm.len()), n)?;
        }
        if let Some((index, &value)) = actions.iter().enumerate().find(|(_, a)| !a.is_finite()) {
            return Err(EnvError::NonFiniteAction { index, value });
        }
        if self.cfg.autoreset_mode == AutoresetMode::Disabled {
            if let Some(i) = self.inst.iter().position(|s| s.ended) {
                return Err(EnvError::NeedsReset(i));
            }
        }
        let seen = Default::default();
        let ctx = Ctx {
            cfg: &self.cfg,
            shared: &self.shared,
            nominal_rigid: self.nominal_rigid,
            channels: &self.channels,
            comp: self.comp.as_deref(),
            sub: &self.sub,
            lanes: runs_in_lanes(&self.cfg) && !crate::cpu::one_at_a_time(),
            eager: self.eager,
            seen: &seen,
        };
        // Jobs of whole blocks, none for small batches.
        let blocks = n.div_ceil(LANES);
        let parallel = self.pool.is_some() && n >= MIN_PARALLEL;
        let (sizes, homes) = if parallel { home_jobs(blocks, self.threads) } else { (vec![blocks], Vec::new()) };
        let (mut final_obs, mut final_mask) = match out.final_obs {
            Some((o, m)) => (Some(o), Some(m)),
            None => (None, None),
        };
        let (mut state, mut inst, mut act) = (&mut self.state[..], &mut self.inst[..], actions);
        let (mut obs, mut last, mut rew) = (out.obs, &mut self.last_obs[..], out.reward);
        let (mut term, mut trunc, mut info) = (out.terminated, out.truncated, out.info);
        let mut jobs: Vec<Job<'_>> = Vec::with_capacity(sizes.len());
        let mut first = 0;
        for b in sizes {
            // Instances [first, end) of this job's blocks (the last block may be partial).
            let end = ((first / LANES + b) * LANES).min(n);
            let k = end - first;
            let (a, rest) = act.split_at(k);
            act = rest;
            jobs.push(Job {
                state: split(&mut state, b * NX * LANES),
                inst: split(&mut inst, k),
                act: a,
                obs: split(&mut obs, k * d),
                last: split(&mut last, k * d),
                rew: split(&mut rew, k),
                term: split(&mut term, k),
                trunc: split(&mut trunc, k),
                info: split(&mut info, k * INFO_LEN),
                final_obs: final_obs.as_mut().map(|o| split(o, k * d)),
                final_mask: final_mask.as_mut().map(|m| split(m, k)),
            });
            first = end;
        }
        match (&self.pool, parallel) {
            (Some(pool), true) => run_jobs(pool, self.threads - 1, self.warm.as_mut(), jobs, &homes, &ctx),
            _ => jobs.iter_mut().for_each(|job| job.run(&ctx)),
        }
        let [substeps, busy] = seen.map(AtomicU64::into_inner);
        if substeps > 0 {
            self.eager = SwitchWatch::eager_next(busy, substeps);
        }
        Ok(())
    }

    /// The true plant state of instance `i` (twist/speed coordinates).
    pub fn state_of(&self, i: usize) -> Option<State> {
        (i < self.n).then(|| load_state(&self.state, i))
    }
}

/// Block counts of a parallel step's jobs, and the jobs (indices into them) of each thread's home
/// range.
/// Each of the `t` threads has a home range, `1/t` of the blocks and the same every step: it takes
/// that range's jobs from the front, then the other ranges' from their backs (see [`run_jobs`]).
/// Three quarters of a range is its first job; the rest halves down to single blocks, which the
/// others take when its owner falls behind. So an instance is stepped on the same core step after
/// step (but for a few blocks where two threads meet) and its state stays in that core's cache:
/// with jobs taken in turn by whichever thread came first (guided self-scheduling), the small jobs
/// changed threads between steps, and on the no-op model a one-block job took 1–1.7 µs against
/// 0.17 µs a block in the large ones (its instances' lines fetched from the other core's cache,
/// the step of 1024 instances 13.9 µs against 10.4 with home ranges). Small jobs cost more per
/// instance anyway: a job sorts its own instances into lane groups by spring mode, and a few
/// instances spread over several modes fill vectors of mixed modes, one propagator pass per mode.
fn home_jobs(blocks: usize, threads: usize) -> (Vec<usize>, Vec<Range<usize>>) {
    let t = threads.clamp(1, blocks.max(1));
    let (mut sizes, mut homes) = (Vec::new(), Vec::with_capacity(t));
    for r in 0..t {
        let jobs = sizes.len();
        let own = blocks * (r + 1) / t - blocks * r / t;
        let first = own - own / 4;
        sizes.push(first);
        let mut left = own - first;
        while left > 0 {
            let b = (left / 2).max(1);
            sizes.push(b);
            left -= b;
        }
        homes.push(jobs..sizes.len());
    }
    (sizes, homes)
}

/// The jobs of one home range no thread has taken: job indices `[front, back)` in one word, so
/// that its owner (taking from the front) and the others (from the back) never take the same one.
struct Claims(AtomicU64);

impl Claims {
    fn new(front: usize, back: usize) -> Self {
        Self(AtomicU64::new(front as u64 | (back as u64) << 32))
    }

    /// Takes the job at the front (or the back), if one is left.
    fn take(&self, front: bool) -> Option<usize> {
        let mut now = self.0.load(Ordering::Relaxed);
        loop {
            let (f, b) = (now & u64::from(u32::MAX), now >> 32);
            if f >= b {
                return None;
            }
            let (next, job) = if front { (now + 1, f) } else { (now - (1 << 32), b - 1) };
            // The jobs' data is behind their mutexes and the crew's join: a claim orders nothing.
            match self.0.compare_exchange_weak(now, next, Ordering::Relaxed, Ordering::Relaxed) {
                Ok(_) => return Some(job as usize),
                Err(seen) => now = seen,
            }
        }
    }
}

/// The first `k` elements of `*s`, leaving the rest in `*s`.
fn split<'a, T>(s: &mut &'a mut [T], k: usize) -> &'a mut [T] {
    let all = std::mem::take(s);
    let (head, tail) = all.split_at_mut(k.min(all.len()));
    *s = tail;
    head
}

/// Runs `jobs` on the calling thread and up to `helpers` of the pool's threads together (see
/// [`crew`]): `homes[r]` are the jobs of home range `r` ([`home_jobs`]); the caller's is the
/// first, a helper's is set by its seat in the pool, and each thread, after its own range, takes
/// what is left of the others'. A batch of `t` threads uses
/// `t − 1` helpers: its whole own pool, or part of a shared one (where other batches' callers
/// work alongside).
///
/// The caller works through the step instead of sleeping in it: one thread fewer to wake per
/// step, and no idle pool thread left spinning against the caller when it goes back to Python
/// (with `pool.install` the caller slept while the pool's `t` threads worked, and `t + 1` threads
/// shared `t` cores between steps).
fn run_jobs(
    pool: &rayon::ThreadPool,
    helpers: usize,
    warm: Option<&mut crew::Warm>,
    jobs: Vec<Job<'_>>,
    homes: &[Range<usize>],
    ctx: &Ctx<'_>,
) {
    let helpers = helpers.min(jobs.len().saturating_sub(1));
    let jobs: Vec<Mutex<Job<'_>>> = jobs.into_iter().map(Mutex::new).collect();
    let claims: Vec<Claims> = homes.iter().map(|h| Claims::new(h.start, h.end)).collect();
    let r = claims.len();
    let drain = |seat: usize| {
        let home = if seat == 0 || r == 1 { 0 } else { 1 + (seat - 1) % (r - 1) };
        for (k, range) in (0..r).map(|d| (d, &claims[(home + d) % r])) {
            while let Some(j) = range.take(k == 0) {
                jobs[j].lock().unwrap_or_else(PoisonError::into_inner).run(ctx);
            }
        }
    };
    crew::run(pool, helpers, warm, &drain);
}

fn check_len(what: &'static str, got: Option<usize>, expected: usize) -> Result<(), EnvError> {
    match got {
        Some(got) if got != expected => Err(EnvError::Shape { what, expected, got }),
        _ => Ok(()),
    }
}

fn entropy_seed() -> u64 {
    use std::hash::{BuildHasher, Hasher};
    let mut h = std::collections::hash_map::RandomState::new().build_hasher();
    h.write_u64(std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64));
    h.finish()
}

#[inline]
fn slot(i: usize, var: usize) -> usize {
    (i / LANES) * NX * LANES + var * LANES + i % LANES
}

#[inline]
fn load_state(state: &[f64], i: usize) -> State {
    State::from_fn(|var, _| state[slot(i, var)])
}

#[inline]
fn store_state(state: &mut [f64], i: usize, x: &State) {
    for var in 0..NX {
        state[slot(i, var)] = x[var];
    }
}

/// One worker's share of a step: whole blocks of instances and the matching output rows.
struct Job<'a> {
    state: &'a mut [f64],
    inst: &'a mut [Instance],
    act: &'a [f32],
    obs: &'a mut [f32],
    last: &'a mut [f32],
    rew: &'a mut [f64],
    term: &'a mut [bool],
    trunc: &'a mut [bool],
    info: &'a mut [f64],
    final_obs: Option<&'a mut [f32]>,
    final_mask: Option<&'a mut [bool]>,
}

impl Job<'_> {
    /// Runs the job with the widest vector instructions the CPU has (the wheel and binaries are
    /// built for baseline x86-64; the results are the same bits either way, as nothing is fused).
    fn run(&mut self, ctx: &Ctx<'_>) {
        // The AVX-512 build only for lanes: one instance at a time runs slower in it than in
        // the AVX2 build (measured at N = 1).
        #[cfg(target_arch = "x86_64")]
        if ctx.lanes && self.inst.len() >= MIN_LANES && crate::cpu::avx512() {
            // SAFETY: the CPU has AVX-512F (checked just above).
            return unsafe { self.run_avx512(ctx) };
        }
        #[cfg(target_arch = "x86_64")]
        if crate::cpu::avx2() {
            // SAFETY: the CPU has AVX2 (checked just above).
            return unsafe { self.run_avx2(ctx) };
        }
        self.run_portable(ctx)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx512vl,avx2")]
    unsafe fn run_avx512(&mut self, ctx: &Ctx<'_>) {
        self.run_portable(ctx)
    }

    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn run_avx2(&mut self, ctx: &Ctx<'_>) {
        self.run_portable(ctx)
    }

    #[inline(always)]
    fn run_portable(&mut self, ctx: &Ctx<'_>) {
        let d = ctx.channels.len();
        let mut stepped = [None; WINDOW];
        let mut watch = SwitchWatch { eager: ctx.eager, ..SwitchWatch::default() };
        for i in 0..self.inst.len() {
            if ctx.lanes && i % WINDOW == 0 {
                self.step_lanes_by_mode(ctx, i, &mut stepped, &mut watch);
            }
            let inst = &mut self.inst[i];
            let last = &mut self.last[i * d..(i + 1) * d];
            let info = &mut self.info[i * INFO_LEN..(i + 1) * INFO_LEN];
            // The plant state is loaded and stored only where this loop changes it (the lanes
            // store their own; the noop model leaves it).
            let mut x = State::zeros();
            if inst.ended {
                // Next-step autoreset: this step resets the instance and ignores its action.
                reset_instance(ctx, inst, &mut x, None, last);
                store_state(self.state, i, &x);
                info.fill(0.0);
                self.rew[i] = 0.0;
                self.term[i] = false;
                self.trunc[i] = false;
                if let Some(m) = self.final_mask.as_deref_mut() {
                    m[i] = false;
                }
            } else {
                let (reward, terminated, truncated) = if let Some(r) = stepped[i % WINDOW] {
                    r
                } else if ctx.cfg.noop_model {
                    noop_step(ctx, inst, info)
                } else {
                    x = load_state(self.state, i);
                    let r = step_instance(ctx, inst, &mut x, self.act[i], last, info);
                    store_state(self.state, i, &x);
                    r
                };
                self.rew[i] = reward;
                self.term[i] = terminated;
                self.trunc[i] = truncated;
                let ended = terminated || truncated;
                let same_step = ctx.cfg.autoreset_mode == AutoresetMode::SameStep;
                if let Some(m) = self.final_mask.as_deref_mut() {
                    m[i] = ended && same_step;
                }
                if ended && same_step {
                    if let Some(fo) = self.final_obs.as_deref_mut() {
                        fo[i * d..(i + 1) * d].copy_from_slice(last);
                    }
                    reset_instance(ctx, inst, &mut x, None, last);
                    store_state(self.state, i, &x);
                } else {
                    inst.ended = ended;
                }
            }
        }
        // Every instance's observation is its last one (one copy: per instance it was a call).
        self.obs.copy_from_slice(self.last);
        if watch.substeps > 0 {
            ctx.seen[0].fetch_add(watch.substeps, Ordering::Relaxed);
            ctx.seen[1].fetch_add(watch.busy, Ordering::Relaxed);
        }
    }
}

impl Job<'_> {
    /// Steps the instances `w0..w0 + WINDOW` still in their TipIn episodes as lanes, grouped by
    /// the spring mode they start the period in: a lane vector takes one pass of the propagator
    /// per mode among its lanes, and which instances share one does not change their bits.
    /// Writes each one's state, observation and info as [`step_instance`] does; returns their
    /// results into `out` (`None`: stepped one at a time by the caller; written in place, as the
    /// window's results returned by value were a 4 KB `memcpy`).
    #[inline(always)]
    fn step_lanes_by_mode(
        &mut self,
        ctx: &Ctx<'_>,
        w0: usize,
        out: &mut [Option<(f64, bool, bool)>; WINDOW],
        watch: &mut SwitchWatch,
    ) {
        let model = ctx.shared.model();
        let w1 = (w0 + WINDOW).min(self.inst.len());
        // Lanes need a pedal: a restored snapshot may hold other scenarios, stepped one at a time.
        // A loop over the twists alone (`from_fn` over the window with whole states stayed a call).
        let mut keys = [None; WINDOW];
        for (k, key) in keys[..w1 - w0].iter_mut().enumerate() {
            let (i, inst) = (w0 + k, &self.inst[w0 + k]);
            if !inst.ended && matches!(inst.scenario, Scenario::TipIn(_)) {
                let twist = |v: usize| self.state[slot(i, v)];
                *key = Some(model.mode_index(twist(idx::CLUTCH_TWIST), twist(idx::BACKLASH_TWIST)));
            }
        }
        let mut order = [0; WINDOW];
        let n = by_key(&keys, &mut order);
        out.fill(None);
        for group in order[..n].chunks(W) {
            // Fewer lanes than the vector's cost: stepped one at a time by the caller.
            if group.len() >= MIN_LANES {
                self.step_group(ctx, w0, group, out, watch);
            }
        }
    }

    /// Steps the instances `w0 + group[l]` as lanes, writing their results into `out[group[l]]`.
    #[inline(always)]
    fn step_group(
        &mut self,
        ctx: &Ctx<'_>,
        w0: usize,
        group: &[u16],
        out: &mut [Option<(f64, bool, bool)>],
        watch: &mut SwitchWatch,
    ) {
        let k = group.len();
        let ids: [usize; W] = std::array::from_fn(|l| w0 + usize::from(group.get(l).copied().unwrap_or(0)));
        let ids = &ids[..k];
        let mut xs = [State::zeros(); W];
        for (x, &i) in xs.iter_mut().zip(ids) {
            *x = load_state(self.state, i);
        }
        // Lanes past the group compute a copy of its first.
        let first = begin(ctx, &mut self.inst[ids[0]], self.act[ids[0]]);
        let mut periods = [first; W];
        for l in 1..k {
            periods[l] = begin(ctx, &mut self.inst[ids[l]], self.act[ids[l]]);
        }
        let end = step_lanes(ctx, self.inst, ids, &xs, &periods, watch);
        self.finish_lanes(ctx, w0, ids, &periods, &end, out);
    }
}

impl Job<'_> {
    /// [`finish`] of the lanes `ids` of one group from their vectors `end`: the period's reward,
    /// info and observation computed as lane vectors (the same arithmetic, [`period_row`] and
    /// [`tipin_values`]), then written out one instance at a time with its clocks and state.
    #[inline(always)]
    fn finish_lanes(
        &mut self,
        ctx: &Ctx<'_>,
        w0: usize,
        ids: &[usize],
        ps: &[Period; W],
        end: &LaneEnd,
        out: &mut [Option<(f64, bool, bool)>],
    ) {
        let (cfg, sub) = (ctx.cfg, ctx.sub);
        let d = ctx.channels.len();
        let k = ids.len();
        let lane = |l: usize| if l < k { l } else { 0 };
        let cmd = F::from_fn(|l| ps[lane(l)].cmd);
        let prev_cmd = F::from_fn(|l| self.inst[ids[lane(l)]].prev_cmd);
        let (x, te) = (&end.x, end.te);
        let demand = end.demand.clamp(TORQUE_LIMITS.0, TORQUE_LIMITS.1);
        let reference = ctx.nominal_rigid.accel_of(end.w_rigid, demand);
        let (row, reward) = period_row(cfg, sub.period, cmd, prev_cmd, end.sums, end.out, reference, te);
        // A loop, not a fold over the chained slices: that stayed a call, built for the baseline
        // instruction set (2.6 % of a random-action step's profile samples).
        let mut ok = reward.finite();
        for v in row.iter().chain(x) {
            ok = ok & v.finite();
        }
        let vals = tipin_values(x, end.out.accel, end.out.jerk, demand, reference, cmd);
        // A noisy task's observation is drawn per instance by `observe`.
        let clipped = cfg.noise.iter().all(|&s| s <= 0.0).then(|| clip_to_channels(&vals, ctx.channels));
        for (l, &i) in ids.iter().enumerate() {
            let inst = &mut self.inst[i];
            inst.te = te.0[l];
            inst.t += sub.period;
            inst.steps += 1;
            let truncated = inst.steps as usize >= sub.episode_steps;
            inst.prev_cmd = cmd.0[l];
            let info = &mut self.info[i * INFO_LEN..(i + 1) * INFO_LEN];
            if ok.0[l] == 0 {
                store_state(self.state, i, &State::zeros());
                out[i - w0] = Some(diverged_end(info, truncated));
                continue;
            }
            for (v, r) in info.iter_mut().zip(&row) {
                *v = r.0[l];
            }
            let xl = State::from_fn(|v, _| x[v].0[l]);
            let obs = &mut self.last[i * d..(i + 1) * d];
            match &clipped {
                Some(vals) => {
                    for (o, v) in obs.iter_mut().zip(vals) {
                        *o = v.0[l] as f32;
                    }
                }
                None => observe(ctx, inst, &xl, end.out.accel.0[l], end.out.jerk.0[l], end.demand.0[l], obs),
            }
            store_state(self.state, i, &xl);
            out[i - w0] = Some((reward.0[l], false, truncated));
        }
    }
}

/// A counting sort: the indices `k` of the `Some` keys, by key (then by index), into `order`;
/// returns how many.
#[inline(always)]
fn by_key(keys: &[Option<usize>; WINDOW], order: &mut [u16; WINDOW]) -> usize {
    let mut start = [0; Mode::COUNT + 1];
    for &m in keys.iter().flatten() {
        start[m + 1] += 1;
    }
    for m in 0..Mode::COUNT {
        start[m + 1] += start[m];
    }
    for (k, m) in keys.iter().enumerate() {
        if let Some(m) = *m {
            order[start[m]] = k as u16;
            start[m] += 1;
        }
    }
    start[Mode::COUNT]
}

/// Starts a new episode: parameters (randomised if configured), scenario, equilibrium state,
/// actuator memory and the first observation (into `obs`).
fn reset_instance(ctx: &Ctx<'_>, inst: &mut Instance, x: &mut State, seed: Option<u64>, obs: &mut [f32]) {
    let cfg = ctx.cfg;
    if let Some(s) = seed {
        inst.rng = Rng::new(s);
    }
    if cfg.randomize.is_empty() {
        inst.model = None;
        inst.rigid = ctx.nominal_rigid;
    } else {
        let mut p = cfg.params;
        for &(name, lo, hi) in &cfg.randomize {
            let f = inst.rng.range(lo, hi);
            // Ranges were validated against every parameter rule at configuration time.
            let _ = p.set(name, p.get(name).unwrap_or(0.0) * f);
        }
        let model = Driveline::new(p, ModelKind::Nonlinear).unwrap_or(*ctx.shared.model());
        inst.rigid = RigidDriveline::of(&model);
        inst.model = Some(Arc::new(PiecewiseExact::new(model, ctx.shared.max_substep())));
    }
    let model = *inst.model.as_deref().unwrap_or(ctx.shared).model();
    let t0 = match (&cfg.scenario, cfg.task.family) {
        (Some(Scenario::TipIn(s)), _) => {
            inst.scenario = Scenario::TipIn(*s);
            s.t0
        }
        (Some(Scenario::Speed(p)), _) => {
            inst.scenario = Scenario::Speed(p.clone());
            0.0
        }
        (None, Family::TipIn) => {
            let s = TipInScenario::sample(&mut inst.rng);
            inst.scenario = Scenario::TipIn(s);
            s.t0
        }
        (None, Family::SpeedTracking) => {
            inst.scenario = Scenario::Speed(SpeedProfile::sample(&mut inst.rng, cfg.episode_seconds + 1.0));
            0.0
        }
    };
    if let Scenario::TipIn(s) = &inst.scenario {
        inst.pedal = PedalTransition::new(s, 0.5 * ctx.sub.h);
    }
    inst.pedal_state = PedalState::default();
    inst.driver = PedalFilterState::default();
    *x = steady_state(&model, t0).unwrap_or_else(|_| State::zeros());
    inst.w_rigid = x[idx::WHEEL_SPEED];
    inst.t = 0.0;
    inst.steps = 0;
    inst.ended = false;
    inst.prev_cmd = t0;
    inst.te = t0;
    inst.delay.fill(t0);
    inst.head = 0;
    if let Some(c) = ctx.comp {
        // The compensator knows only the nominal plant: its memory starts at that plant's equilibrium.
        let nominal = if cfg.randomize.is_empty() { *x } else { steady_state(c.model(), t0).unwrap_or(*x) };
        inst.comp = c.start(&nominal);
    }
    let out = model.outputs(x);
    let demand = match &inst.scenario {
        Scenario::TipIn(s) => s.demand(0.0),
        Scenario::Speed(_) => 0.0,
    };
    observe(ctx, inst, x, out.accel, out.jerk, demand, obs);
}

/// Maps an action in [−1, 1] (clipped) onto the engine torque limits.
#[inline]
pub fn action_to_torque(a: f32) -> f64 {
    let (lo, hi) = TORQUE_LIMITS;
    lo + (f64::from(a).clamp(-1.0, 1.0) + 1.0) * 0.5 * (hi - lo)
}

/// Maps an engine torque onto the action that commands it (inverse of [`action_to_torque`]).
#[inline]
pub fn torque_to_action(te: f64) -> f32 {
    let (lo, hi) = TORQUE_LIMITS;
    ((te - lo) / (hi - lo) * 2.0 - 1.0).clamp(-1.0, 1.0) as f32
}

#[inline]
fn clip_torque(te: f64) -> f64 {
    te.clamp(TORQUE_LIMITS.0, TORQUE_LIMITS.1)
}

/// The tracking reference at time `t`: rigid acceleration under the (TipIn) demand `demand`, or
/// the reference speed.
#[inline]
fn reference(inst: &Instance, t: f64, demand: f64) -> f64 {
    match &inst.scenario {
        Scenario::TipIn(_) => inst.rigid.accel(inst.w_rigid, clip_torque(demand)),
        Scenario::Speed(p) => p.value(t),
    }
}

/// One instance's control period in progress: what its substeps read and what they accumulate
/// (the trapezoidal sums of the squared tracking error and jerk, the jerk's peak).
#[derive(Clone, Copy, Debug)]
struct Period {
    cmd: f64,
    /// The command after the delay line, and the engine torque at the period's start and now.
    applied: f64,
    te0: f64,
    te_now: f64,
    /// TipIn: the demand on the half-substep grid, and the rigid reference's step over a substep.
    pedal: Option<PedalSampler>,
    rigid: Option<RigidStep>,
    demand: f64,
    e_prev: f64,
    j_prev: f64,
    e_sq: f64,
    j_sq: f64,
    j_peak: f64,
    end: Outputs,
}

/// One control period of one instance; returns (reward, terminated, truncated) and writes the
/// new observation into `obs` (left as it was if the state diverged).
#[inline(always)]
fn step_instance(
    ctx: &Ctx<'_>,
    inst: &mut Instance,
    x: &mut State,
    action: f32,
    obs: &mut [f32],
    info: &mut [f64],
) -> (f64, bool, bool) {
    let mut p = begin(ctx, inst, action);
    start_outputs(ctx, inst, x, &mut p);
    substeps(ctx, inst, x, &mut p);
    finish(ctx, inst, x, &p, obs, info)
}

#[inline(always)]
fn track_signal(cfg: &TaskConfig, o: &Outputs) -> f64 {
    match cfg.task.family {
        Family::TipIn => o.accel,
        Family::SpeedTracking => o.vehicle_speed,
    }
}

/// A period's start: the command through the delay line, the pedal's sampler (the outputs now
/// follow, [`start_outputs`], or in the lanes [`step_lanes`]).
#[inline(always)]
fn begin(ctx: &Ctx<'_>, inst: &mut Instance, action: f32) -> Period {
    let cmd = action_to_torque(action);
    let applied = if inst.delay.is_empty() {
        cmd
    } else {
        let out = inst.delay[inst.head];
        inst.delay[inst.head] = cmd;
        inst.head = (inst.head + 1) % inst.delay.len();
        out
    };
    // The TipIn demand on the half-substep grid (the rigid reference is advanced on the midpoints).
    let pedal = match &inst.scenario {
        Scenario::TipIn(s) => Some(s.resume(&inst.pedal, inst.t, inst.pedal_state)),
        Scenario::Speed(_) => None,
    };
    // TipIn: the rigid reference's step over one substep, the batch's for the nominal plant
    // (randomised instances make their own).
    let rigid = pedal.as_ref().map(|_| if inst.model.is_none() { ctx.sub.rigid } else { inst.rigid.step(ctx.sub.h) });
    let demand = pedal.as_ref().map_or(0.0, |p| p.value());
    Period {
        cmd,
        applied,
        te0: inst.te,
        te_now: inst.te,
        pedal,
        rigid,
        demand,
        e_prev: 0.0,
        j_prev: 0.0,
        e_sq: 0.0,
        j_sq: 0.0,
        j_peak: 0.0,
        end: Outputs::default(),
    }
}

/// The outputs at a period's start, one instance at a time: the tracking error's and jerk's
/// first samples.
#[inline(always)]
fn start_outputs(ctx: &Ctx<'_>, inst: &Instance, x: &State, p: &mut Period) {
    let integ: &PiecewiseExact = inst.model.as_deref().unwrap_or(ctx.shared);
    let start = integ.model().outputs(x);
    p.e_prev = track_signal(ctx.cfg, &start) - reference(inst, inst.t, p.demand);
    p.j_prev = start.jerk;
    p.j_peak = start.jerk.abs();
    p.end = start;
}

/// A period's substeps, one instance at a time.
#[inline(always)]
fn substeps(ctx: &Ctx<'_>, inst: &mut Instance, x: &mut State, p: &mut Period) {
    let integ: &PiecewiseExact = inst.model.as_deref().unwrap_or(ctx.shared);
    let model = integ.model();
    let (sub, h) = (ctx.sub, ctx.sub.h);
    let lag = ctx.cfg.lag_tau;
    let (applied, te0) = (p.applied, p.te0);
    for k in 0..sub.n {
        if let Some(c) = ctx.comp {
            // The compensator answers the command every substep; its internal model is driven by
            // what the engine gives.
            let te = compensated(c, sub, lag, c.torque(&inst.comp, applied), &mut p.te_now);
            integ.substep_own(x, te);
            c.advance(&mut inst.comp, h, applied, te);
        } else {
            let te = if lag > 0.0 { applied + (te0 - applied) * sub.lag_decay[k] } else { applied };
            integ.substep_own(x, te);
        }
        if let (Some(pedal), Some(rigid)) = (p.pedal.as_mut(), p.rigid) {
            pedal.advance();
            rigid.apply(&mut inst.w_rigid, clip_torque(pedal.value()));
            pedal.advance();
            p.demand = pedal.value();
        }
        p.end = model.outputs(x);
        let e = track_signal(ctx.cfg, &p.end) - reference(inst, inst.t + (k + 1) as f64 * h, p.demand);
        p.e_sq += 0.5 * (p.e_prev * p.e_prev + e * e) * h;
        p.j_sq += 0.5 * (p.j_prev * p.j_prev + p.end.jerk * p.end.jerk) * h;
        p.j_peak = p.j_peak.max(p.end.jerk.abs());
        p.e_prev = e;
        p.j_prev = p.end.jerk;
    }
    if let Some(pedal) = &p.pedal {
        inst.pedal_state = pedal.state();
    }
}

/// The compensated actuator over one substep, for one instance or a lane vector. The inverse
/// includes the actuator lag: it asks for the torque that brings the lagged engine torque to the
/// compensator's `demand` within the substep (within the limits). Returns the engine torque at the
/// substep's midpoint and moves `te_now` to its end.
#[inline(always)]
fn compensated<T: Real>(c: &Compensator, sub: &Substeps, lag: f64, demand: T, te_now: &mut T) -> T {
    let k = T::splat;
    let ask = if lag > 0.0 { c.clip((demand - *te_now * k(sub.decay)) / k(1.0 - sub.decay)) } else { demand };
    let te = ask + (*te_now - ask) * k(sub.decay_half);
    *te_now = ask + (*te_now - ask) * k(sub.decay);
    te
}

/// The plant the compensator inverts: the nominal parameters, but for a randomised backlash gap
/// the smallest the plant may have. Its inverse runs open loop: sized for a wider gap than the
/// plant's, the crossing pulse drives the lash into contact at speed and the plant bounces back
/// across the gap (with half the nominal gap, 24 of 256 TipIn tip-ins scored worse than 1.5× the
/// same episode without the compensator); sized for the narrowest, it never overshoots, and a
/// wider gap finishes its crossing under about the command itself, as without the compensator.
fn compensator_model(cfg: &TaskConfig) -> crate::params::DrivelineParams {
    let mut p = cfg.params;
    if let Some(&(_, low, _)) = cfg.randomize.iter().find(|r| r.0 == "alpha_bl") {
        p.alpha_bl *= low;
    }
    p
}

/// Whether this batch's periods run [`W`] instances at a time ([`step_lanes`]): TipIn tasks of
/// the nominal plant, with or without the compensator (the rest run one instance at a time).
fn runs_in_lanes(cfg: &TaskConfig) -> bool {
    cfg.task.family == Family::TipIn && cfg.randomize.is_empty() && !cfg.noop_model
}

/// The substeps of up to [`W`] instances' periods at once, as lane vectors (the same bits as
/// [`start_outputs`] and [`substeps`] for each): lane `l` is `insts[ids[l]]`; lanes past them
/// compute a copy of the first.
#[inline(always)]
fn step_lanes(
    ctx: &Ctx<'_>,
    insts: &mut [Instance],
    ids: &[usize],
    xs: &[State; W],
    ps: &[Period; W],
    watch: &mut SwitchWatch,
) -> LaneEnd {
    let k = ids.len();
    let lane = |l: usize| if l < k { l } else { 0 };
    let integ = ctx.shared;
    let model = integ.model();
    let (sub, h, lag) = (ctx.sub, ctx.sub.h, ctx.cfg.lag_tau);
    let rigid = ctx.sub.rigid;
    let nominal = ctx.nominal_rigid;
    let (lo, hi) = TORQUE_LIMITS;
    let zero = F::splat(0.0);
    let mut x = [zero; NX];
    let (mut applied, mut te0, mut w_rigid) = (zero, zero, zero);
    // The compensator's memories: its model's and twin's states, the side, the lagged torque.
    let comp = ctx.comp;
    let (mut xn, mut xl, mut side, mut te_now) = ([zero; NX], [zero; NX], zero, zero);
    for l in 0..W {
        let (p, xs) = (&ps[lane(l)], &xs[lane(l)]);
        for (v, lanes) in x.iter_mut().enumerate() {
            lanes.0[l] = xs[v];
        }
        if comp.is_some() {
            let m = &insts[ids[lane(l)]].comp;
            for v in 0..NX {
                (xn[v].0[l], xl[v].0[l]) = (m.model[v], m.twin[v]);
            }
            (side.0[l], te_now.0[l]) = (m.side.code(), p.te_now);
        }
        (applied.0[l], te0.0[l], w_rigid.0[l]) = (p.applied, p.te0, insts[ids[lane(l)]].w_rigid);
    }
    let mut pedal =
        PedalLanes::new(std::array::from_fn(|l| ps[lane(l)].pedal.as_ref().expect("TipIn lanes have a pedal")));
    let mut demand = pedal.value();
    // The outputs at the start ([`start_outputs`] of every lane; the sums start at zero).
    let start = model.outputs_of(&x);
    let mut e_prev = start.accel - nominal.accel_of(w_rigid, demand.clamp(lo, hi));
    let (mut j_prev, mut e_sq, mut j_sq, mut j_peak) = (start.jerk, zero, zero, start.jerk.abs());
    let mut end = start;
    for k in 0..sub.n {
        let te = if let Some(c) = comp {
            compensated(c, sub, lag, c.clip(c.demand_of(&xn, &xl, side, applied)), &mut te_now)
        } else if lag > 0.0 {
            applied + (te0 - applied) * F::splat(sub.lag_decay[k])
        } else {
            applied
        };
        integ.substep_lanes(&mut x, te, watch);
        if let Some(c) = comp {
            c.advance_lanes(&mut xn, &mut xl, &mut side, applied, te, watch);
        }
        pedal.advance();
        rigid.apply_to(&mut w_rigid, pedal.value().clamp(lo, hi));
        pedal.advance();
        demand = pedal.value();
        let out = model.outputs_of(&x);
        let e = out.accel - nominal.accel_of(w_rigid, demand.clamp(lo, hi));
        let half = F::splat(0.5);
        e_sq = e_sq + half * (e_prev * e_prev + e * e) * F::splat(h);
        j_sq = j_sq + half * (j_prev * j_prev + out.jerk * out.jerk) * F::splat(h);
        j_peak = j_peak.max(out.jerk.abs());
        e_prev = e;
        j_prev = out.jerk;
        end = out;
    }
    let pedal_states = pedal.states();
    for l in 0..k {
        insts[ids[l]].w_rigid = w_rigid.0[l];
        insts[ids[l]].pedal_state = pedal_states[l];
        if comp.is_some() {
            let m = &mut insts[ids[l]].comp;
            m.model = State::from_fn(|v, _| xn[v].0[l]);
            m.twin = State::from_fn(|v, _| xl[v].0[l]);
            m.side = crate::spring::Region::of_code(side.0[l]);
        }
    }
    let te = if comp.is_some() { te_now } else { held_torque(ctx.cfg, sub, applied, te0) };
    LaneEnd { x, demand, w_rigid, te, sums: [e_sq, j_sq, j_peak], out: end }
}

/// What [`step_lanes`] leaves for the period's end ([`Job::finish_lanes`]): the lanes' states, the
/// driver's demand, the rigid reference, the engine torque, the sums of the squared tracking error
/// and jerk and the jerk's peak, and the outputs at the period's end.
struct LaneEnd {
    x: [F; NX],
    demand: F,
    w_rigid: F,
    te: F,
    sums: [F; 3],
    out: Outputs<F>,
}

/// A period's end: the actuator's state, the clocks, the reward and info, the observation.
#[inline(always)]
fn finish(
    ctx: &Ctx<'_>,
    inst: &mut Instance,
    x: &mut State,
    p: &Period,
    obs: &mut [f32],
    info: &mut [f64],
) -> (f64, bool, bool) {
    let (cfg, sub) = (ctx.cfg, ctx.sub);
    let (cmd, applied, te0, demand, end) = (p.cmd, p.applied, p.te0, p.demand, p.end);
    inst.te = if ctx.comp.is_some() { p.te_now } else { held_torque(cfg, sub, applied, te0) };
    inst.t += sub.period;
    inst.steps += 1;
    let truncated = inst.steps as usize >= sub.episode_steps;
    let prev_cmd = inst.prev_cmd;
    inst.prev_cmd = cmd;
    let reference = reference(inst, inst.t, demand);
    let (row, reward) = period_row(cfg, sub.period, cmd, prev_cmd, [p.e_sq, p.j_sq, p.j_peak], end, reference, inst.te);
    let diverged = !x.iter().all(|v| v.is_finite()) || !row.iter().all(|v| v.is_finite()) || !reward.is_finite();
    if diverged {
        *x = State::zeros();
        return diverged_end(info, truncated);
    }
    info.copy_from_slice(&row);
    observe(ctx, inst, x, end.accel, end.jerk, demand, obs);
    (reward, false, truncated)
}

/// A period whose state or results are not finite: never hand them on. The last observation
/// stays, the info row is zeros but the divergence flag, and the episode ends (the caller zeroes
/// the state).
#[inline]
fn diverged_end(info: &mut [f64], truncated: bool) -> (f64, bool, bool) {
    info.fill(0.0);
    info[INFO_LEN - 1] = 1.0;
    (0.0, true, truncated)
}

/// The observation's values clipped into the channels' bounds (values past the channels as
/// they are); one instance or a lane vector.
#[inline(always)]
fn clip_to_channels<T: Real>(vals: &[T; 17], channels: &[Channel]) -> [T; 17] {
    // A loop, not `array::from_fn`: that stayed a call, built for the baseline instruction set.
    let mut out = *vals;
    for (v, c) in out.iter_mut().zip(channels) {
        *v = v.clamp(c.low, c.high);
    }
    out
}

/// The engine torque at a period's end without the compensator (lagged, or the command).
#[inline(always)]
fn held_torque<T: Real>(cfg: &TaskConfig, sub: &Substeps, applied: T, te0: T) -> T {
    if cfg.lag_tau > 0.0 { applied + (te0 - applied) * T::splat(sub.period_decay) } else { applied }
}

/// A period's info row (columns as in [`INFO_FIELDS`]) and reward, from its command and the last
/// one, its sums (squared tracking error, squared jerk, the jerk's peak), its end's outputs, the
/// tracking reference and the engine torque at its end; one instance or a lane vector.
#[allow(clippy::too_many_arguments)]
#[inline(always)]
fn period_row<T: Real>(
    cfg: &TaskConfig,
    period: f64,
    cmd: T,
    prev_cmd: T,
    sums: [T; 3],
    end: Outputs<T>,
    reference: T,
    te: T,
) -> ([T; INFO_LEN], T) {
    let c = T::splat;
    let rate = cmd - prev_cmd;
    let torque_rate_sq = rate * rate;
    let (track_error_sq, jerk_rms_sq) = (sums[0] / c(period), sums[1] / c(period));
    let w = cfg.reward_weights;
    let terms = [c(-w.track) * track_error_sq, c(-w.jerk) * jerk_rms_sq, c(-w.torque_rate) * torque_rate_sq];
    let row = [
        track_error_sq,
        jerk_rms_sq,
        torque_rate_sq,
        sums[2],
        terms[0],
        terms[1],
        terms[2],
        end.accel,
        end.vehicle_speed,
        reference,
        te,
        c(0.0),
    ];
    (row, (terms[0] + terms[1]) + terms[2])
}

/// The TipIn observation's values before noise and clipping (channels as in
/// [`crate::tasks::channels`]): the speeds, the vehicle's acceleration and jerk, the driver's
/// clipped demand and its rigid reference, the last command, then the plant state.
#[inline(always)]
fn tipin_values<T: Real>(x: &[T; NX], accel: T, jerk: T, demand: T, rigid_accel: T, prev_cmd: T) -> [T; 17] {
    let mut vals = [T::splat(0.0); 17];
    vals[..7].copy_from_slice(&[x[idx::ENGINE_SPEED], x[idx::WHEEL_SPEED], accel, jerk, demand, rigid_accel, prev_cmd]);
    vals[7..7 + NX].copy_from_slice(x);
    vals
}

/// The `noop_model` step: only the episode clock moves (what is left is the framework's cost).
#[inline]
fn noop_step(ctx: &Ctx<'_>, inst: &mut Instance, info: &mut [f64]) -> (f64, bool, bool) {
    inst.t += ctx.sub.period;
    inst.steps += 1;
    info.fill(0.0);
    (0.0, false, inst.steps as usize >= ctx.sub.episode_steps)
}

/// Writes the observation of the current instant (measured channels with noise), clipped into
/// the channel bounds; `demand` is the TipIn driver's demand now (unused for SpeedTracking).
/// Inlined, so that the step builds it with the step's vector width.
#[inline(always)]
fn observe(ctx: &Ctx<'_>, inst: &mut Instance, x: &State, accel: f64, jerk: f64, demand: f64, obs: &mut [f32]) {
    let cfg = ctx.cfg;
    let t = inst.t;
    let rw = inst.rigid.rw;
    let noisy = |k: usize, v: f64, rng: &mut Rng| {
        let s = cfg.noise.get(k).copied().unwrap_or(0.0);
        if s > 0.0 { v + s * rng.normal() } else { v }
    };
    let mut vals = [0.0f64; 17];
    match &inst.scenario {
        Scenario::TipIn(_) => {
            let demand = clip_torque(demand);
            let x = &x.data.0[0];
            vals = tipin_values(x, accel, jerk, demand, inst.rigid.accel(inst.w_rigid, demand), inst.prev_cmd);
            for (k, v) in vals[..4].iter_mut().enumerate() {
                *v = noisy(k, *v, &mut inst.rng);
            }
        }
        Scenario::Speed(p) => {
            vals[0] = noisy(0, x[idx::ENGINE_SPEED], &mut inst.rng);
            vals[1] = noisy(1, x[idx::WHEEL_SPEED], &mut inst.rng);
            vals[2] = noisy(2, rw * x[idx::WHEEL_SPEED], &mut inst.rng);
            vals[3] = noisy(3, accel, &mut inst.rng);
            vals[4] = noisy(4, jerk, &mut inst.rng);
            vals[5] = p.value(t);
            vals[6] = p.value(t + 0.5);
            vals[7] = p.value(t + 1.0);
            // The driver reads the measured speed; through the pedal (v1) its command reaches
            // the demand one period later, and the demand observed now is the pedal's output.
            let driver = cfg.task.driver().unwrap_or(&DRIVER_V0);
            let command = clip_torque(driver.command(p, &ctx.nominal_rigid, t, vals[2]));
            vals[8] = match &ctx.sub.driver_pedal {
                Some(pedal) => {
                    let now = inst.driver.y;
                    inst.driver = pedal.advance(inst.driver, command);
                    clip_torque(now)
                }
                None => command,
            };
            vals[9] = inst.prev_cmd;
            vals[10..10 + NX].copy_from_slice(&x.data.0[0]);
        }
    }
    for (o, v) in obs.iter_mut().zip(clip_to_channels(&vals, ctx.channels)) {
        *o = v as f32;
    }
}

mod crew;
mod fork;
pub mod snapshot;

pub use self::fork::{Image, Images};

#[cfg(test)]
mod tests;

//! Snapshots of a batch's complete state: plant, RNGs, episode clocks, scenarios, randomised
//! parameters, actuator delay line and lag, compensator memory and the last observations.
//!
//! The format is a small versioned binary record (little-endian, every float by its bits, so a
//! restore is bit-exact), tagged with the task and its resolved configuration and closed by a
//! checksum. It holds per-instance data in instance order, not the engine's block layout, so it
//! does not depend on [`LANES`](super::LANES). Derived data (propagator tables, pedal
//! transitions, rigid references) is rebuilt from what it derives from, by the same code.
//!
//! ```text
//! "DRVLSNAP" | version u32 | config-JSON len u32 + bytes | n u64 | started u8
//! | plant state n×7 f64 | last observations n×d f32 | n instance records | FNV-1a 64 of all before
//! ```

use std::sync::Arc;

use super::{BatchEnv, EnvError, Instance, load_state, store_state};
use crate::compensator::CompensatorState;
use crate::integrator::{Integrator, PiecewiseExact};
use crate::model::{Driveline, ModelKind, NX, State};
use crate::params::{DrivelineParams, PARAM_SPECS};
use crate::rigid::RigidDriveline;
use crate::rng::Rng;
use crate::spring::Region;
use crate::tasks::{
    PedalFilterState, PedalState, PedalTransition, Scenario, SpeedProfile, TORQUE_LIMITS, TipInScenario,
};

const MAGIC: &[u8; 8] = b"DRVLSNAP";
const VERSION: u32 = 3;

/// The configuration a snapshot belongs to: task name and resolved options, as canonical JSON.
fn fingerprint(env: &BatchEnv) -> String {
    serde_json::json!({ "task": env.cfg.task.name(), "config": env.cfg.to_json() }).to_string()
}

fn invalid(why: impl Into<String>) -> EnvError {
    EnvError::Snapshot(why.into())
}

/// Rewrites the checksum of an edited snapshot (for tools that edit them, like the fuzzer).
pub fn reseal(bytes: &mut [u8]) {
    if let Some(n) = bytes.len().checked_sub(8) {
        let sum = fnv1a(&bytes[..n]);
        bytes[n..].copy_from_slice(&sum.to_le_bytes());
    }
}

fn fnv1a(bytes: &[u8]) -> u64 {
    bytes.iter().fold(0xcbf2_9ce4_8422_2325, |h, &b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3))
}

struct Writer(Vec<u8>);

impl Writer {
    fn u8(&mut self, v: u8) {
        self.0.push(v);
    }
    fn u32(&mut self, v: u32) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.0.extend_from_slice(&v.to_le_bytes());
    }
    fn f64(&mut self, v: f64) {
        self.u64(v.to_bits());
    }
    fn len(&mut self, n: usize) {
        // Lengths inside a batch (delay lines, profiles, JSON) are far below 2³².
        self.u32(u32::try_from(n).unwrap_or(u32::MAX));
    }
}

/// Reads a record, failing (never panicking) on truncated or malformed input.
struct Reader<'a> {
    buf: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize) -> Result<&'a [u8], EnvError> {
        let end = self.pos.checked_add(n).filter(|&e| e <= self.buf.len()).ok_or_else(|| invalid("truncated"))?;
        let s = &self.buf[self.pos..end];
        self.pos = end;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8, EnvError> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32, EnvError> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().unwrap_or_default()))
    }
    fn u64(&mut self) -> Result<u64, EnvError> {
        Ok(u64::from_le_bytes(self.take(8)?.try_into().unwrap_or_default()))
    }
    fn bool(&mut self, what: &str) -> Result<bool, EnvError> {
        match self.u8()? {
            0 => Ok(false),
            1 => Ok(true),
            v => Err(invalid(format!("{what}: flag {v} is not 0 or 1"))),
        }
    }
    /// A finite float (every float of a live batch is finite: diverged instances are zeroed).
    fn f64(&mut self, what: &str) -> Result<f64, EnvError> {
        let v = f64::from_bits(self.u64()?);
        if v.is_finite() { Ok(v) } else { Err(invalid(format!("{what} is {v}"))) }
    }
    /// A length that the rest of the record must be able to hold (`item` bytes each).
    fn len(&mut self, item: usize) -> Result<usize, EnvError> {
        let n = self.u32()? as usize;
        if n.saturating_mul(item) > self.buf.len() - self.pos {
            return Err(invalid("truncated"));
        }
        Ok(n)
    }
    /// A state vector of finite values.
    fn state(&mut self, what: &str) -> Result<State, EnvError> {
        let x = self.memory()?;
        match x.iter().find(|v| !v.is_finite()) {
            Some(v) => Err(invalid(format!("{what} is {v}"))),
            None => Ok(x),
        }
    }
    /// Any floats: the compensator's memory is restored as it was, even after a divergence
    /// (it is never observed; a non-finite plant state ends the episode).
    fn memory(&mut self) -> Result<State, EnvError> {
        let mut x = State::zeros();
        for v in x.iter_mut() {
            *v = f64::from_bits(self.u64()?);
        }
        Ok(x)
    }
}

impl BatchEnv {
    /// The batch's complete state as bytes (see the module docs); [`BatchEnv::restore`] on a
    /// batch of the same task, options and size continues exactly where this one is.
    pub fn snapshot(&self) -> Vec<u8> {
        let d = self.obs_dim();
        let config = fingerprint(self);
        let mut w = Writer(Vec::with_capacity(64 + config.len() + self.n * (NX * 8 + d * 4 + 160)));
        w.0.extend_from_slice(MAGIC);
        w.u32(VERSION);
        w.len(config.len());
        w.0.extend_from_slice(config.as_bytes());
        w.u64(self.n as u64);
        w.u8(u8::from(self.started));
        for i in 0..self.n {
            load_state(&self.state, i).iter().for_each(|&v| w.f64(v));
        }
        self.last_obs.iter().for_each(|&v| w.u32(v.to_bits()));
        for inst in &self.inst {
            write_instance(&mut w, inst);
        }
        let sum = fnv1a(&w.0);
        w.u64(sum);
        w.0
    }

    /// An upper bound of the size of this batch's snapshots [bytes] (what a server may accept).
    pub fn max_snapshot_bytes(&self) -> usize {
        let points = match &self.cfg.scenario {
            Some(Scenario::Speed(p)) => p.points.len().max(256),
            _ => 256,
        };
        let per_instance =
            NX * 8 + self.obs_dim() * 4 + 8 * (PARAM_SPECS.len() + self.cfg.delay_steps) + 16 * points + 256;
        (1 << 20) + fingerprint(self).len() + self.n.saturating_mul(per_instance)
    }

    /// Restores a [`BatchEnv::snapshot`] of a batch of the same task, resolved options and size.
    /// A snapshot that does not fit, is corrupt or truncated is an error and leaves the batch as
    /// it was.
    pub fn restore(&mut self, bytes: &[u8]) -> Result<(), EnvError> {
        let body_len = bytes.len().checked_sub(8).ok_or_else(|| invalid("truncated"))?;
        let (body, sum) = bytes.split_at(body_len);
        if !body.starts_with(MAGIC) {
            return Err(invalid("not a driveline batch snapshot"));
        }
        if fnv1a(body) != u64::from_le_bytes(sum.try_into().unwrap_or_default()) {
            return Err(invalid("checksum mismatch (corrupt or truncated)"));
        }
        let mut r = Reader { buf: body, pos: MAGIC.len() };
        let version = r.u32()?;
        if version != VERSION {
            return Err(invalid(format!("format version {version}, this engine reads {VERSION}")));
        }
        let len = r.len(1)?;
        let config = std::str::from_utf8(r.take(len)?).map_err(|_| invalid("configuration is not UTF-8"))?;
        let own = fingerprint(self);
        if config != own {
            return Err(invalid(format!(
                "it is of another task or configuration: snapshot {config}, this batch {own}"
            )));
        }
        let n = r.u64()?;
        if n != self.n as u64 {
            return Err(invalid(format!("it holds {n} instances, this batch {}", self.n)));
        }
        let started = r.bool("started")?;
        let d = self.obs_dim();
        if (self.n * (NX * 8 + d * 4)) > body.len() - r.pos {
            return Err(invalid("truncated"));
        }
        let mut state = vec![0.0; self.state.len()];
        for i in 0..self.n {
            store_state(&mut state, i, &r.state("plant state")?);
        }
        let mut last_obs = Vec::with_capacity(self.n * d);
        for k in 0..self.n * d {
            let v = f32::from_bits(r.u32()?);
            // Inside the observation space, as every observation the engine writes.
            let c = &self.channels[k % d];
            if !(v >= c.low as f32 && v <= c.high as f32) {
                return Err(invalid(format!("observation {} = {v} is outside [{}, {}]", c.name, c.low, c.high)));
            }
            last_obs.push(v);
        }
        let inst =
            self.inst.iter().map(|old| read_instance(&mut r, self, old, started)).collect::<Result<Vec<_>, _>>()?;
        if r.pos != body.len() {
            return Err(invalid(format!("{} bytes after the last instance", body.len() - r.pos)));
        }
        // Everything decoded and checked: only now replace the batch's state.
        self.state = state;
        self.last_obs = last_obs;
        self.inst = inst;
        self.started = started;
        Ok(())
    }
}

/// Within the engine's torque limits (with a rounding margin: lagged torques are convex
/// combinations of clipped ones).
fn in_torque_range(te: f64) -> bool {
    let (lo, hi) = TORQUE_LIMITS;
    let margin = 1e-9 * (hi - lo);
    te >= lo - margin && te <= hi + margin
}

fn write_instance(w: &mut Writer, inst: &Instance) {
    inst.rng.state().iter().for_each(|&s| w.u64(s));
    match &inst.model {
        None => w.u8(0),
        Some(m) => {
            w.u8(1);
            let p = &m.model().params;
            PARAM_SPECS.iter().for_each(|s| w.f64(p.get(s.name).unwrap_or(f64::NAN)));
        }
    }
    match &inst.scenario {
        Scenario::TipIn(s) => {
            w.u8(0);
            [s.t0, s.t1, s.onset, s.zeta, s.omega_n].iter().for_each(|&v| w.f64(v));
        }
        Scenario::Speed(p) => {
            w.u8(1);
            w.len(p.points.len());
            p.points.iter().for_each(|&(t, v)| {
                w.f64(t);
                w.f64(v);
            });
        }
    }
    w.f64(inst.t);
    w.u32(inst.steps);
    w.u8(u8::from(inst.ended));
    w.f64(inst.w_rigid);
    w.f64(inst.prev_cmd);
    w.f64(inst.te);
    w.len(inst.delay.len());
    inst.delay.iter().for_each(|&v| w.f64(v));
    w.len(inst.head);
    inst.comp.model.iter().chain(inst.comp.twin.iter()).for_each(|&v| w.f64(v));
    w.u8(inst.comp.side as u8);
    let p = inst.pedal_state;
    w.f64(p.y);
    w.f64(p.dy);
    w.u8(u8::from(p.moving));
    w.f64(inst.driver.y);
    w.f64(inst.driver.dy);
}

fn read_instance(r: &mut Reader<'_>, env: &BatchEnv, old: &Instance, started: bool) -> Result<Instance, EnvError> {
    let mut s = [0u64; 4];
    for v in &mut s {
        *v = r.u64()?;
    }
    if s == [0; 4] {
        return Err(invalid("an RNG state is all zeros"));
    }
    let rng = Rng::from_state(s);
    let (model, rigid) = if r.bool("own parameters")? {
        let mut p = DrivelineParams::default();
        for spec in PARAM_SPECS {
            let v = r.f64(spec.name)?;
            p.set(spec.name, v).map_err(|e| invalid(e.to_string()))?;
        }
        let model = Driveline::new(p, ModelKind::Nonlinear).map_err(|e| invalid(e.to_string()))?;
        (Some(Arc::new(PiecewiseExact::new(model, env.shared.max_substep()))), RigidDriveline::of(&model))
    } else {
        (None, env.nominal_rigid)
    };
    if started && model.is_some() == env.cfg.randomize.is_empty() {
        return Err(invalid("per-instance parameters do not match the batch's randomisation"));
    }
    let (scenario, pedal) = match r.u8()? {
        0 => {
            let mut v = [0.0; 5];
            for (x, name) in v.iter_mut().zip(["t0", "t1", "onset", "zeta", "omega_n"]) {
                *x = r.f64(name)?;
            }
            let s = TipInScenario { t0: v[0], t1: v[1], onset: v[2], zeta: v[3], omega_n: v[4] };
            s.check().map_err(|why| invalid(format!("pedal scenario: {why}")))?;
            (Scenario::TipIn(s), PedalTransition::new(&s, 0.5 * env.sub.h))
        }
        1 => {
            let k = r.len(16)?;
            let mut points = Vec::with_capacity(k);
            for _ in 0..k {
                points.push((r.f64("speed time")?, r.f64("speed")?));
            }
            let p = SpeedProfile { points };
            p.check().map_err(|why| invalid(format!("speed profile: {why}")))?;
            (Scenario::Speed(p), old.pedal)
        }
        tag => return Err(invalid(format!("unknown scenario tag {tag}"))),
    };
    let t = r.f64("episode time")?;
    let steps = r.u32()?;
    if steps as usize > env.cfg.episode_steps() {
        return Err(invalid(format!("{steps} steps into an episode of {}", env.cfg.episode_steps())));
    }
    let ended = r.bool("ended")?;
    let (w_rigid, prev_cmd, te) = (r.f64("rigid speed")?, r.f64("previous command")?, r.f64("engine torque")?);
    // Commands and engine torques lie in the torque range (they are clipped into it).
    if !in_torque_range(prev_cmd) || !in_torque_range(te) {
        return Err(invalid(format!("torques {prev_cmd}, {te} N*m outside the engine's range")));
    }
    let k = r.len(8)?;
    if k != env.cfg.delay_steps {
        return Err(invalid(format!("delay line of {k} steps, this batch has {}", env.cfg.delay_steps)));
    }
    let delay = (0..k).map(|_| r.f64("delayed command")).collect::<Result<Vec<_>, _>>()?;
    if let Some(v) = delay.iter().find(|v| !in_torque_range(**v)) {
        return Err(invalid(format!("delayed command {v} N*m outside the engine's range")));
    }
    let head = r.u32()? as usize;
    if head >= k.max(1) {
        return Err(invalid(format!("delay-line head {head} outside the line of {k}")));
    }
    let (cm, twin) = (r.memory()?, r.memory()?);
    let side = match r.u8()? {
        v @ 0..=2 => Region::ALL[v as usize],
        v => return Err(invalid(format!("unknown backlash side {v}"))),
    };
    let pedal_state =
        PedalState { y: r.f64("pedal state")?, dy: r.f64("pedal rate")?, moving: r.bool("pedal moving")? };
    // The filter's `y − 1` of a step response stays within (−2, 2) (an overshoot below 100 %).
    if pedal_state.y.abs() > 2.0 || (!pedal_state.moving && (pedal_state.y, pedal_state.dy) != (0.0, 0.0)) {
        return Err(invalid(format!("pedal state {pedal_state:?} is no step response's")));
    }
    let driver = PedalFilterState { y: r.f64("driver pedal")?, dy: r.f64("driver pedal rate")? };
    // The pedal passes commands inside the torque range and does not overshoot (ζ ≥ 1).
    if !in_torque_range(driver.y) {
        return Err(invalid(format!("driver pedal {} N*m outside the engine's range", driver.y)));
    }
    Ok(Instance {
        driver,
        pedal_state,
        rng,
        model,
        rigid,
        scenario,
        pedal,
        t,
        steps,
        ended,
        w_rigid,
        prev_cmd,
        te,
        delay,
        head,
        comp: CompensatorState { model: cm, twin, side },
    })
}

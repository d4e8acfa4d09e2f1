//! Forking: an instance's complete state (plant, actuator lag, delay line, compensator memory,
//! scenario and its future, episode clocks and reward bookkeeping, RNG, last observation: what a
//! snapshot holds of it) copied into other instances of a batch, in memory and bit-exactly. A
//! forked instance continues exactly as its source would under the same actions, which makes the
//! engine its own exact model for a sampling planner: fork the instance into K lanes, roll out K
//! action sequences, keep the best.
//!
//! ```text
//! source batch ──image(i)──▶ Image { state, instance, observation } ──apply──▶ lanes j₁ … j_K
//! ```

use super::{BatchEnv, EnvError, Instance, load_state, store_state};
use crate::model::State;
use crate::tasks::{Scenario, TaskConfig};

/// One instance's complete state, taken from a batch to be written into instances of a batch
/// of the same task and configuration.
#[derive(Clone, Debug)]
pub struct Image {
    cfg: TaskConfig,
    state: State,
    inst: Instance,
    obs: Vec<f32>,
}

/// The images of a fork's sources: one per distinct source instance, and which one each target
/// takes.
#[derive(Clone, Debug)]
pub struct Images {
    images: Vec<Image>,
    pick: Vec<usize>,
}

impl BatchEnv {
    /// The complete state of instance `i` (an error before the first reset or for an index out
    /// of range).
    pub fn image(&self, i: usize) -> Result<Image, EnvError> {
        if !self.started {
            return Err(EnvError::NotReset);
        }
        if i >= self.n {
            return Err(EnvError::Fork(format!("source index {i} is out of range for a batch of {}", self.n)));
        }
        let d = self.obs_dim();
        Ok(Image {
            cfg: self.cfg.clone(),
            state: load_state(&self.state, i),
            inst: self.inst[i].clone(),
            obs: self.last_obs[i * d..(i + 1) * d].to_vec(),
        })
    }

    /// The images of instances `sources` (one per distinct index: a planner forks one instance
    /// into many lanes).
    pub fn images(&self, sources: &[usize]) -> Result<Images, EnvError> {
        let mut unique: Vec<usize> = sources.to_vec();
        unique.sort_unstable();
        unique.dedup();
        let images = unique.iter().map(|&i| self.image(i)).collect::<Result<Vec<_>, _>>()?;
        let pick = sources.iter().map(|i| unique.binary_search(i).unwrap_or(0)).collect();
        Ok(Images { images, pick })
    }

    /// Writes the `k`-th source's image into instance `into[k]` for every `k` (one source: into
    /// every target). Everything is checked before anything changes: the batch must be started,
    /// the targets in range, the images of a batch of the same task and resolved configuration.
    pub fn apply(&mut self, images: &Images, into: &[usize]) -> Result<(), EnvError> {
        if !self.started {
            return Err(EnvError::NotReset);
        }
        let sources = images.pick.len();
        if sources != into.len() && sources != 1 {
            return Err(EnvError::Fork(format!("{sources} sources for {} targets", into.len())));
        }
        if let Some(&j) = into.iter().find(|&&j| j >= self.n) {
            return Err(EnvError::Fork(format!("target index {j} is out of range for a batch of {}", self.n)));
        }
        // Same task and resolved options (channels, delay line, randomisation, scenario rules), so
        // the instance means in this batch what it meant in its own.
        if let Some(img) = images.images.iter().find(|img| img.cfg != self.cfg) {
            return Err(EnvError::Fork(format!(
                "the source batch is of another task or configuration ({} into {})",
                img.cfg.task.name(),
                self.cfg.task.name()
            )));
        }
        let d = self.obs_dim();
        for (k, &j) in into.iter().enumerate() {
            let img = &images.images[images.pick[if sources == 1 { 0 } else { k }]];
            store_state(&mut self.state, j, &img.state);
            fork_instance(&mut self.inst[j], &img.inst);
            self.last_obs[j * d..(j + 1) * d].copy_from_slice(&img.obs);
        }
        Ok(())
    }

    /// Copies instance `sources[k]` of `from` (this batch if `None`) into instance `into[k]` of
    /// this batch, for every `k` (`sources` may be one index for every target); all sources are
    /// read before any target is written. The source batch must be of the same task and resolved
    /// configuration (as for a snapshot). An error changes nothing.
    pub fn fork(&mut self, from: Option<&BatchEnv>, sources: &[usize], into: &[usize]) -> Result<(), EnvError> {
        let images = from.unwrap_or(self).images(sources)?;
        self.apply(&images, into)
    }

    /// Every instance's last observation (`N × obs_dim`): what a fork leaves in the targets.
    pub fn observations(&self) -> &[f32] {
        &self.last_obs
    }
}

/// `dst` becomes a copy of `src`, reusing `dst`'s buffers (the delay line, a speed profile's
/// points) where they fit.
fn fork_instance(dst: &mut Instance, src: &Instance) {
    let Instance {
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
        comp,
        pedal_state,
        driver,
    } = src;
    dst.rng = *rng;
    dst.model.clone_from(model);
    dst.rigid = *rigid;
    match (&mut dst.scenario, scenario) {
        (Scenario::Speed(d), Scenario::Speed(s)) => d.points.clone_from(&s.points),
        (d, s) => d.clone_from(s),
    }
    dst.pedal = *pedal;
    dst.t = *t;
    dst.steps = *steps;
    dst.ended = *ended;
    dst.w_rigid = *w_rigid;
    dst.prev_cmd = *prev_cmd;
    dst.te = *te;
    dst.delay.copy_from_slice(delay);
    dst.head = *head;
    dst.comp = *comp;
    dst.pedal_state = *pedal_state;
    dst.driver = *driver;
}

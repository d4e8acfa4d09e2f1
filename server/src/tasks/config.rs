//! Per-batch task options: defaults, parsing from a JSON object (the form every front end sends:
//! Python keyword arguments, gRPC config), and validation that names the offending option.

use serde_json::{Map, Value};
use thiserror::Error;

use super::{Family, Scenario, SpeedProfile, TaskId, TipInScenario, channels};
use crate::error::ParamError;
use crate::params::{self, DrivelineParams};

/// A task option that cannot be used.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ConfigError {
    #[error("unknown task `{0}` (known: {known})", known = super::TASK_NAMES.join(", "))]
    UnknownTask(String),
    #[error("unknown option `{0}` (known: {known})", known = OPTION_NAMES.join(", "))]
    UnknownOption(String),
    #[error("option `{option}`: {message}")]
    Invalid { option: String, message: String },
    #[error("option `params`: {0}")]
    Param(#[from] ParamError),
}

fn invalid(option: &str, message: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { option: option.to_owned(), message: message.into() }
}

/// Every option a batch accepts.
pub const OPTION_NAMES: [&str; 15] = [
    "params",
    "randomize",
    "noise",
    "delay_steps",
    "lag_tau",
    "control_period",
    "episode_seconds",
    "reward_weights",
    "observe",
    "autoreset_mode",
    "substep",
    "compensator",
    "omega_b",
    "scenario",
    "noop_model",
];

/// What the observation holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Observe {
    /// The task's measured and reference channels.
    #[default]
    Default,
    /// The default channels plus the true plant state (twists and speeds).
    Full,
}

/// Gymnasium 1.x vector autoreset modes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum AutoresetMode {
    /// The step after an episode ends resets that instance (its action is ignored, reward 0).
    #[default]
    NextStep,
    /// The instance is reset within the step that ends it; the final observation is returned apart.
    SameStep,
    /// Instances are reset only by an explicit `reset` (with a mask).
    Disabled,
}

impl AutoresetMode {
    /// Parses `next_step`, `same_step`, `disabled` (or Gymnasium's `NextStep` / `SameStep` / `Disabled`).
    pub fn parse(s: &str) -> Option<Self> {
        match s.to_ascii_lowercase().replace('_', "").as_str() {
            "nextstep" => Some(Self::NextStep),
            "samestep" => Some(Self::SameStep),
            "disabled" => Some(Self::Disabled),
            _ => None,
        }
    }

    /// The snake_case name.
    pub fn name(self) -> &'static str {
        match self {
            Self::NextStep => "next_step",
            Self::SameStep => "same_step",
            Self::Disabled => "disabled",
        }
    }
}

/// Reward weights: `reward = −(track·e² + jerk·j_rms² + torque_rate·Δu²)` per control period.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RewardWeights {
    /// Weight of the mean squared tracking error over the period.
    pub track: f64,
    /// Weight of the squared RMS jerk over the period [(m/s³)⁻²].
    pub jerk: f64,
    /// Weight of the squared torque-command change [(N·m)⁻²].
    pub torque_rate: f64,
}

impl RewardWeights {
    /// Defaults per task, chosen so that for the pass-through controller (engine torque =
    /// driver demand) on the default scenarios the tracking and jerk terms are of the same size
    /// (see the README's task section for the measured magnitudes). SpeedTracking-v1's driver
    /// shakes the car a tenth as much as v0's, so its jerk weighs ten times more.
    pub fn default_for(task: TaskId) -> Self {
        match (task.family, task.version) {
            (Family::TipIn, _) => Self { track: 1.0, jerk: 0.007, torque_rate: 1e-5 },
            (Family::SpeedTracking, 0) => Self { track: 1.0, jerk: 1e-4, torque_rate: 1e-5 },
            (Family::SpeedTracking, _) => Self { track: 1.0, jerk: 1e-3, torque_rate: 1e-5 },
        }
    }
}

/// Engine torque limits [N·m]; the action's [−1, 1] maps linearly onto them.
pub const TORQUE_LIMITS: (f64, f64) = (-100.0, 400.0);

/// Every per-batch option, resolved.
#[derive(Clone, Debug, PartialEq)]
pub struct TaskConfig {
    pub task: TaskId,
    /// Nominal plant parameters (the paper's table unless overridden).
    pub params: DrivelineParams,
    /// Per-episode multiplicative randomisation: `(parameter, low factor, high factor)`, uniform.
    pub randomize: Vec<(&'static str, f64, f64)>,
    /// Gaussian sensor-noise standard deviation per observation channel (channel units).
    pub noise: Vec<f64>,
    /// Whole control periods between a torque command and its effect.
    pub delay_steps: usize,
    /// First-order actuator lag time constant [s] (0: none).
    pub lag_tau: f64,
    /// Control period [s] (default 0.01).
    pub control_period: f64,
    /// Episode length [s] (TipIn 5, SpeedTracking 30); the episode is truncated after it.
    pub episode_seconds: f64,
    pub reward_weights: RewardWeights,
    pub observe: Observe,
    pub autoreset_mode: AutoresetMode,
    /// Longest integration substep [s] (default 0.001; jerk is sampled at this rate).
    pub substep: f64,
    /// Drive the plant through the inverse-simulation compensator (actions are its command).
    pub compensator: bool,
    /// The compensator's filter break frequency ωb [rad/s].
    pub omega_b: f64,
    /// A fixed scenario for every episode instead of a random one (the benchmark's named cases).
    pub scenario: Option<Scenario>,
    /// Benchmarking only: skip the plant and the task dynamics (the state stays at its reset
    /// value, reward 0, episodes still time out), so a step costs only the framework around it.
    pub noop_model: bool,
}

/// Parameter randomisation of the robust variants: vehicle inertia ±20 %, backlash gap ×[0.5, 1.5],
/// shaft stiffness ±20 %, shaft damping ±30 %, clutch main stiffness ±20 %.
/// Sorted by name: the order in which the factors are drawn.
pub const ROBUST_RANDOMIZE: [(&str, f64, f64); 5] =
    [("Cs", 0.7, 1.3), ("Jeq", 0.8, 1.2), ("Ks", 0.8, 1.2), ("M2cl", 0.8, 1.2), ("alpha_bl", 0.5, 1.5)];
/// Torque delay of the robust variants [control periods].
pub const ROBUST_DELAY_STEPS: usize = 1;
/// Actuator lag of the robust variants [s].
pub const ROBUST_LAG_TAU: f64 = 0.05;

impl TaskConfig {
    /// The default configuration of `task`.
    pub fn default_for(task: TaskId) -> Self {
        let observe = Observe::Default;
        let noise = if task.robust {
            channels(task.family, observe).iter().map(|c| c.robust_noise).collect()
        } else {
            vec![0.0; channels(task.family, observe).len()]
        };
        Self {
            task,
            params: DrivelineParams::default(),
            randomize: if task.robust { ROBUST_RANDOMIZE.to_vec() } else { vec![] },
            noise,
            delay_steps: if task.robust { ROBUST_DELAY_STEPS } else { 0 },
            lag_tau: if task.robust { ROBUST_LAG_TAU } else { 0.0 },
            control_period: 0.01,
            episode_seconds: match task.family {
                Family::TipIn => 5.0,
                Family::SpeedTracking => 30.0,
            },
            reward_weights: RewardWeights::default_for(task),
            observe,
            autoreset_mode: AutoresetMode::NextStep,
            substep: 1e-3,
            compensator: false,
            omega_b: crate::compensator::DEFAULT_OMEGA_B,
            scenario: None,
            noop_model: false,
        }
    }

    /// The default configuration of `task` with the options of the JSON object `options`
    /// applied (`null` or `{}` for none). Fails on the first unknown or invalid option.
    pub fn from_json(task: &str, options: &Value) -> Result<Self, ConfigError> {
        let mut cfg = Self::default_for(TaskId::parse(task)?);
        let empty = Map::new();
        let map = match options {
            Value::Null => &empty,
            Value::Object(m) => m,
            _ => return Err(invalid("config", "must be an object of options")),
        };
        for key in map.keys() {
            if !OPTION_NAMES.contains(&key.as_str()) {
                return Err(ConfigError::UnknownOption(key.clone()));
            }
        }
        // `observe` first: it decides the channels that `noise` refers to.
        if let Some(v) = map.get("observe").filter(|v| !v.is_null()) {
            cfg.observe = match v.as_str() {
                Some("default") => Observe::Default,
                Some("full") => Observe::Full,
                _ => return Err(invalid("observe", format!("must be \"default\" or \"full\", got {v}"))),
            };
            let n = channels(cfg.task.family, cfg.observe).len();
            cfg.noise.resize(n, 0.0);
        }
        for (key, v) in map {
            if v.is_null() || key == "observe" {
                continue;
            }
            cfg.apply(key, v)?;
        }
        cfg.validate()?;
        Ok(cfg)
    }

    fn apply(&mut self, key: &str, v: &Value) -> Result<(), ConfigError> {
        let num = |v: &Value| -> Result<f64, ConfigError> {
            let x = v.as_f64().ok_or_else(|| invalid(key, format!("must be a number, got {v}")))?;
            if x.is_finite() { Ok(x) } else { Err(invalid(key, "must be finite")) }
        };
        match key {
            "params" => {
                let m = v.as_object().ok_or_else(|| invalid(key, "must be an object of NAME: value"))?;
                let mut p = self.params;
                for (name, val) in m {
                    let x = val
                        .as_f64()
                        .ok_or_else(|| invalid(key, format!("parameter {name}: `{val}` is not a number")))?;
                    p.set(name, x)?;
                }
                self.params = p;
            }
            "randomize" => {
                let m = v.as_object().ok_or_else(|| invalid(key, "must be an object of NAME: [low, high] factors"))?;
                let mut out = Vec::new();
                for (name, range) in m {
                    let spec = params::spec(name).map_err(|_| invalid(key, format!("unknown parameter `{name}`")))?;
                    let pair =
                        range.as_array().filter(|a| a.len() == 2).and_then(|a| Some((a[0].as_f64()?, a[1].as_f64()?)));
                    let (lo, hi) =
                        pair.ok_or_else(|| invalid(key, format!("{name}: expected [low, high], got {range}")))?;
                    if !(lo.is_finite() && hi.is_finite() && lo > 0.0 && lo <= hi) {
                        return Err(invalid(
                            key,
                            format!("{name}: factors must be finite with 0 < low <= high, got [{lo}, {hi}]"),
                        ));
                    }
                    out.push((spec.name, lo, hi));
                }
                // Factors are drawn in name order, whatever order the caller listed them in.
                out.sort_by(|a, b| a.0.cmp(b.0));
                self.randomize = out;
            }
            "noise" => {
                let chans = channels(self.task.family, self.observe);
                if let Some(m) = v.as_object() {
                    let mut noise = vec![0.0; chans.len()];
                    for (name, std) in m {
                        let i = chans
                            .iter()
                            .position(|c| c.name == name)
                            .ok_or_else(|| invalid(key, format!("unknown observation channel `{name}`")))?;
                        let s = std.as_f64().filter(|s| s.is_finite() && *s >= 0.0);
                        noise[i] =
                            s.ok_or_else(|| invalid(key, format!("{name}: std must be a finite number >= 0")))?;
                    }
                    self.noise = noise;
                } else {
                    let scale = num(v)?;
                    if scale < 0.0 {
                        return Err(invalid(key, "scale must be >= 0"));
                    }
                    self.noise = chans.iter().map(|c| c.robust_noise * scale).collect();
                }
            }
            "delay_steps" => {
                let n = v
                    .as_u64()
                    .filter(|n| *n <= 100)
                    .ok_or_else(|| invalid(key, format!("must be an integer in 0..=100, got {v}")))?;
                self.delay_steps = n as usize;
            }
            "lag_tau" => self.lag_tau = num(v)?,
            "control_period" => self.control_period = num(v)?,
            "episode_seconds" => self.episode_seconds = num(v)?,
            "substep" => self.substep = num(v)?,
            "omega_b" => self.omega_b = num(v)?,
            "scenario" => self.scenario = Some(scenario_from_json(self.task.family, v)?),
            "compensator" => {
                self.compensator =
                    v.as_bool().ok_or_else(|| invalid(key, format!("must be true or false, got {v}")))?;
            }
            "noop_model" => {
                self.noop_model = v.as_bool().ok_or_else(|| invalid(key, format!("must be true or false, got {v}")))?;
            }
            "reward_weights" => {
                let m = v.as_object().ok_or_else(|| invalid(key, "must be an object with track, jerk, torque_rate"))?;
                for (name, w) in m {
                    let w = w
                        .as_f64()
                        .filter(|w| (0.0..=1e6).contains(w))
                        .ok_or_else(|| invalid(key, format!("{name}: weight must be a number in [0, 1e6]")))?;
                    match name.as_str() {
                        "track" => self.reward_weights.track = w,
                        "jerk" => self.reward_weights.jerk = w,
                        "torque_rate" => self.reward_weights.torque_rate = w,
                        _ => {
                            return Err(invalid(
                                key,
                                format!("unknown weight `{name}` (known: track, jerk, torque_rate)"),
                            ));
                        }
                    }
                }
            }
            "autoreset_mode" => {
                self.autoreset_mode = v.as_str().and_then(AutoresetMode::parse).ok_or_else(|| {
                    invalid(key, format!("must be \"next_step\", \"same_step\" or \"disabled\", got {v}"))
                })?;
            }
            _ => return Err(ConfigError::UnknownOption(key.to_owned())),
        }
        Ok(())
    }

    /// Checks the resolved options against each other.
    pub fn validate(&self) -> Result<(), ConfigError> {
        self.params.validate()?;
        if !(self.control_period >= 1e-4 && self.control_period <= 1.0) {
            return Err(invalid("control_period", format!("must be in [0.0001, 1] s, got {}", self.control_period)));
        }
        if !(self.episode_seconds >= self.control_period && self.episode_seconds <= 86_400.0) {
            return Err(invalid("episode_seconds", "must be at least one control period and at most 86400 s"));
        }
        if self.episode_steps() > u32::MAX as usize {
            return Err(invalid("episode_seconds", "too many control periods"));
        }
        if !(self.lag_tau >= 0.0 && self.lag_tau <= 10.0) {
            return Err(invalid("lag_tau", format!("must be in [0, 10] s, got {}", self.lag_tau)));
        }
        if !(self.substep >= 1e-5 && self.substep <= self.control_period) {
            return Err(invalid("substep", "must be in [1e-5 s, control_period]"));
        }
        if !(self.omega_b > 0.0 && self.omega_b <= 1e4) {
            return Err(invalid("omega_b", format!("must be in (0, 10000] rad/s, got {}", self.omega_b)));
        }
        for &(name, lo, hi) in &self.randomize {
            for f in [lo, hi] {
                let mut p = self.params;
                let v = p.get(name).unwrap_or(f64::NAN) * f;
                p.set(name, v).map_err(|e| invalid("randomize", format!("{name} × {f}: {e}")))?;
            }
        }
        Ok(())
    }

    /// Control periods per episode.
    pub fn episode_steps(&self) -> usize {
        (self.episode_seconds / self.control_period * (1.0 - 1e-12)).ceil() as usize
    }

    /// The resolved options as a JSON object in the form `from_json` reads.
    pub fn to_json(&self) -> Value {
        let chans = channels(self.task.family, self.observe);
        let params: Map<String, Value> = params::PARAM_SPECS
            .iter()
            .map(|s| (s.name.to_owned(), Value::from(self.params.get(s.name).unwrap_or(f64::NAN))))
            .collect();
        let randomize: Map<String, Value> =
            self.randomize.iter().map(|(n, lo, hi)| ((*n).to_owned(), serde_json::json!([lo, hi]))).collect();
        let noise: Map<String, Value> =
            chans.iter().zip(&self.noise).map(|(c, s)| (c.name.to_owned(), Value::from(*s))).collect();
        serde_json::json!({
            "params": params,
            "randomize": randomize,
            "noise": noise,
            "delay_steps": self.delay_steps,
            "lag_tau": self.lag_tau,
            "control_period": self.control_period,
            "episode_seconds": self.episode_seconds,
            "reward_weights": {
                "track": self.reward_weights.track,
                "jerk": self.reward_weights.jerk,
                "torque_rate": self.reward_weights.torque_rate,
            },
            "observe": match self.observe { Observe::Default => "default", Observe::Full => "full" },
            "autoreset_mode": self.autoreset_mode.name(),
            "substep": self.substep,
            "compensator": self.compensator,
            "omega_b": self.omega_b,
            "scenario": self.scenario.as_ref().map(scenario_to_json),
            "noop_model": self.noop_model,
        })
    }
}

/// `{"t0", "t1", "onset", "zeta", "omega_n"}` (TipIn) or `{"points": [[t, v], ...]}` (SpeedTracking).
fn scenario_from_json(family: Family, v: &Value) -> Result<Scenario, ConfigError> {
    let key = "scenario";
    let m = v.as_object().ok_or_else(|| invalid(key, "must be an object"))?;
    match family {
        Family::TipIn => {
            let get = |name: &str| -> Result<f64, ConfigError> {
                m.get(name).and_then(Value::as_f64).filter(|x| x.is_finite()).ok_or_else(|| {
                    invalid(
                        key,
                        format!(
                            "TipIn needs finite numbers t0, t1, onset, zeta, omega_n; `{name}` is missing or not one"
                        ),
                    )
                })
            };
            if let Some(k) = m.keys().find(|k| !["t0", "t1", "onset", "zeta", "omega_n"].contains(&k.as_str())) {
                return Err(invalid(key, format!("unknown field `{k}` (TipIn: t0, t1, onset, zeta, omega_n)")));
            }
            let s = TipInScenario {
                t0: get("t0")?,
                t1: get("t1")?,
                onset: get("onset")?,
                zeta: get("zeta")?,
                omega_n: get("omega_n")?,
            };
            s.check().map_err(|why| invalid(key, why))?;
            Ok(Scenario::TipIn(s))
        }
        Family::SpeedTracking => {
            if let Some(k) = m.keys().find(|k| k.as_str() != "points") {
                return Err(invalid(key, format!("unknown field `{k}` (SpeedTracking: points)")));
            }
            let rows = m
                .get("points")
                .and_then(Value::as_array)
                .ok_or_else(|| invalid(key, "SpeedTracking needs `points`: [[t, v], ...]"))?;
            let mut points = Vec::with_capacity(rows.len());
            for r in rows {
                let pair = r.as_array().filter(|a| a.len() == 2).and_then(|a| Some((a[0].as_f64()?, a[1].as_f64()?)));
                let (t, v) = pair
                    .filter(|(t, v)| t.is_finite() && v.is_finite())
                    .ok_or_else(|| invalid(key, format!("point {r}: expected [t, v] finite")))?;
                points.push((t, v));
            }
            let p = SpeedProfile { points };
            p.check().map_err(|why| invalid(key, why))?;
            Ok(Scenario::Speed(p))
        }
    }
}

fn scenario_to_json(s: &Scenario) -> Value {
    match s {
        Scenario::TipIn(t) => {
            serde_json::json!({"t0": t.t0, "t1": t.t1, "onset": t.onset, "zeta": t.zeta, "omega_n": t.omega_n})
        }
        Scenario::Speed(p) => serde_json::json!({"points": p.points.iter().map(|&(t, v)| [t, v]).collect::<Vec<_>>()}),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    #[test]
    fn defaults_and_round_trip() {
        for name in super::super::TASK_NAMES {
            let cfg = TaskConfig::from_json(name, &Value::Null).unwrap();
            let again = TaskConfig::from_json(name, &cfg.to_json()).unwrap();
            assert_eq!(cfg, again, "{name}");
        }
        let robust = TaskConfig::from_json("TipInRobust-v0", &json!({})).unwrap();
        assert_eq!(robust.delay_steps, 1);
        assert!(robust.noise[0] > 0.0);
        assert_eq!(TaskConfig::from_json("TipIn-v0", &json!({})).unwrap().episode_steps(), 500);
        assert_eq!(TaskConfig::from_json("SpeedTracking-v0", &json!({})).unwrap().episode_steps(), 3000);
    }

    #[test]
    fn options_apply() {
        let cfg = TaskConfig::from_json(
            "TipIn-v0",
            &json!({"params": {"Ks": 9000}, "randomize": {"Jeq": [0.9, 1.1]}, "noise": {"accel": 0.1},
                    "delay_steps": 2, "lag_tau": 0.03, "control_period": 0.02, "episode_seconds": 2,
                    "reward_weights": {"jerk": 0.5}, "observe": "full", "autoreset_mode": "SameStep",
                    "compensator": true, "omega_b": 25,
                    "scenario": {"t0": 10, "t1": 300, "onset": 0.5, "zeta": 0.7, "omega_n": 3}}),
        )
        .unwrap();
        assert_eq!(cfg.params.Ks, 9000.0);
        assert_eq!(cfg.randomize, vec![("Jeq", 0.9, 1.1)]);
        assert_eq!(cfg.noise.len(), 14);
        assert_eq!(cfg.noise[2], 0.1);
        assert_eq!(cfg.episode_steps(), 100);
        assert_eq!(cfg.reward_weights.jerk, 0.5);
        assert_eq!(cfg.autoreset_mode, AutoresetMode::SameStep);
        assert_eq!(cfg.observe, Observe::Full);
        assert!(cfg.compensator);
        assert_eq!(cfg.omega_b, 25.0);
        assert!(matches!(cfg.scenario, Some(Scenario::TipIn(s)) if s.t1 == 300.0));
        assert_eq!(TaskConfig::from_json("TipIn-v0", &cfg.to_json()).unwrap(), cfg);
        let sp = TaskConfig::from_json("SpeedTracking-v0", &json!({"scenario": {"points": [[0, 0], [2, 5]]}})).unwrap();
        assert_eq!(TaskConfig::from_json("SpeedTracking-v0", &sp.to_json()).unwrap(), sp);
    }

    #[test]
    fn bad_options_name_themselves() {
        let cases = [
            (json!({"colour": 1}), "colour"),
            (json!({"params": {"Ks": -1}}), "Ks"),
            (json!({"params": {"Kz": 1}}), "Kz"),
            (json!({"randomize": {"Jeq": [1.2, 0.8]}}), "randomize"),
            (json!({"randomize": {"Jeq": 3}}), "randomize"),
            (json!({"noise": {"nope": 1}}), "noise"),
            (json!({"noise": -1}), "noise"),
            (json!({"delay_steps": -1}), "delay_steps"),
            (json!({"delay_steps": 1.5}), "delay_steps"),
            (json!({"lag_tau": -0.1}), "lag_tau"),
            (json!({"control_period": 0}), "control_period"),
            (json!({"episode_seconds": 0.001}), "episode_seconds"),
            (json!({"reward_weights": {"track": -1}}), "reward_weights"),
            (json!({"reward_weights": {"speed": 1}}), "reward_weights"),
            (json!({"observe": "all"}), "observe"),
            (json!({"autoreset_mode": "sometimes"}), "autoreset_mode"),
            (json!({"substep": 1.0}), "substep"),
            (json!({"compensator": 1}), "compensator"),
            (json!({"omega_b": 0}), "omega_b"),
            (json!({"omega_b": "fast"}), "omega_b"),
            (json!({"scenario": {"t0": 1}}), "scenario"),
            (json!({"scenario": {"points": [[0, 0]]}}), "scenario"),
            (json!({"scenario": {"t0": 1, "t1": 2, "onset": -1, "zeta": 1, "omega_n": 1}}), "scenario"),
            (json!({"scenario": 3}), "scenario"),
            (json!([1, 2]), "config"),
        ];
        for (opts, want) in cases {
            let e = TaskConfig::from_json("TipIn-v0", &opts).unwrap_err().to_string();
            assert!(e.contains(want), "{opts}: {e}");
        }
        assert!(TaskConfig::from_json("Nope-v0", &Value::Null).is_err());
    }
}

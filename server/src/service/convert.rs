//! Conversions between the wire types (`proto`) and the library's: options become the same JSON
//! object the Python package sends, so one parser validates both.

use serde_json::{Map, Value, json};
use tonic::Status;

use crate::input::InputProfile;
use crate::proto as pb;
use crate::tasks::{AutoresetMode, ConfigError, Observe, TaskConfig, channels};

/// A proto `BatchConfig` as the JSON options `TaskConfig::from_json` reads. JSON has no NaN or
/// infinity (serde_json turns them into `null`, which reads as "the default"), so a non-finite
/// number is refused here, naming its field; so is an enum value this server does not know
/// (proto3 keeps unknown values, which would read as unspecified).
pub fn config_to_json(c: Option<&pb::BatchConfig>) -> Result<Value, Status> {
    let Some(c) = c else { return Ok(Value::Null) };
    let mut m = Map::new();
    if !c.params.is_empty() {
        m.insert("params".into(), nums("params", &c.params)?);
    }
    if let Some(r) = &c.randomize {
        let f: Result<Map<String, Value>, Status> = (r.factors.iter())
            .map(|(k, v)| {
                let at = |end: &str| format!("randomize.factors[{k:?}].{end}");
                Ok((k.clone(), json!([num(&at("low"), v.low)?, num(&at("high"), v.high)?])))
            })
            .collect();
        m.insert("randomize".into(), Value::Object(f?));
    }
    if let Some(n) = &c.noise {
        match &n.kind {
            Some(pb::noise::Kind::Scale(s)) => {
                m.insert("noise".into(), num("noise.scale", *s)?);
            }
            Some(pb::noise::Kind::Std(s)) => {
                m.insert("noise".into(), nums("noise.std", &s.std)?);
            }
            None => {}
        }
    }
    let opt = |name: &str, v: Option<f64>| v.map(|v| num(name, v)).transpose();
    let mut put = |k: &str, v: Option<Value>| {
        if let Some(v) = v {
            m.insert(k.into(), v);
        }
    };
    put("delay_steps", c.delay_steps.map(Value::from));
    put("lag_tau", opt("lag_tau", c.lag_tau)?);
    put("control_period", opt("control_period", c.control_period)?);
    put("episode_seconds", opt("episode_seconds", c.episode_seconds)?);
    put("substep", opt("substep", c.substep)?);
    put("compensator", c.compensator.map(Value::from));
    put("omega_b", opt("omega_b", c.omega_b)?);
    put("noop_model", c.noop_model.map(Value::from));
    let scenario = match c.scenario.as_ref().and_then(|s| s.kind.as_ref()) {
        Some(pb::scenario::Kind::TipIn(t)) => {
            let f = |name: &str, v: f64| num(&format!("scenario.tip_in.{name}"), v);
            Some(json!({
                "t0": f("t0", t.t0)?, "t1": f("t1", t.t1)?, "onset": f("onset", t.onset)?,
                "zeta": f("zeta", t.zeta)?, "omega_n": f("omega_n", t.omega_n)?,
            }))
        }
        Some(pb::scenario::Kind::Speed(p)) => {
            let points: Result<Vec<Value>, Status> = (p.points.iter().enumerate())
                .map(|(i, q)| {
                    let at = |end: &str| format!("scenario.speed.points[{i}].{end}");
                    Ok(json!([num(&at("t"), q.t)?, num(&at("v"), q.v)?]))
                })
                .collect();
            Some(json!({ "points": points? }))
        }
        None => None,
    };
    put("scenario", scenario);
    if let Some(w) = &c.reward_weights {
        let mut wm = Map::new();
        for (k, v) in [("track", w.track), ("jerk", w.jerk), ("torque_rate", w.torque_rate)] {
            if let Some(v) = v {
                wm.insert(k.into(), num(&format!("reward_weights.{k}"), v)?);
            }
        }
        put("reward_weights", Some(Value::Object(wm)));
    }
    let observe = match pb::Observe::try_from(c.observe) {
        Ok(pb::Observe::Full) => Some("full".into()),
        Ok(pb::Observe::Default) => Some("default".into()),
        Ok(pb::Observe::Unspecified) => None,
        Err(_) => return Err(unknown_enum("observe", c.observe)),
    };
    put("observe", observe);
    let autoreset = match pb::AutoresetMode::try_from(c.autoreset_mode) {
        Ok(pb::AutoresetMode::NextStep) => Some("next_step".into()),
        Ok(pb::AutoresetMode::SameStep) => Some("same_step".into()),
        Ok(pb::AutoresetMode::Disabled) => Some("disabled".into()),
        Ok(pb::AutoresetMode::Unspecified) => None,
        Err(_) => return Err(unknown_enum("autoreset_mode", c.autoreset_mode)),
    };
    put("autoreset_mode", autoreset);
    Ok(Value::Object(m))
}

/// A finite config number as JSON, or the error naming its field `config.{name}`.
fn num(name: &str, v: f64) -> Result<Value, Status> {
    if v.is_finite() {
        Ok(Value::from(v))
    } else {
        Err(Status::invalid_argument(format!("config.{name}: {v} is not a finite number")))
    }
}

/// A map of finite config numbers as a JSON object (see [`num`]), its fields `config.{name}[key]`.
fn nums(name: &str, values: &std::collections::HashMap<String, f64>) -> Result<Value, Status> {
    let checked: Result<Map<String, Value>, Status> =
        values.iter().map(|(k, &v)| Ok((k.clone(), num(&format!("{name}[{k:?}]"), v)?))).collect();
    Ok(Value::Object(checked?))
}

fn unknown_enum(name: &str, v: i32) -> Status {
    Status::invalid_argument(format!("config.{name}: unknown value {v}"))
}

/// The Python package's JSON options as a proto `BatchConfig`: the inverse of [`config_to_json`],
/// after the engine's own parser has validated them for `task` (so a remote batch's options are
/// refused with the in-process backend's messages, before a request is sent).
pub fn options_to_proto(task: &str, options: &Value) -> Result<pb::BatchConfig, ConfigError> {
    TaskConfig::from_json(task, options)?;
    let mut c = pb::BatchConfig::default();
    let Some(m) = options.as_object() else { return Ok(c) };
    let f = |v: &Value| v.as_f64().unwrap_or(f64::NAN);
    let floats = |v: &Value| -> std::collections::HashMap<String, f64> {
        v.as_object().into_iter().flatten().map(|(k, x)| (k.clone(), f(x))).collect()
    };
    for (key, v) in m.iter().filter(|(_, v)| !v.is_null()) {
        match key.as_str() {
            "params" => c.params = floats(v),
            "randomize" => {
                let pair = |r: &Value| pb::FactorRange { low: f(&r[0]), high: f(&r[1]) };
                let factors = v.as_object().into_iter().flatten().map(|(k, r)| (k.clone(), pair(r))).collect();
                c.randomize = Some(pb::Randomize { factors });
            }
            "noise" => {
                let kind = if v.is_object() {
                    pb::noise::Kind::Std(pb::NoiseStd { std: floats(v) })
                } else {
                    pb::noise::Kind::Scale(f(v))
                };
                c.noise = Some(pb::Noise { kind: Some(kind) });
            }
            "reward_weights" => {
                let w = |name: &str| v.get(name).map(f);
                c.reward_weights =
                    Some(pb::RewardWeights { track: w("track"), jerk: w("jerk"), torque_rate: w("torque_rate") });
            }
            "observe" => {
                let full = v.as_str() == Some("full");
                c.observe = if full { pb::Observe::Full } else { pb::Observe::Default } as i32;
            }
            "autoreset_mode" => {
                let mode = match v.as_str().and_then(AutoresetMode::parse) {
                    Some(AutoresetMode::SameStep) => pb::AutoresetMode::SameStep,
                    Some(AutoresetMode::Disabled) => pb::AutoresetMode::Disabled,
                    _ => pb::AutoresetMode::NextStep,
                };
                c.autoreset_mode = mode as i32;
            }
            "scenario" => {
                let kind = if let Some(points) = v.get("points").and_then(Value::as_array) {
                    let point = |p: &Value| pb::SpeedPoint { t: f(&p[0]), v: f(&p[1]) };
                    pb::scenario::Kind::Speed(pb::SpeedProfile { points: points.iter().map(point).collect() })
                } else {
                    let g = |name: &str| f(&v[name]);
                    pb::scenario::Kind::TipIn(pb::TipInScenario {
                        t0: g("t0"),
                        t1: g("t1"),
                        onset: g("onset"),
                        zeta: g("zeta"),
                        omega_n: g("omega_n"),
                    })
                };
                c.scenario = Some(pb::Scenario { kind: Some(kind) });
            }
            "delay_steps" => c.delay_steps = v.as_u64().map(|n| n as u32),
            "compensator" => c.compensator = v.as_bool(),
            "noop_model" => c.noop_model = v.as_bool(),
            "lag_tau" => c.lag_tau = Some(f(v)),
            "control_period" => c.control_period = Some(f(v)),
            "episode_seconds" => c.episode_seconds = Some(f(v)),
            "substep" => c.substep = Some(f(v)),
            "omega_b" => c.omega_b = Some(f(v)),
            // `from_json` refused every other name above.
            _ => return Err(ConfigError::UnknownOption(key.clone())),
        }
    }
    Ok(c)
}

/// [`options_to_proto`], encoded (what the Python package's grpcio client sends).
pub fn options_proto_bytes(task: &str, options: &Value) -> Result<Vec<u8>, ConfigError> {
    Ok(prost::Message::encode_to_vec(&options_to_proto(task, options)?))
}

/// A resolved configuration on the wire.
pub fn config_to_proto(cfg: &TaskConfig) -> pb::BatchConfig {
    let chans = channels(cfg.task.family, cfg.observe);
    pb::BatchConfig {
        params: crate::params::PARAM_SPECS
            .iter()
            .map(|s| (s.name.to_owned(), cfg.params.get(s.name).unwrap_or(f64::NAN)))
            .collect(),
        randomize: Some(pb::Randomize {
            factors: cfg
                .randomize
                .iter()
                .map(|(n, lo, hi)| ((*n).to_owned(), pb::FactorRange { low: *lo, high: *hi }))
                .collect(),
        }),
        noise: Some(pb::Noise {
            kind: Some(pb::noise::Kind::Std(pb::NoiseStd {
                std: chans.iter().zip(&cfg.noise).map(|(c, s)| (c.name.to_owned(), *s)).collect(),
            })),
        }),
        delay_steps: Some(cfg.delay_steps as u32),
        lag_tau: Some(cfg.lag_tau),
        control_period: Some(cfg.control_period),
        episode_seconds: Some(cfg.episode_seconds),
        reward_weights: Some(pb::RewardWeights {
            track: Some(cfg.reward_weights.track),
            jerk: Some(cfg.reward_weights.jerk),
            torque_rate: Some(cfg.reward_weights.torque_rate),
        }),
        observe: match cfg.observe {
            Observe::Default => pb::Observe::Default as i32,
            Observe::Full => pb::Observe::Full as i32,
        },
        autoreset_mode: match cfg.autoreset_mode {
            crate::tasks::AutoresetMode::NextStep => pb::AutoresetMode::NextStep as i32,
            crate::tasks::AutoresetMode::SameStep => pb::AutoresetMode::SameStep as i32,
            crate::tasks::AutoresetMode::Disabled => pb::AutoresetMode::Disabled as i32,
        },
        substep: Some(cfg.substep),
        compensator: Some(cfg.compensator),
        omega_b: Some(cfg.omega_b),
        noop_model: Some(cfg.noop_model),
        scenario: cfg.scenario.as_ref().map(|s| pb::Scenario {
            kind: Some(match s {
                crate::tasks::Scenario::TipIn(t) => pb::scenario::Kind::TipIn(pb::TipInScenario {
                    t0: t.t0,
                    t1: t.t1,
                    onset: t.onset,
                    zeta: t.zeta,
                    omega_n: t.omega_n,
                }),
                crate::tasks::Scenario::Speed(p) => pb::scenario::Kind::Speed(pb::SpeedProfile {
                    points: p.points.iter().map(|&(t, v)| pb::SpeedPoint { t, v }).collect(),
                }),
            }),
        }),
    }
}

/// The specification of a configured task on the wire.
pub fn spec_to_proto(cfg: &TaskConfig) -> pb::EnvSpec {
    let chans = channels(cfg.task.family, cfg.observe);
    let (lo, hi) = crate::tasks::TORQUE_LIMITS;
    pb::EnvSpec {
        task: cfg.task.name().to_owned(),
        observation: Some(pb::SpaceSpec {
            shape: vec![chans.len() as u32],
            dtype: "float32".into(),
            channels: chans
                .iter()
                .map(|c| pb::ChannelSpec {
                    name: c.name.into(),
                    unit: c.unit.into(),
                    low: c.low,
                    high: c.high,
                    doc: c.doc.into(),
                })
                .collect(),
        }),
        action: Some(pb::SpaceSpec {
            shape: vec![1],
            dtype: "float32".into(),
            channels: vec![pb::ChannelSpec {
                name: "torque_command".into(),
                unit: "-".into(),
                low: -1.0,
                high: 1.0,
                doc: crate::tasks::action_doc(),
            }],
        }),
        action_mapping: Some(pb::ActionMapping { torque_min: lo, torque_max: hi }),
        config: Some(config_to_proto(cfg)),
        info_fields: crate::tasks::INFO_FIELDS.iter().map(|f| f.0.into()).collect(),
        info_docs: crate::tasks::INFO_FIELDS.iter().map(|f| f.1.into()).collect(),
        episode_steps: cfg.episode_steps() as u32,
        control_period: cfg.control_period,
        tasks: crate::tasks::TASK_NAMES.iter().map(|t| (*t).into()).collect(),
        driver: cfg.task.driver().map(|d| pb::DriverModel {
            gain: d.gain,
            pedal: d.pedal.map(|p| pb::PedalDynamics { zeta: p.zeta, omega_n: p.omega_n }),
            preview: d.preview,
        }),
    }
}

/// The input profile of a Simulate request.
pub fn input_from_proto(input: Option<&pb::simulate_request::Input>) -> Result<InputProfile, Status> {
    let profile = match input {
        None => return Err(Status::invalid_argument("input: set `step` or `table`")),
        Some(pb::simulate_request::Input::Step(s)) => match (s.zeta, s.omega_n, s.ramp_seconds) {
            (Some(zeta), Some(omega_n), None) => {
                InputProfile::Filtered { from: s.from, to: s.to, onset: s.onset, zeta, omega_n }
            }
            (None, None, Some(duration)) => InputProfile::Ramp { from: s.from, to: s.to, onset: s.onset, duration },
            (None, None, None) => InputProfile::Step { from: s.from, to: s.to, onset: s.onset },
            _ => {
                return Err(Status::invalid_argument(
                    "step: give both zeta and omega_n (filter), or ramp_seconds, or neither",
                ));
            }
        },
        Some(pb::simulate_request::Input::Table(t)) => {
            if t.t.len() != t.te.len() {
                return Err(Status::invalid_argument(format!(
                    "table: t has {} values but te has {}",
                    t.t.len(),
                    t.te.len()
                )));
            }
            InputProfile::Table(t.t.iter().copied().zip(t.te.iter().copied()).collect())
        }
    };
    profile.validate().map_err(|e| Status::invalid_argument(e.to_string()))?;
    Ok(profile)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Every option, sent as the Python package sends it, reaches the server as the same
    /// configuration the in-process backend resolves; a bad one is refused with its message.
    #[test]
    fn options_survive_the_wire_and_bad_ones_are_refused_by_the_engine_parser() {
        let cases = [
            ("TipIn-v0", json!({})),
            ("TipIn-v0", json!(null)),
            (
                "TipIn-v0",
                json!({"params": {"Ks": 9000.0, "Jt": 1.5}, "noise": 0.5, "delay_steps": 2, "lag_tau": 0.03,
                       "control_period": 0.02, "episode_seconds": 1.5, "substep": 0.0005, "compensator": true,
                       "omega_b": 30.0, "noop_model": true, "observe": "full", "autoreset_mode": "same_step",
                       "reward_weights": {"jerk": 2.0, "torque_rate": 0.0},
                       "scenario": {"t0": 0.1, "t1": 0.4, "onset": 0.2, "zeta": 0.7, "omega_n": 20.0}}),
            ),
            (
                "TipInRobust-v0",
                json!({"randomize": {"Ks": [0.8, 1.2], "mv": [0.9, 1.0]}, "noise": {"accel": 0.1},
                       "autoreset_mode": "disabled", "observe": "default"}),
            ),
            ("SpeedTracking-v1", json!({"scenario": {"points": [[0.0, 5.0], [2.0, 8.0]]}, "delay_steps": 0})),
        ];
        for (task, opts) in cases {
            let wire = config_to_json(Some(&options_to_proto(task, &opts).unwrap())).unwrap();
            let (a, b) = (TaskConfig::from_json(task, &opts).unwrap(), TaskConfig::from_json(task, &wire).unwrap());
            assert_eq!(a.to_json(), b.to_json(), "{task} {opts}");
            assert!(
                !options_proto_bytes(task, &opts).unwrap().is_empty() || opts.as_object().is_none_or(|m| m.is_empty())
            );
        }
        for (task, bad) in [
            ("TipIn-v0", json!({"colour": 1})),
            ("TipIn-v0", json!({"lag_tau": "slow"})),
            ("TipIn-v0", json!({"reward_weights": {"speed": 1.0}})),
            ("TipIn-v0", json!({"scenario": {"t0": 0.1}})),
            ("TipIn-v0", json!({"delay_steps": 101})),
            ("Nope-v0", json!({})),
        ] {
            let want = TaskConfig::from_json(task, &bad).unwrap_err().to_string();
            assert_eq!(options_to_proto(task, &bad).unwrap_err().to_string(), want);
        }
    }
}

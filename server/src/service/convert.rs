//! Conversions between the wire types (`proto`) and the library's: options become the same JSON
//! object the Python package sends, so one parser validates both.

use serde_json::{Map, Value, json};
use tonic::Status;

use crate::input::InputProfile;
use crate::proto as pb;
use crate::tasks::{Observe, TaskConfig, channels};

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

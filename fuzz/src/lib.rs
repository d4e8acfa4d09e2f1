//! The fuzz targets' bodies, shared by the libFuzzer binaries (`fuzz_targets/`, run by
//! `make fuzz`) and the corpus replay test (`tests/corpus.rs`, part of `make test`).
//!
//! Each target panics (a finding) when the code under test panics, or when a call that succeeded
//! hands out a non-finite or out-of-space value, or when a call that failed changed the batch.
//!
//! | target             | input                                         | code under test |
//! |--------------------|-----------------------------------------------|-----------------|
//! | `request_decoding` | records `kind, len, protobuf bytes`           | prost decoding, option conversion, the service's handlers, the engine |
//! | `step_path`        | `arbitrary` task, options, size, operations   | configuration, reset, step, snapshots |
//! | `snapshot`         | edits of a real snapshot (resealed or not)    | snapshot decoding and validation, stepping a restored batch |
//! | `cli_inputs`       | a CSV torque table or a TOML parameter file   | `InputProfile::from_csv`, `DrivelineParams::apply_toml`, simulation |
//!
//! Costs are bounded by the harness, not by the code under test (the engine's own limits allow
//! calls of seconds): at most 64 instances per server, 4 per direct batch, 2000 integration
//! substeps per control period, 20 000 simulated samples.

use std::cell::RefCell;
use std::sync::Arc;
use std::time::Duration;

use arbitrary::{Arbitrary, Unstructured};
use driveline::batch::{BatchEnv, EnvError, StepBuffers, snapshot};
use driveline::input::InputProfile;
use driveline::params::{DrivelineParams, PARAM_SPECS};
use driveline::proto as pb;
use driveline::proto::driveline_env_server::DrivelineEnv;
use driveline::service::{DrivelineService, Registry};
use driveline::sim::{SimConfig, simulate};
use driveline::tasks::TASK_NAMES;
use prost::Message;
use serde_json::{Map, Value, json};

/// Largest number of integration substeps per control period the harness lets a batch have.
const MAX_SUBSTEPS: f64 = 2000.0;

fn assert_finite<T: Copy + Into<f64>>(what: &str, values: &[T]) {
    if let Some(v) = values.iter().map(|&v| v.into()).find(|v: &f64| !v.is_finite()) {
        panic!("{what}: non-finite value {v}");
    }
}

/// Checks every output of a successful step of `env`: finite, observations inside the space.
fn check_step(env: &BatchEnv, b: &StepBuffers) {
    check_obs(env, &b.obs);
    assert_finite("reward", &b.reward);
    assert_finite("info", &b.info);
    if !b.final_mask.is_empty() {
        check_obs(env, &b.final_obs);
    }
}

fn check_obs(env: &BatchEnv, obs: &[f32]) {
    assert_finite("observation", obs);
    let d = env.obs_dim();
    for (k, &v) in obs.iter().enumerate() {
        let c = &env.channels()[k % d];
        assert!(
            f64::from(v) >= c.low as f32 as f64 && f64::from(v) <= c.high as f32 as f64,
            "observation {} = {v} outside [{}, {}]",
            c.name,
            c.low,
            c.high
        );
    }
}

fn cheap_enough(control_period: f64, substep: f64) -> bool {
    control_period / substep <= MAX_SUBSTEPS
}

// ---------------------------------------------------------------------------------------------
// request_decoding

struct Service {
    rt: tokio::runtime::Runtime,
    svc: DrivelineService,
}

thread_local! {
    static SERVICE: RefCell<Option<Service>> = const { RefCell::new(None) };
}

fn check_step_response(r: &pb::StepResponse) {
    let obs = r.observations.as_ref().expect("observations");
    assert_finite("observation", &obs.data);
    assert_finite("reward", &r.rewards);
    assert_finite("info", &r.info.as_ref().expect("info").data);
    if let Some(f) = &r.final_observations {
        assert_finite("final observation", &f.data);
    }
    let n = r.rewards.len();
    assert_eq!(r.terminated.len(), n);
    assert_eq!(r.truncated.len(), n);
    assert_eq!(obs.data.len(), obs.shape.iter().map(|&s| s as usize).product::<usize>());
}

/// A sequence of records `kind: u8, len: u16 LE, bytes[len]`, each one request to a real
/// service (its own registry and physics pool, reused between inputs and emptied after each):
/// 0 CreateBatch, 1 Reset, 2 Step, 3 GetSpec, 4 Simulate, 5 CloseBatch, 6 ListBatches. Reset,
/// Step and Close with an empty `batch_id` go to the last batch created.
pub fn request_decoding(data: &[u8]) {
    SERVICE.with(|cell| {
        let mut cell = cell.borrow_mut();
        let s = cell.get_or_insert_with(|| Service {
            rt: tokio::runtime::Builder::new_current_thread().enable_all().build().expect("runtime"),
            svc: DrivelineService::new(Arc::new(
                Registry::new(64, Duration::from_secs(3600), 1).with_max_message_bytes(1 << 20),
            )),
        });
        let (rt, svc) = (&s.rt, &s.svc);
        let mut last = String::new();
        let mut rest = data;
        let mut calls = 0;
        while rest.len() >= 3 && calls < 32 {
            calls += 1;
            let kind = rest[0];
            let len = (u16::from_le_bytes([rest[1], rest[2]]) as usize).min(rest.len() - 3);
            let bytes = &rest[3..3 + len];
            rest = &rest[3 + len..];
            let target = |id: String| if id.is_empty() { last.clone() } else { id };
            match kind % 7 {
                0 => {
                    let Ok(req) = pb::CreateBatchRequest::decode(bytes) else { continue };
                    if let Ok(r) = rt.block_on(svc.create_batch(tonic::Request::new(req))) {
                        let r = r.into_inner();
                        let cfg = r.spec.as_ref().and_then(|s| s.config.as_ref()).expect("resolved config");
                        let id = r.batch_id;
                        if cheap_enough(cfg.control_period.unwrap_or(0.01), cfg.substep.unwrap_or(1e-3)) {
                            last = id;
                        } else {
                            let _ = svc.registry().close(&id);
                        }
                    }
                }
                1 => {
                    let Ok(mut req) = pb::ResetRequest::decode(bytes) else { continue };
                    req.batch_id = target(req.batch_id);
                    if let Ok(r) = rt.block_on(svc.reset(tonic::Request::new(req))) {
                        assert_finite("observation", &r.into_inner().observations.expect("observations").data);
                    }
                }
                2 => {
                    let Ok(mut req) = pb::StepRequest::decode(bytes) else { continue };
                    req.batch_id = target(req.batch_id);
                    if let Ok(r) = rt.block_on(svc.step(tonic::Request::new(req))) {
                        check_step_response(&r.into_inner());
                    }
                }
                3 => {
                    let Ok(req) = pb::GetSpecRequest::decode(bytes) else { continue };
                    let _ = rt.block_on(svc.get_spec(tonic::Request::new(req)));
                }
                4 => {
                    let Ok(req) = pb::SimulateRequest::decode(bytes) else { continue };
                    let (d, r) = (
                        if req.duration == 0.0 { 5.0 } else { req.duration },
                        if req.rate == 0.0 { 1000.0 } else { req.rate },
                    );
                    if !(d * r <= 20_000.0 && d <= 20.0) {
                        continue;
                    }
                    if let Ok(r) = rt.block_on(svc.simulate(tonic::Request::new(req))) {
                        assert_finite("simulated sample", &r.into_inner().data.expect("data").data);
                    }
                }
                5 => {
                    let Ok(mut req) = pb::CloseBatchRequest::decode(bytes) else { continue };
                    req.batch_id = target(req.batch_id);
                    let _ = rt.block_on(svc.close_batch(tonic::Request::new(req)));
                }
                _ => {
                    let r = rt.block_on(svc.list_batches(tonic::Request::new(pb::ListBatchesRequest {})));
                    assert!(r.expect("ListBatches never fails").into_inner().total_envs <= 64);
                }
            }
        }
        for e in svc.registry().list() {
            let _ = svc.registry().close(&e.id);
        }
    });
}

// ---------------------------------------------------------------------------------------------
// step_path

/// One option of a batch, with any value (most of them invalid).
#[derive(Arbitrary, Debug)]
enum Opt {
    Param(u8, f64),
    Randomize(u8, f64, f64),
    NoiseScale(f64),
    NoiseStd(u8, f64),
    DelaySteps(i16),
    LagTau(f64),
    ControlPeriod(f64),
    EpisodeSeconds(f64),
    Substep(f64),
    Compensator(bool),
    OmegaB(f64),
    Autoreset(u8),
    ObserveFull(bool),
    Weights(f64, f64, f64),
    TipIn(f64, f64, f64, f64, f64),
    Speed(Vec<(f64, f64)>),
    Unknown(String, i64),
}

#[derive(Arbitrary, Debug)]
enum Op {
    Step(Vec<f32>),
    StepAll(f32),
    Reset(Option<Vec<u64>>, Option<Vec<bool>>),
    SnapshotRoundTrip,
}

#[derive(Arbitrary, Debug)]
struct StepPath {
    task: u8,
    num_envs: u8,
    seed: u64,
    options: Vec<Opt>,
    ops: Vec<Op>,
}

fn options_json(opts: &[Opt]) -> Value {
    let mut m = Map::new();
    let param = |k: u8| PARAM_SPECS[k as usize % PARAM_SPECS.len()].name;
    let mut params = Map::new();
    let mut randomize = Map::new();
    let mut noise = Map::new();
    let channels = ["engine_speed", "wheel_speed", "accel", "jerk", "vehicle_speed", "nope"];
    for o in opts {
        match o {
            Opt::Param(k, v) => {
                params.insert(param(*k).into(), json!(v));
            }
            Opt::Randomize(k, lo, hi) => {
                randomize.insert(param(*k).into(), json!([lo, hi]));
            }
            Opt::NoiseScale(s) => {
                m.insert("noise".into(), json!(s));
            }
            Opt::NoiseStd(k, s) => {
                noise.insert(channels[*k as usize % channels.len()].into(), json!(s));
            }
            Opt::DelaySteps(k) => {
                m.insert("delay_steps".into(), json!(k));
            }
            Opt::LagTau(v) => {
                m.insert("lag_tau".into(), json!(v));
            }
            Opt::ControlPeriod(v) => {
                m.insert("control_period".into(), json!(v));
            }
            Opt::EpisodeSeconds(v) => {
                m.insert("episode_seconds".into(), json!(v));
            }
            Opt::Substep(v) => {
                m.insert("substep".into(), json!(v));
            }
            Opt::Compensator(b) => {
                m.insert("compensator".into(), json!(b));
            }
            Opt::OmegaB(v) => {
                m.insert("omega_b".into(), json!(v));
            }
            Opt::Autoreset(k) => {
                let modes = ["next_step", "same_step", "disabled", "sometimes"];
                m.insert("autoreset_mode".into(), json!(modes[*k as usize % modes.len()]));
            }
            Opt::ObserveFull(b) => {
                m.insert("observe".into(), json!(if *b { "full" } else { "default" }));
            }
            Opt::Weights(a, b, c) => {
                m.insert("reward_weights".into(), json!({"track": a, "jerk": b, "torque_rate": c}));
            }
            Opt::TipIn(t0, t1, onset, zeta, omega_n) => {
                m.insert(
                    "scenario".into(),
                    json!({"t0": t0, "t1": t1, "onset": onset, "zeta": zeta, "omega_n": omega_n}),
                );
            }
            Opt::Speed(points) => {
                let pts: Vec<Value> = points.iter().take(64).map(|(t, v)| json!([t, v])).collect();
                m.insert("scenario".into(), json!({ "points": pts }));
            }
            Opt::Unknown(k, v) => {
                m.insert(k.clone(), json!(v));
            }
        }
    }
    if !params.is_empty() {
        m.insert("params".into(), Value::Object(params));
    }
    if !randomize.is_empty() {
        m.insert("randomize".into(), Value::Object(randomize));
    }
    if !noise.is_empty() {
        m.insert("noise".into(), Value::Object(noise));
    }
    Value::Object(m)
}

/// An arbitrary task, options and size, then up to 48 operations: every success hands out
/// finite values inside the observation space; every failure leaves the batch as it was.
pub fn step_path(data: &[u8]) {
    let Ok(input) = StepPath::arbitrary(&mut Unstructured::new(data)) else { return };
    let task = TASK_NAMES[input.task as usize % TASK_NAMES.len()];
    let n = 1 + input.num_envs as usize % 4;
    let opts = options_json(&input.options);
    let mut env = match BatchEnv::new(task, n, Some(input.seed), &opts, Some(1)) {
        Ok(env) => env,
        Err(e) => {
            assert!(!e.to_string().is_empty());
            return;
        }
    };
    let cfg = env.config();
    if !cheap_enough(cfg.control_period, cfg.substep) || cfg.episode_steps() > 100_000 {
        return;
    }
    let mut b = StepBuffers::for_env(&env);
    for op in input.ops.iter().take(48) {
        let before = env.snapshot();
        let result = match op {
            Op::Step(a) => env.step(a, b.out()).map(|()| check_step(&env, &b)),
            Op::StepAll(a) => env.step(&vec![*a; n], b.out()).map(|()| check_step(&env, &b)),
            Op::Reset(seeds, mask) => {
                env.reset(seeds.as_deref(), mask.as_deref(), &mut b.obs).map(|()| check_obs(&env, &b.obs))
            }
            Op::SnapshotRoundTrip => {
                env.restore(&before).expect("a batch restores its own snapshot");
                assert_eq!(env.snapshot(), before, "restore ∘ snapshot is the identity");
                Ok(())
            }
        };
        if let Err(e) = result {
            assert!(!e.to_string().is_empty());
            assert_eq!(env.snapshot(), before, "a failed call ({e}) changed the batch");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// snapshot

thread_local! {
    /// Snapshots of a few live batches (every scenario kind, compensator, delay line).
    static BASES: Vec<(&'static str, Value, Vec<u8>)> = base_snapshots();
}

fn base_snapshots() -> Vec<(&'static str, Value, Vec<u8>)> {
    let cases = [
        ("TipInRobust-v0", json!({"compensator": true, "episode_seconds": 0.2})),
        ("SpeedTrackingRobust-v0", json!({"episode_seconds": 0.2, "autoreset_mode": "same_step"})),
        ("TipIn-v0", json!({"observe": "full"})),
    ];
    cases
        .into_iter()
        .map(|(task, opts)| {
            let mut env = BatchEnv::new(task, 2, Some(1), &opts, Some(1)).expect("base batch");
            let mut b = StepBuffers::for_env(&env);
            env.reset(None, None, &mut b.obs).expect("reset");
            for k in 0..7 {
                env.step(&[0.3 * k as f32 - 1.0, 0.5], b.out()).expect("step");
            }
            let snap = env.snapshot();
            (task, opts, snap)
        })
        .collect()
}

/// Byte 0 picks a base snapshot and a mode: raw bytes (mode 0), or edits `offset: u16 LE,
/// xor: u8` of the base snapshot, resealed (mode 1) or not (mode 2). A restore either fails and
/// leaves the batch as it was, or succeeds and the batch steps on with valid outputs.
pub fn snapshot(data: &[u8]) {
    let Some((&head, rest)) = data.split_first() else { return };
    BASES.with(|bases| {
        let (task, opts, base) = &bases[head as usize % bases.len()];
        let bytes = match (head / 3) % 3 {
            0 => rest.to_vec(),
            mode => {
                let mut s = base.clone();
                for e in rest.chunks_exact(3) {
                    let at = u16::from_le_bytes([e[0], e[1]]) as usize % s.len();
                    s[at] ^= e[2];
                }
                if mode == 1 {
                    snapshot::reseal(&mut s);
                }
                s
            }
        };
        let mut env = BatchEnv::new(task, 2, Some(2), opts, Some(1)).expect("batch");
        let mut b = StepBuffers::for_env(&env);
        env.reset(None, None, &mut b.obs).expect("reset");
        let before = env.snapshot();
        match env.restore(&bytes) {
            Err(EnvError::Snapshot(why)) => {
                assert!(!why.is_empty());
                assert_eq!(env.snapshot(), before, "a refused snapshot changed the batch");
            }
            Err(e) => panic!("restore failed with a non-snapshot error: {e}"),
            Ok(()) => {
                for k in 0..6 {
                    match env.step(&[0.2 * k as f32 - 0.5, -0.3], b.out()) {
                        Ok(()) => check_step(&env, &b),
                        Err(EnvError::NotReset | EnvError::NeedsReset(_)) => break,
                        Err(e) => panic!("step of a restored batch: {e}"),
                    }
                }
            }
        }
    });
}

// ---------------------------------------------------------------------------------------------
// cli_inputs

/// Byte 0 even: the rest is a `--input` CSV torque table, simulated for up to 2 s when it parses;
/// odd: a `--params` TOML file applied over the paper's table, then validated and simulated.
pub fn cli_inputs(data: &[u8]) {
    let Some((&head, rest)) = data.split_first() else { return };
    let Ok(text) = std::str::from_utf8(rest) else { return };
    let mut cfg = SimConfig { duration: 2.0, rate: 200.0, ..Default::default() };
    let input = if head % 2 == 0 {
        match InputProfile::from_csv(text, "fuzz.csv") {
            Ok(input) => input,
            Err(e) => {
                assert!(e.to_string().contains("fuzz.csv"), "CSV errors name the file: {e}");
                return;
            }
        }
    } else {
        let mut p = DrivelineParams::default();
        if let Err(e) = p.apply_toml(text) {
            assert!(!e.to_string().is_empty());
            assert_eq!(p, DrivelineParams::default(), "a failed TOML file changed the parameters");
            return;
        }
        p.validate().expect("apply_toml leaves valid parameters");
        cfg.params = p;
        InputProfile::Step { from: 0.0, to: 100.0, onset: 0.1 }
    };
    if let Ok(traj) = simulate(&cfg, &input) {
        for i in 0..traj.len() {
            assert_finite("simulated sample", traj.row(i));
        }
    }
}

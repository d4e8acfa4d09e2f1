//! Regression check of the batch engine: the trajectories of a fixed set of runs (every task,
//! with and without the compensator, random scenarios, feedback-like actions, autoreset) against
//! a golden record written by the engine before its optimisation (`tests/data/golden_batch.json`).
//! The optimised paths reorder floating-point work, so they agree to rounding, far inside the
//! core's accuracy bound (1e-3 of peak): observations within 1e-5 relative (they are f32), rewards
//! within 1e-7 relative. `DRIVELINE_WRITE_GOLDEN=1 cargo test --test regression` rewrites the
//! record (only when the physics or the task definition changes on purpose; keep the entries of
//! the runs that did not change, so that they stay the pre-optimisation record).

use driveline::batch::{BatchEnv, StepBuffers, torque_to_action};
use serde_json::{Value, json};

const N: usize = 12;
const STEPS: usize = 700;
const EVERY: usize = 35;

fn runs() -> Vec<(&'static str, Value)> {
    vec![
        ("TipIn-v0", json!({})),
        ("TipIn-v0", json!({"compensator": true})),
        ("TipInRobust-v0", json!({})),
        ("TipInRobust-v0", json!({"compensator": true})),
        ("SpeedTracking-v0", json!({})),
        ("SpeedTrackingRobust-v0", json!({})),
        ("SpeedTracking-v1", json!({})),
        ("SpeedTrackingRobust-v1", json!({"compensator": true})),
    ]
}

/// Samples of (obs, reward) every `EVERY` steps of one run.
fn record(task: &str, options: &Value) -> Value {
    let mut env = BatchEnv::new(task, N, Some(7), options, Some(2)).unwrap();
    let mut buf = StepBuffers::for_env(&env);
    env.reset(None, None, &mut buf.obs).unwrap();
    let d = env.obs_dim();
    let names: Vec<&str> = env.channels().iter().map(|c| c.name).collect();
    let demand = names.iter().position(|n| *n == "demand" || *n == "driver_torque").unwrap();
    let wheel = names.iter().position(|n| *n == "wheel_speed").unwrap();
    let engine = names.iter().position(|n| *n == "engine_speed").unwrap();
    let mut samples = Vec::new();
    let mut reward_sums = vec![0.0f64; N];
    for k in 0..STEPS {
        // Demand plus a damping-like correction on the engine/wheel speed difference and a
        // slow sweep, so the lash is crossed and the limits are hit.
        let actions: Vec<f32> = buf
            .obs
            .chunks(d)
            .enumerate()
            .map(|(i, row)| {
                let rel = f64::from(row[engine]) - 13.0 * f64::from(row[wheel]);
                let sweep = 60.0 * ((k as f64 * 0.013) + i as f64).sin();
                torque_to_action(f64::from(row[demand]) - 2.0 * rel + sweep)
            })
            .collect();
        env.step(&actions, buf.out()).unwrap();
        for (s, r) in reward_sums.iter_mut().zip(&buf.reward) {
            *s += r;
        }
        if k % EVERY == EVERY - 1 {
            samples.push(json!({"step": k, "obs": buf.obs, "reward": buf.reward}));
        }
    }
    json!({"task": task, "options": options, "samples": samples, "reward_sums": reward_sums})
}

fn close(a: f64, b: f64, rel: f64) -> bool {
    (a - b).abs() <= rel * (1.0 + b.abs())
}

#[test]
fn batch_trajectories_match_the_golden_record() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/golden_batch.json");
    let now: Vec<Value> = runs().iter().map(|(t, o)| record(t, o)).collect();
    if std::env::var_os("DRIVELINE_WRITE_GOLDEN").is_some() {
        std::fs::write(path, serde_json::to_string(&now).unwrap()).unwrap();
        return;
    }
    let golden: Vec<Value> = serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    assert_eq!(golden.len(), now.len());
    for (g, n) in golden.iter().zip(&now) {
        let what = format!("{} {}", g["task"], g["options"]);
        for (gs, ns) in g["samples"].as_array().unwrap().iter().zip(n["samples"].as_array().unwrap()) {
            for (key, rel) in [("obs", 1e-5), ("reward", 1e-7)] {
                for (j, (a, b)) in ns[key].as_array().unwrap().iter().zip(gs[key].as_array().unwrap()).enumerate() {
                    let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
                    assert!(close(a, b, rel), "{what}: step {} {key}[{j}] = {a}, golden {b}", gs["step"]);
                }
            }
        }
        for (a, b) in n["reward_sums"].as_array().unwrap().iter().zip(g["reward_sums"].as_array().unwrap()) {
            assert!(close(a.as_f64().unwrap(), b.as_f64().unwrap(), 1e-7), "{what}: reward sum {a} vs {b}");
        }
    }
}

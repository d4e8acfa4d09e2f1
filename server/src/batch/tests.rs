use super::*;
use crate::tasks::TASK_NAMES;
use serde_json::json;

type Bufs = StepBuffers;

/// Steps `env` into `b` (the tests' shorthand).
trait StepInto {
    fn step(&mut self, env: &mut BatchEnv, actions: &[f32]) -> Result<(), EnvError>;
}

impl StepInto for StepBuffers {
    fn step(&mut self, env: &mut BatchEnv, actions: &[f32]) -> Result<(), EnvError> {
        env.step(actions, self.out())
    }
}

fn pass_through_actions(env: &BatchEnv, obs: &[f32]) -> Vec<f32> {
    let d = env.obs_dim();
    let k = env.channels().iter().position(|c| c.name == "demand").unwrap();
    obs.chunks(d).map(|row| torque_to_action(f64::from(row[k]))).collect()
}

/// A run of `steps` pass-through steps; returns (obs, reward) history.
fn run(task: &str, n: usize, seed: u64, threads: usize, steps: usize, opts: Value) -> (Vec<f32>, Vec<f64>) {
    let mut env = BatchEnv::new(task, n, Some(seed), &opts, Some(threads)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let (mut obs_hist, mut rew_hist) = (b.obs.clone(), Vec::new());
    for _ in 0..steps {
        let a = pass_through_actions(&env, &b.obs);
        b.step(&mut env, &a).unwrap();
        obs_hist.extend_from_slice(&b.obs);
        rew_hist.extend_from_slice(&b.reward);
    }
    (obs_hist, rew_hist)
}

#[test]
fn identical_for_any_thread_count() {
    for task in ["TipIn-v0", "SpeedTrackingRobust-v0"] {
        let a = run(task, 600, 11, 1, 60, Value::Null);
        let b = run(task, 600, 11, 2, 60, Value::Null);
        let c = run(task, 600, 11, 3, 60, Value::Null);
        assert_eq!(a, b, "{task}");
        assert_eq!(a, c, "{task}");
    }
}

#[test]
fn rows_equal_single_instances_with_offset_seeds() {
    let n = 40;
    let (obs, rew) = run("TipInRobust-v0", n, 100, 2, 30, Value::Null);
    let d = 7;
    for i in [0, 17, 39] {
        let (o1, r1) = run("TipInRobust-v0", 1, 100 + i as u64, 1, 30, Value::Null);
        for s in 0..=30 {
            assert_eq!(&obs[(s * n + i) * d..(s * n + i + 1) * d], &o1[s * d..(s + 1) * d], "env {i} step {s}");
        }
        for s in 0..30 {
            assert_eq!(rew[s * n + i], r1[s]);
        }
    }
}

#[test]
fn seeds_decide_the_episode() {
    let a = run("TipIn-v0", 4, 5, 1, 10, Value::Null);
    let b = run("TipIn-v0", 4, 5, 1, 10, Value::Null);
    let c = run("TipIn-v0", 4, 6, 1, 10, Value::Null);
    assert_eq!(a, b);
    assert_ne!(a.0, c.0);
}

#[test]
fn observations_are_finite_and_in_bounds() {
    for task in crate::tasks::TASK_NAMES {
        let mut env = BatchEnv::new(task, 64, Some(1), &json!({"observe": "full"}), Some(2)).unwrap();
        let mut b = Bufs::for_env(&env);
        env.reset(None, None, &mut b.obs).unwrap();
        let mut rng = Rng::new(9);
        for _ in 0..700 {
            let a: Vec<f32> = (0..64).map(|_| rng.range(-1.2, 1.2) as f32).collect();
            b.step(&mut env, &a).unwrap();
            for row in b.obs.chunks(env.obs_dim()) {
                for (v, c) in row.iter().zip(env.channels()) {
                    assert!(v.is_finite() && f64::from(*v) >= c.low && f64::from(*v) <= c.high, "{task} {}", c.name);
                }
            }
            assert!(b.reward.iter().all(|r| r.is_finite() && *r <= 0.0));
            assert!(!b.terminated.iter().any(|t| *t));
        }
    }
}

#[test]
fn next_step_autoreset() {
    let mut env = BatchEnv::new("TipIn-v0", 3, Some(2), &json!({"episode_seconds": 0.05}), Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    for k in 0..5 {
        b.step(&mut env, &[0.0; 3]).unwrap();
        assert_eq!(b.truncated, vec![k == 4; 3]);
    }
    // The next step resets instead of stepping: reward 0, flags clear, a fresh episode.
    b.step(&mut env, &[0.0; 3]).unwrap();
    assert_eq!(b.reward, vec![0.0; 3]);
    assert_eq!(b.truncated, vec![false; 3]);
    assert!(env.inst.iter().all(|s| s.steps == 0 && !s.ended));
    b.step(&mut env, &[0.0; 3]).unwrap();
    assert!(env.inst.iter().all(|s| s.steps == 1));
}

#[test]
fn same_step_autoreset_returns_final_observations() {
    let mut env = BatchEnv::new(
        "TipIn-v0",
        2,
        Some(2),
        &json!({"episode_seconds": 0.03, "autoreset_mode": "same_step"}),
        Some(1),
    )
    .unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    b.step(&mut env, &[0.0; 2]).unwrap();
    b.step(&mut env, &[0.0; 2]).unwrap();
    let before = env.inst[0].clone();
    b.step(&mut env, &[0.0; 2]).unwrap();
    assert_eq!(b.truncated, vec![true; 2]);
    assert_eq!(b.final_mask, vec![true; 2]);
    assert!(b.reward.iter().all(|r| *r < 0.0));
    // Already reset: the returned observation is the new episode's first one.
    assert!(env.inst.iter().all(|s| s.steps == 0 && !s.ended));
    assert_ne!(&b.final_obs[..7], &b.obs[..7]);
    assert!(before.steps == 2);
}

#[test]
fn disabled_autoreset_requires_a_masked_reset() {
    let mut env =
        BatchEnv::new("TipIn-v0", 2, Some(2), &json!({"episode_seconds": 0.02, "autoreset_mode": "disabled"}), Some(1))
            .unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    b.step(&mut env, &[0.0; 2]).unwrap();
    b.step(&mut env, &[0.0; 2]).unwrap();
    assert_eq!(b.truncated, vec![true; 2]);
    let e = b.step(&mut env, &[0.0; 2]).unwrap_err();
    assert!(e.to_string().contains("reset"), "{e}");
    let kept = b.obs.clone();
    env.reset(None, Some(&[true, false]), &mut b.obs).unwrap();
    assert_eq!(&b.obs[7..], &kept[7..], "unmasked rows keep their observation");
    assert!(b.step(&mut env, &[0.0; 2]).is_err(), "env 1 still needs a reset");
    env.reset(None, Some(&[false, true]), &mut b.obs).unwrap();
    b.step(&mut env, &[0.0; 2]).unwrap();
}

#[test]
fn bad_input_is_an_error_and_changes_nothing() {
    let mut env = BatchEnv::new("TipIn-v0", 4, Some(3), &Value::Null, Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    assert_eq!(b.step(&mut env, &[0.0; 4]).unwrap_err(), EnvError::NotReset);
    env.reset(None, None, &mut b.obs).unwrap();
    let snapshot = (env.state.clone(), env.last_obs.clone());
    assert!(matches!(b.step(&mut env, &[0.0; 3]), Err(EnvError::Shape { what: "actions", .. })));
    assert!(matches!(b.step(&mut env, &[0.0, f32::NAN, 0.0, 0.0]), Err(EnvError::NonFiniteAction { index: 1, .. })));
    assert!(matches!(b.step(&mut env, &[0.0, 0.0, f32::INFINITY, 0.0]), Err(EnvError::NonFiniteAction { .. })));
    assert!(env.reset(Some(&[1, 2]), None, &mut b.obs).is_err());
    assert!(env.reset(None, Some(&[true]), &mut b.obs).is_err());
    assert_eq!((env.state.clone(), env.last_obs.clone()), snapshot);
    b.step(&mut env, &[0.0; 4]).unwrap();
    assert!(BatchEnv::new("TipIn-v0", 0, None, &Value::Null, None).is_err_and(|e| e == EnvError::NumEnvs(0)));
    let no_threads = BatchEnv::new("TipIn-v0", 4, None, &Value::Null, Some(0)).err().unwrap();
    assert_eq!(no_threads, EnvError::Threads(0));
    assert!(no_threads.to_string().contains("threads must be at least 1"));
    assert!(
        BatchEnv::new("TipIn-v0", 1, None, &json!({"lag_tau": "x"}), None)
            .err()
            .unwrap()
            .to_string()
            .contains("lag_tau")
    );
}

#[test]
fn out_of_range_actions_are_clipped() {
    let (a, _) = run("TipIn-v0", 2, 4, 1, 0, Value::Null);
    let mut env1 = BatchEnv::new("TipIn-v0", 2, Some(4), &Value::Null, Some(1)).unwrap();
    let mut env2 = BatchEnv::new("TipIn-v0", 2, Some(4), &Value::Null, Some(1)).unwrap();
    let (mut b1, mut b2) = (Bufs::for_env(&env1), Bufs::for_env(&env2));
    env1.reset(None, None, &mut b1.obs).unwrap();
    env2.reset(None, None, &mut b2.obs).unwrap();
    assert_eq!(b1.obs, a);
    b1.step(&mut env1, &[5.0, -7.0]).unwrap();
    b2.step(&mut env2, &[1.0, -1.0]).unwrap();
    assert_eq!(b1.obs, b2.obs);
    assert_eq!(action_to_torque(1.0), 400.0);
    assert_eq!(action_to_torque(-1.0), -100.0);
    assert_eq!(torque_to_action(150.0), 0.0);
}

#[test]
fn tip_in_starts_in_equilibrium_and_reference_matches_rigid() {
    let mut env = BatchEnv::new("TipIn-v0", 8, Some(8), &Value::Null, Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    for i in 0..8 {
        let Scenario::TipIn(s) = env.inst[i].scenario else { panic!() };
        let row = &b.obs[i * 7..(i + 1) * 7];
        // Steady state: no acceleration, reference 0, demand = T0, previous command = T0.
        assert!(row[2].abs() < 1e-6 && row[5].abs() < 1e-6, "{row:?}");
        assert!((f64::from(row[4]) - s.t0).abs() < 1e-3 && (f64::from(row[6]) - s.t0).abs() < 1e-3);
    }
}

/// Typical reward-term magnitudes of the pass-through controller; run with `--nocapture` to
/// see them (the README's table). Asserts the defaults keep both terms comparable.
#[test]
fn pass_through_terms_are_balanced() {
    for task in ["TipIn-v0", "SpeedTracking-v1", "SpeedTracking-v0"] {
        let n = 256;
        let mut env = BatchEnv::new(task, n, Some(0), &Value::Null, Some(2)).unwrap();
        let steps = env.config().episode_steps();
        let mut b = Bufs::for_env(&env);
        env.reset(None, None, &mut b.obs).unwrap();
        let mut sums = [0.0; 3];
        for _ in 0..steps {
            let a = pass_through_actions(&env, &b.obs);
            b.step(&mut env, &a).unwrap();
            for row in b.info.chunks(INFO_LEN) {
                for k in 0..3 {
                    sums[k] += row[4 + k];
                }
            }
        }
        let per_episode: Vec<f64> = sums.iter().map(|s| s / n as f64).collect();
        eprintln!(
            "{task}: per-episode reward terms track {:.2} jerk {:.2} torque_rate {:.3}",
            per_episode[0], per_episode[1], per_episode[2]
        );
        let ratio = per_episode[0] / per_episode[1];
        assert!((0.3..3.0).contains(&ratio), "{task}: track/jerk = {ratio}");
    }
}

/// The largest |acceleration| of each of `n` pass-through episodes of `task` (seeds `seed + i`).
fn pass_through_peak_accel(task: &str, n: usize, seed: u64, opts: Value) -> Vec<f64> {
    let mut env = BatchEnv::new(task, n, Some(seed), &opts, Some(2)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let accel = crate::tasks::info_index("accel").unwrap();
    let mut peak = vec![0.0f64; n];
    for _ in 0..env.config().episode_steps() {
        let a = pass_through_actions(&env, &b.obs);
        b.step(&mut env, &a).unwrap();
        for (p, row) in peak.iter_mut().zip(b.info.chunks(INFO_LEN)) {
            *p = p.max(row[accel].abs());
        }
        assert!(b.terminated.iter().all(|t| !t), "{task}: a pass-through episode diverged");
    }
    peak
}

/// Each of `n` pass-through episodes' reward (seeds `seed + i`).
fn pass_through_rewards(task: &str, n: usize, seed: u64, opts: Value) -> Vec<f64> {
    let mut env = BatchEnv::new(task, n, Some(seed), &opts, Some(2)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let mut sums = vec![0.0; n];
    for _ in 0..env.config().episode_steps() {
        let a = pass_through_actions(&env, &b.obs);
        b.step(&mut env, &a).unwrap();
        sums.iter_mut().zip(&b.reward).for_each(|(s, r)| *s += r);
    }
    sums
}

fn median(v: &[f64]) -> f64 {
    let mut v = v.to_vec();
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

#[test]
fn the_compensator_never_makes_a_robust_pass_through_episode_much_worse() {
    // The compensator inverts the nominal plant open loop; on the robust family it must not turn
    // an episode into one worse than 1.5× the same episode without it, nor the median worse
    // (held-out seeds: the benchmark uses 0..).
    for (task, seed) in [("TipInRobust-v0", 50_000), ("SpeedTrackingRobust-v1", 50_000)] {
        let off = pass_through_rewards(task, 256, seed, json!({}));
        let on = pass_through_rewards(task, 256, seed, json!({"compensator": true}));
        let worse: Vec<(usize, f64, f64)> = off
            .iter()
            .zip(&on)
            .enumerate()
            .filter(|(_, (a, b))| **b < 1.5 * **a)
            .map(|(i, (a, b))| (i, *a, *b))
            .collect();
        assert!(worse.is_empty(), "{task}: episodes (index, off, on) worse than 1.5× off: {worse:?}");
        assert!(median(&on) >= median(&off), "{task}: median {} with, {} without", median(&on), median(&off));
    }
}

#[test]
fn the_v1_driver_is_stable_over_the_robust_family() {
    // The v0 driver locks into a lash/shuffle limit cycle of 2–3 g for part of the robust family;
    // v1's driver (pedal dynamics, a gain chosen for margins over the family) must not, with or
    // without the compensator.
    for comp in [false, true] {
        let peak = pass_through_peak_accel("SpeedTrackingRobust-v1", 256, 10_000, json!({"compensator": comp}));
        let worst = peak.iter().copied().fold(0.0, f64::max);
        assert!(worst <= 8.0, "compensator={comp}: an episode reached |accel| = {worst:.2} m/s²");
    }
    // The v0 driver on the same plants, for contrast (so the test can tell the drivers apart).
    let peak = pass_through_peak_accel("SpeedTrackingRobust-v0", 256, 10_000, json!({}));
    assert!(peak.iter().filter(|&&a| a > 8.0).count() >= 20, "v0's driver should shake the low-Jeq plants");
}

#[test]
fn divergence_terminates_without_nan_observations() {
    let mut env = BatchEnv::new("TipIn-v0", 3, Some(1), &Value::Null, Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    b.step(&mut env, &[0.0; 3]).unwrap();
    let before = b.obs.clone();
    // Corrupt instance 1's plant state, as a numerical blow-up would.
    env.state[slot(1, idx::SHAFT_TWIST)] = f64::NAN;
    b.step(&mut env, &[0.0; 3]).unwrap();
    assert_eq!(b.terminated, vec![false, true, false]);
    assert_eq!(b.info[INFO_LEN + INFO_LEN - 1], 1.0, "diverged flag");
    assert_eq!(b.reward[1], 0.0);
    assert!(b.obs.iter().all(|v| v.is_finite()));
    assert_eq!(&b.obs[7..14], &before[7..14], "the last finite observation is returned");
    // Next-step autoreset starts a fresh, finite episode; the other instances never noticed.
    b.step(&mut env, &[0.0; 3]).unwrap();
    assert!(!b.terminated.iter().any(|t| *t));
    assert!(env.state.iter().all(|v| v.is_finite()));
}

#[test]
fn compensated_batch_equals_the_compensated_simulation() {
    use crate::input::InputProfile;
    use crate::sim::{SimConfig, simulate};
    let mut env = BatchEnv::new("TipIn-v0", 3, Some(5), &json!({"compensator": true}), Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let x0 = env.state_of(1).unwrap();
    let actions: Vec<f32> = (0..150)
        .map(|k| {
            if k < 40 {
                -0.3
            } else if k < 100 {
                0.6
            } else {
                -0.7
            }
        })
        .collect();
    let mut states = Vec::new();
    for &a in &actions {
        b.step(&mut env, &[a; 3]).unwrap();
        states.push(env.state_of(1).unwrap());
    }
    let rows: Vec<(f64, f64)> =
        actions.iter().enumerate().map(|(k, &a)| (k as f64 * 0.01, action_to_torque(a))).collect();
    let cfg = SimConfig {
        duration: 1.5,
        rate: 100.0,
        initial: Some(x0),
        compensator: Some(crate::compensator::CompensatorConfig::default()),
        ..Default::default()
    };
    let tr = simulate(&cfg, &InputProfile::Table(rows)).unwrap();
    let cols = [
        "clutch_twist",
        "backlash_twist",
        "shaft_twist",
        "engine_speed",
        "transmission_speed",
        "coupling_speed",
        "wheel_speed",
    ];
    for (var, name) in cols.iter().enumerate() {
        let c = tr.column(name).unwrap();
        for (k, x) in states.iter().enumerate() {
            let (got, want) = (x[var], c[k + 1]);
            assert!((got - want).abs() <= 1e-9 * want.abs().max(1e-3), "{name} step {k}: {got} vs {want}");
        }
    }
    // And the compensator changes the response (the command crosses the backlash gap twice).
    let mut off = BatchEnv::new("TipIn-v0", 3, Some(5), &Value::Null, Some(1)).unwrap();
    let mut b2 = Bufs::for_env(&off);
    off.reset(None, None, &mut b2.obs).unwrap();
    for &a in &actions {
        b2.step(&mut off, &[a; 3]).unwrap();
    }
    assert_ne!(off.state_of(1), env.state_of(1));
}

#[test]
fn compensated_batches_are_deterministic_for_any_thread_count() {
    for task in ["TipIn-v0", "TipInRobust-v0", "SpeedTracking-v0"] {
        let opts = json!({"compensator": true, "omega_b": 35.0});
        let a = run(task, 300, 3, 1, 80, opts.clone());
        let b = run(task, 300, 3, 2, 80, opts);
        assert_eq!(a, b, "{task}");
        assert!(a.0.iter().all(|v| v.is_finite()) && a.1.iter().all(|v| v.is_finite()), "{task}");
    }
}

#[test]
fn a_fixed_scenario_replaces_the_random_one() {
    let opts = json!({"scenario": {"t0": 20.0, "t1": 250.0, "onset": 0.3, "zeta": 0.8, "omega_n": 3.0}});
    let mut env = BatchEnv::new("TipIn-v0", 5, Some(9), &opts, Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let k = env.channels().iter().position(|c| c.name == "demand").unwrap();
    for _ in 0..60 {
        let a = pass_through_actions(&env, &b.obs);
        b.step(&mut env, &a).unwrap();
        let d: Vec<f32> = b.obs.chunks(env.obs_dim()).map(|r| r[k]).collect();
        assert!(d.iter().all(|v| *v == d[0]), "every instance has the same demand: {d:?}");
    }
    // After 0.6 s the pedal has moved from 20 N·m towards 250 N·m.
    assert!(b.obs[k] > 40.0 && b.obs[k] < 250.0, "{}", b.obs[k]);
    let speed = json!({"scenario": {"points": [[0, 0], [1, 0], [3, 4]]}});
    let mut env = BatchEnv::new("SpeedTracking-v0", 2, Some(1), &speed, Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let k = env.channels().iter().position(|c| c.name == "speed_ref_1s").unwrap();
    assert_eq!(b.obs[k], 0.0);
    for _ in 0..150 {
        b.step(&mut env, &[0.0, 0.0]).unwrap();
    }
    // At t = 1.5 s the reference 1 s ahead (2.5 s) is 3 m/s.
    assert!((b.obs[k] - 3.0).abs() < 1e-5, "{}", b.obs[k]);
}

#[test]
fn noop_model_holds_the_state_and_still_times_out() {
    let opts = json!({"noop_model": true, "episode_seconds": 0.05});
    let mut env = BatchEnv::new("TipIn-v0", 20, Some(3), &opts, Some(2)).unwrap();
    assert!(env.config().noop_model);
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let (x0, obs0) = (env.state_of(7).unwrap(), b.obs.clone());
    for k in 1..=5 {
        b.step(&mut env, &[1.0; 20]).unwrap();
        assert_eq!(env.state_of(7).unwrap(), x0);
        assert_eq!(b.obs, obs0);
        assert!(b.reward.iter().all(|&r| r == 0.0));
        assert!(b.truncated.iter().all(|&t| t == (k == 5)), "step {k}");
    }
    assert!(BatchEnv::new("TipIn-v0", 2, None, &json!({"noop_model": 1}), None).is_err());
}

/// Feedback-like actions that differ per instance and step (pass-through plus a wobble).
fn wobble_actions(env: &BatchEnv, obs: &[f32], k: usize) -> Vec<f32> {
    let mut a = pass_through_actions(env, obs);
    for (i, v) in a.iter_mut().enumerate() {
        *v += 0.3 * ((k * 7 + i * 3) as f32 * 0.37).sin();
    }
    a
}

/// `steps` steps of wobble actions; every output of every step.
fn continue_run(env: &mut BatchEnv, obs: &[f32], from: usize, steps: usize) -> Vec<Bufs> {
    let mut b = Bufs::for_env(env);
    b.obs.copy_from_slice(obs);
    (from..from + steps)
        .map(|k| {
            let a = wobble_actions(env, &b.obs, k);
            b.step(env, &a).unwrap();
            b.clone()
        })
        .collect()
}

#[test]
fn a_restored_snapshot_continues_bit_exactly() {
    // Every task (randomised parameters, noise, delay and lag in the robust ones), with and
    // without the compensator, both autoreset modes that step through episode ends.
    for task in TASK_NAMES {
        for (comp, mode) in [(false, "next_step"), (true, "next_step"), (false, "same_step"), (true, "same_step")] {
            let opts = json!({"compensator": comp, "autoreset_mode": mode, "episode_seconds": 0.6});
            let mut a = BatchEnv::new(task, 21, Some(5), &opts, Some(2)).unwrap();
            let mut b = Bufs::for_env(&a);
            a.reset(None, None, &mut b.obs).unwrap();
            let first = continue_run(&mut a, &b.obs, 0, 45);
            let obs = first.last().unwrap().obs.clone();
            let snap = a.snapshot();
            let want = continue_run(&mut a, &obs, 45, 100);
            // Another seed and thread count: everything that matters comes from the snapshot.
            let mut other = BatchEnv::new(task, 21, Some(999), &opts, Some(1)).unwrap();
            other.restore(&snap).unwrap();
            assert_eq!(other.snapshot(), snap, "{task} {comp} {mode}: restore ∘ snapshot is the identity");
            let got = continue_run(&mut other, &obs, 45, 100);
            assert_eq!(got, want, "{task} compensator={comp} {mode}");
        }
    }
}

#[test]
fn a_snapshot_before_the_first_reset_restores_an_unstarted_batch() {
    let opts = json!({});
    let fresh = BatchEnv::new("TipIn-v0", 3, Some(1), &opts, Some(1)).unwrap();
    let mut env = BatchEnv::new("TipIn-v0", 3, Some(2), &opts, Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    env.restore(&fresh.snapshot()).unwrap();
    assert_eq!(b.step(&mut env, &[0.0; 3]).unwrap_err(), EnvError::NotReset);
    env.reset(None, None, &mut b.obs).unwrap();
    let mut c = Bufs::for_env(&env);
    let mut fresh = fresh;
    fresh.reset(None, None, &mut c.obs).unwrap();
    assert_eq!(b.obs, c.obs, "seeded as the snapshot's batch (seed 1), not its own (seed 2)");
}

#[test]
fn a_bad_snapshot_is_an_error_and_changes_nothing() {
    let opts = json!({"episode_seconds": 1.0});
    let mut src = BatchEnv::new("TipInRobust-v0", 4, Some(3), &opts, Some(1)).unwrap();
    let mut b = Bufs::for_env(&src);
    src.reset(None, None, &mut b.obs).unwrap();
    b.step(&mut src, &[0.1; 4]).unwrap();
    let good = src.snapshot();
    let mut env = BatchEnv::new("TipInRobust-v0", 4, Some(8), &opts, Some(1)).unwrap();
    env.reset(None, None, &mut b.obs).unwrap();
    let before = env.snapshot();
    let snapshot_error = |r: Result<(), EnvError>| match r {
        Err(EnvError::Snapshot(why)) => why,
        other => panic!("expected a snapshot error, got {other:?}"),
    };
    let other_task = BatchEnv::new("TipIn-v0", 4, Some(3), &opts, Some(1)).unwrap().snapshot();
    assert!(snapshot_error(env.restore(&other_task)).contains("another task or configuration"));
    let other_opts = BatchEnv::new("TipInRobust-v0", 4, Some(3), &json!({}), Some(1)).unwrap().snapshot();
    assert!(snapshot_error(env.restore(&other_opts)).contains("configuration"));
    let other_n = BatchEnv::new("TipInRobust-v0", 5, Some(3), &opts, Some(1)).unwrap().snapshot();
    assert!(snapshot_error(env.restore(&other_n)).contains("5 instances"));
    assert!(snapshot_error(env.restore(b"")).contains("truncated"));
    assert!(snapshot_error(env.restore(b"not a snapshot at all")).contains("not a driveline"));
    assert!(snapshot_error(env.restore(&good[..good.len() - 9])).contains("checksum"));
    let mut flipped = good.clone();
    flipped[good.len() / 2] ^= 4;
    assert!(snapshot_error(env.restore(&flipped)).contains("checksum"));
    // Well-sealed but malformed records: a NaN plant state, a bad flag, a bumped version.
    let mut nan = good.clone();
    let header = 8 + 4 + 4 + u32::from_le_bytes(good[12..16].try_into().unwrap()) as usize + 8 + 1;
    nan[header..header + 8].copy_from_slice(&f64::NAN.to_bits().to_le_bytes());
    snapshot::reseal(&mut nan);
    assert!(snapshot_error(env.restore(&nan)).contains("plant state is NaN"));
    let mut flag = good.clone();
    flag[header - 1] = 7;
    snapshot::reseal(&mut flag);
    assert!(snapshot_error(env.restore(&flag)).contains("flag 7"));
    let mut version = good.clone();
    version[8] = 9;
    snapshot::reseal(&mut version);
    assert!(snapshot_error(env.restore(&version)).contains("version 9"));
    let mut longer = good.clone();
    longer.splice(good.len() - 8..good.len() - 8, [0u8; 3]);
    snapshot::reseal(&mut longer);
    assert!(snapshot_error(env.restore(&longer)).contains("after the last instance"));
    // The last instance's TipIn pedal filter state, y, dy (f64), moving (u8), is followed by the
    // SpeedTracking driver's pedal, y, dy (f64), which closes the record.
    let pedal = good.len() - 8 - 16 - 17;
    let pedal_state = |y: f64, dy: f64, moving: u8| {
        let mut s = good.clone();
        s[pedal..pedal + 8].copy_from_slice(&y.to_bits().to_le_bytes());
        s[pedal + 8..pedal + 16].copy_from_slice(&dy.to_bits().to_le_bytes());
        s[pedal + 16] = moving;
        snapshot::reseal(&mut s);
        s
    };
    let mut moving = BatchEnv::new("TipInRobust-v0", 4, Some(3), &opts, Some(1)).unwrap();
    moving.restore(&pedal_state(-0.5, 3.0, 1)).expect("a moving pedal's state restores");
    assert!(snapshot_error(env.restore(&pedal_state(2.5, 0.0, 1))).contains("no step response"));
    assert!(snapshot_error(env.restore(&pedal_state(0.5, f64::INFINITY, 1))).contains("pedal rate is inf"));
    assert!(snapshot_error(env.restore(&pedal_state(0.25, 0.0, 0))).contains("no step response"));
    assert!(snapshot_error(env.restore(&pedal_state(0.0, 0.0, 2))).contains("pedal moving: flag 2"));
    let driver = |y: f64, dy: f64| {
        let mut s = good.clone();
        let at = good.len() - 8 - 16;
        s[at..at + 8].copy_from_slice(&y.to_bits().to_le_bytes());
        s[at + 8..at + 16].copy_from_slice(&dy.to_bits().to_le_bytes());
        snapshot::reseal(&mut s);
        s
    };
    assert!(snapshot_error(env.restore(&driver(500.0, 0.0))).contains("driver pedal 500"));
    assert!(snapshot_error(env.restore(&driver(0.0, f64::NAN))).contains("driver pedal rate is NaN"));
    assert_eq!(env.snapshot(), before, "failed restores leave the batch as it was");
    env.restore(&good).unwrap();
    assert_eq!(env.snapshot(), good);
}

#[test]
fn vector_path_gives_the_portable_bits() {
    // The AVX-512 and AVX2 builds of the step (chosen at run time) against the baseline x86-64
    // build, bit for bit, over every task with and without the compensator (lash crossings and autoresets
    // included). On a CPU without them the runs take the widest build it has.
    for task in TASK_NAMES {
        for opts in [json!({}), json!({"compensator": true, "lag_tau": 0.0})] {
            use std::sync::atomic::Ordering::Relaxed;
            let fast = run(task, 37, 5, 2, 120, opts.clone());
            crate::cpu::AVX2_AT_MOST.store(true, Relaxed);
            let avx2 = run(task, 37, 5, 2, 120, opts.clone());
            crate::cpu::AVX2_AT_MOST.store(false, Relaxed);
            crate::cpu::PORTABLE_ONLY.store(true, Relaxed);
            let portable = run(task, 37, 5, 2, 120, opts.clone());
            crate::cpu::PORTABLE_ONLY.store(false, Relaxed);
            let bits = |(o, r): &(Vec<f32>, Vec<f64>)| {
                (o.iter().map(|v| v.to_bits()).collect::<Vec<_>>(), r.iter().map(|v| v.to_bits()).collect::<Vec<_>>())
            };
            assert!(bits(&fast) == bits(&portable), "{task} {opts}: the vector path changed the results");
            assert!(bits(&avx2) == bits(&portable), "{task} {opts}: the AVX2 path changed the results");
        }
    }
}

#[test]
fn step_writes_every_output_element() {
    // Front ends may hand the step buffers that still hold an earlier step's values (the Python
    // extension recycles its arrays): every element of obs, reward, flags and info must be
    // written by every step, whatever the path (physics, no-op model, autoreset, divergence).
    let cases = [
        ("TipIn-v0", json!({"episode_seconds": 0.05})),
        ("TipInRobust-v0", json!({"episode_seconds": 0.05, "compensator": true})),
        ("SpeedTracking-v0", json!({"episode_seconds": 0.05})),
        ("TipIn-v0", json!({"episode_seconds": 0.05, "noop_model": true})),
        ("TipIn-v0", json!({"params": {"Ks": 1e9}})),
    ];
    for (task, opts) in cases {
        let mut env = BatchEnv::new(task, 40, Some(3), &opts, Some(2)).unwrap();
        let mut clean = StepBuffers::for_env(&env);
        env.reset(None, None, &mut clean.obs).unwrap();
        let mut twin = BatchEnv::new(task, 40, Some(3), &opts, Some(2)).unwrap();
        twin.reset(None, None, &mut clean.obs.clone()).unwrap();
        let mut rng = crate::rng::Rng::new(4);
        for _ in 0..12 {
            let a: Vec<f32> = (0..40).map(|_| rng.range(-1.0, 1.0) as f32).collect();
            let mut fresh = StepBuffers::for_env(&env);
            env.step(&a, fresh.out()).unwrap();
            let mut stale = StepBuffers::for_env(&twin);
            stale.obs.fill(f32::NAN);
            stale.reward.fill(f64::NAN);
            stale.terminated.fill(true);
            stale.truncated.fill(true);
            stale.info.fill(f64::NAN);
            twin.step(&a, stale.out()).unwrap();
            let bits = |b: &StepBuffers| {
                let f = b.obs.iter().map(|v| u64::from(v.to_bits()));
                let g = b.reward.iter().chain(&b.info).map(|v| v.to_bits());
                let flags = b.terminated.iter().chain(&b.truncated).map(|&v| u64::from(v));
                f.chain(g).chain(flags).collect::<Vec<_>>()
            };
            assert_eq!(bits(&fresh), bits(&stale), "{task} {opts}: an output element was left unwritten");
        }
    }
}

#[test]
fn home_ranges_cover_the_blocks_with_a_large_first_job_and_single_blocks_last() {
    for (blocks, threads) in [(8, 2), (64, 2), (256, 2), (65_536, 2), (100, 3), (1, 2), (3, 4)] {
        let (sizes, homes) = super::home_jobs(blocks, threads);
        assert_eq!(sizes.iter().sum::<usize>(), blocks);
        assert_eq!(homes.len(), threads.min(blocks), "one range a thread (no empty ones)");
        // The ranges tile the jobs in order.
        assert_eq!(homes.first().unwrap().start, 0);
        assert_eq!(homes.last().unwrap().end, sizes.len());
        assert!(homes.windows(2).all(|w| w[0].end == w[1].start), "{homes:?}");
        let mut owns = Vec::new();
        for home in &homes {
            let range = &sizes[home.clone()];
            assert!(!range.is_empty(), "{homes:?}");
            owns.push(range.iter().sum::<usize>());
            assert!(range.windows(2).all(|w| w[0] >= w[1]), "{range:?}");
            assert!(4 * range[0] >= 3 * owns.last().unwrap(), "{range:?}");
            assert_eq!(*range.last().unwrap(), if range.len() > 1 { 1 } else { range[0] }, "{range:?}");
        }
        // Ranges of equal size but for one block.
        assert!(owns.iter().max().unwrap() - owns.iter().min().unwrap() <= 1, "{owns:?}");
        // A few dozen jobs at most: scheduling stays small against the work.
        assert!(sizes.len() <= threads * (2 + (blocks as f64).log2().ceil() as usize), "{sizes:?}");
    }
    assert_eq!(super::home_jobs(64, 2), (vec![24, 4, 2, 1, 1, 24, 4, 2, 1, 1], vec![0..5, 5..10]));
}

#[test]
fn claims_give_each_job_once_from_both_ends() {
    let claims = super::Claims::new(3, 9);
    assert_eq!(claims.take(true), Some(3));
    assert_eq!(claims.take(false), Some(8));
    assert_eq!(claims.take(false), Some(7));
    // Two threads taking from opposite ends at once: every job once, the owner's in order.
    let claims = super::Claims::new(0, 100_000);
    let (front, back) = std::thread::scope(|s| {
        let take = |front: bool| std::iter::from_fn(|| claims.take(front)).collect::<Vec<_>>();
        let f = s.spawn(move || take(true));
        let b = s.spawn(move || take(false));
        (f.join().unwrap(), b.join().unwrap())
    });
    assert!(front.windows(2).all(|w| w[0] < w[1]) && back.windows(2).all(|w| w[0] > w[1]));
    let mut all: Vec<usize> = front.into_iter().chain(back).collect();
    all.sort_unstable();
    assert_eq!(all, (0..100_000).collect::<Vec<_>>());
    assert_eq!(claims.take(true), None);
}

/// Every output of `steps` steps of random actions, as bits; `eager` forces the lanes' switch
/// tests to be eager or lazy on every step (`None`: chosen by the batch).
fn run_random(task: &str, n: usize, seed: u64, steps: usize, opts: &Value, eager: Option<bool>) -> Vec<u64> {
    let mut env = BatchEnv::new(task, n, Some(seed), opts, Some(2)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let mut rng = Rng::new(seed);
    let mut bits: Vec<u64> = b.obs.iter().map(|v| u64::from(v.to_bits())).collect();
    for step in 0..steps {
        if step == 50 {
            // Blow-ups, as a numerical failure would leave them: NaN, infinity, an overflow to come.
            env.state[slot(3, idx::SHAFT_TWIST)] = f64::NAN;
            env.state[slot(12, idx::WHEEL_SPEED)] = f64::INFINITY;
            env.state[slot(20, idx::ENGINE_SPEED)] = 1e305;
            // And in a compensator's memory (unused without it).
            env.inst[28].comp.twin[idx::WHEEL_SPEED] = f64::NAN;
        }
        let a: Vec<f32> = (0..n).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        if let Some(e) = eager {
            env.eager = e;
        }
        b.step(&mut env, &a).unwrap();
        bits.extend(b.obs.iter().map(|v| u64::from(v.to_bits())));
        bits.extend(b.reward.iter().chain(&b.info).map(|v| v.to_bits()));
        bits.extend(b.terminated.iter().chain(&b.truncated).map(|&f| u64::from(f)));
        bits.extend(b.final_obs.iter().map(|v| u64::from(v.to_bits())));
    }
    bits.extend((0..n).flat_map(|i| env.state_of(i).unwrap().iter().map(|v| v.to_bits()).collect::<Vec<_>>()));
    for inst in &env.inst {
        let c = &inst.comp;
        bits.extend(c.model.iter().chain(&c.twin).map(|v| v.to_bits()));
        bits.push(c.side as u64);
    }
    bits
}

#[test]
fn lanes_give_the_bits_of_single_instances() {
    // TipIn periods of the nominal plant run W instances at a time; each lane must get the bits it
    // gets stepped alone: random actions (lash crossings, the slow path of some lanes), a partial
    // last group, autoresets of some lanes mid-run in both modes, delay, no lag, noise, the linear
    // twin, a fixed scenario, the compensator (with and without lag).
    let cases = [
        ("TipIn-v0", json!({})),
        ("TipIn-v0", json!({"compensator": true})),
        ("TipIn-v0", json!({"compensator": true, "lag_tau": 0.0, "delay_steps": 1, "episode_seconds": 0.4})),
        ("TipIn-v0", json!({"episode_seconds": 0.3, "delay_steps": 2, "lag_tau": 0.0})),
        ("TipIn-v0", json!({"episode_seconds": 0.25, "autoreset_mode": "same_step", "noise": 1.0})),
        ("TipIn-v0", json!({"scenario": {"t0": 20.0, "t1": 250.0, "onset": 0.05, "zeta": 0.7, "omega_n": 15.0}})),
    ];
    for (task, opts) in cases {
        assert!(runs_in_lanes(&TaskConfig::from_json(task, &opts).unwrap()), "{opts}");
        let lanes = run_random(task, 37, 9, 150, &opts, None);
        crate::cpu::ONE_AT_A_TIME.store(true, std::sync::atomic::Ordering::Relaxed);
        let alone = run_random(task, 37, 9, 150, &opts, None);
        crate::cpu::ONE_AT_A_TIME.store(false, std::sync::atomic::Ordering::Relaxed);
        assert!(lanes == alone, "{task} {opts}: the lanes changed the results");
    }
}

#[test]
fn eager_and_lazy_switch_tests_give_the_same_bits() {
    // The hulls only send lanes the long way, which tests them again: forced either way on every
    // step, the lanes give the bits of the batch's own choice (and so of single instances).
    for opts in [json!({}), json!({"compensator": true})] {
        let chosen = run_random("TipIn-v0", 64, 3, 120, &opts, None);
        assert!(run_random("TipIn-v0", 64, 3, 120, &opts, Some(true)) == chosen, "{opts}: eager");
        assert!(run_random("TipIn-v0", 64, 3, 120, &opts, Some(false)) == chosen, "{opts}: lazy");
    }
}

#[test]
fn random_actions_make_the_switch_tests_eager_and_a_steady_one_lazy() {
    let mut env = BatchEnv::new("TipIn-v0", 256, Some(5), &json!({}), Some(1)).unwrap();
    let mut b = Bufs::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    assert!(!env.eager, "lazy before any step");
    let mut rng = Rng::new(5);
    for k in 0..10 {
        let a: Vec<f32> = (0..256).map(|_| rng.range(-1.0, 1.0) as f32).collect();
        b.step(&mut env, &a).unwrap();
        // (The first period starts in equilibrium.)
        assert!(env.eager || k == 0, "step {k}: random actions cross the lash and turn twist rates often");
    }
    for k in 0..20 {
        b.step(&mut env, &[0.3; 256]).unwrap();
        assert!(!env.eager || k < 5, "step {k}: a held command leaves the lanes quiet");
    }
}

#[test]
fn lanes_step_other_scenarios_one_at_a_time() {
    // A snapshot can hand a TipIn batch a speed profile: such lanes leave the group, no panic.
    let run = |alone: bool| {
        crate::cpu::ONE_AT_A_TIME.store(alone, std::sync::atomic::Ordering::Relaxed);
        let mut env = BatchEnv::new("TipIn-v0", 16, Some(2), &Value::Null, Some(1)).unwrap();
        let mut b = Bufs::for_env(&env);
        env.reset(None, None, &mut b.obs).unwrap();
        let mut rng = Rng::new(4);
        for i in [1, 5, 9] {
            env.inst[i].scenario = Scenario::Speed(SpeedProfile::sample(&mut rng, 4.0));
        }
        let mut bits = Vec::new();
        for _ in 0..20 {
            b.step(&mut env, &[0.3; 16]).unwrap();
            bits.extend(b.obs.iter().map(|v| v.to_bits()));
        }
        crate::cpu::ONE_AT_A_TIME.store(false, std::sync::atomic::Ordering::Relaxed);
        bits
    };
    assert!(run(false) == run(true));
}

#[test]
fn lane_groups_are_sorted_by_mode_and_skip_the_rest() {
    let mut keys = [None; WINDOW];
    let modes = [4, 1, 4, 8, 1, 4];
    for (k, m) in [(0, 0), (3, 1), (7, 2), (8, 3), (200, 4), (255, 5)] {
        keys[k] = Some(modes[m]);
    }
    let mut order = [u16::MAX; WINDOW];
    assert_eq!(by_key(&keys, &mut order), 6);
    // By mode, then by index; the unkeyed (ended, other scenarios) left out.
    assert_eq!(order[..6], [3, 200, 0, 7, 255, 8]);
    assert!(order[6..].iter().all(|&k| k == u16::MAX));
    assert_eq!(by_key(&[None; WINDOW], &mut order), 0);
}

/// One step's outputs of some rows: observations, rewards, terminated, truncated, info.
type Rows = (Vec<f32>, Vec<f64>, Vec<bool>, Vec<bool>, Vec<f64>);

/// The rows `rows` of one step's outputs.
fn rows_of(b: &Bufs, rows: &[usize], d: usize) -> Rows {
    let mut out: Rows = Default::default();
    for &i in rows {
        out.0.extend_from_slice(&b.obs[i * d..(i + 1) * d]);
        out.1.push(b.reward[i]);
        out.2.push(b.terminated[i]);
        out.3.push(b.truncated[i]);
        out.4.extend_from_slice(&b.info[i * INFO_LEN..(i + 1) * INFO_LEN]);
    }
    out
}

#[test]
fn a_forked_instance_continues_exactly_as_its_source() {
    // Every task, with and without the compensator, through episode ends (autoreset: the RNG,
    // the next scenario and its randomised plant come from the copied state), for thread counts
    // that split the batches differently; forked from another batch and within one.
    for task in TASK_NAMES {
        for comp in [false, true] {
            let opts = json!({"compensator": comp, "episode_seconds": 0.4});
            let mut src = BatchEnv::new(task, 37, Some(3), &opts, Some(2)).unwrap();
            let mut a = Bufs::for_env(&src);
            src.reset(None, None, &mut a.obs).unwrap();
            let warm = continue_run(&mut src, &a.obs, 0, 25);
            a = warm.last().unwrap().clone();
            let sources = [3, 3, 36, 0, 17, 3];
            let mut lanes = BatchEnv::new(task, 40, Some(99), &opts, Some(3)).unwrap();
            let mut b = Bufs::for_env(&lanes);
            lanes.reset(None, None, &mut b.obs).unwrap();
            let into = [0, 5, 39, 12, 13, 14];
            lanes.fork(Some(&src), &sources, &into).unwrap();
            // Within the source batch too: instance 17 into 30 and 31.
            src.fork(None, &[17], &[30, 31]).unwrap();
            let d = src.obs_dim();
            let mut b_obs = vec![0.0f32; lanes.num_envs() * d];
            for (&s, &j) in sources.iter().zip(&into) {
                b_obs[j * d..(j + 1) * d].copy_from_slice(&a.obs[s * d..(s + 1) * d]);
            }
            b.obs = b_obs;
            for k in 25..90 {
                let act = wobble_actions(&src, &a.obs, k);
                let mut act_b = vec![0.0f32; lanes.num_envs()];
                for (&s, &j) in sources.iter().zip(&into) {
                    act_b[j] = act[s];
                }
                let mut act_a = act.clone();
                act_a[30] = act[17];
                act_a[31] = act[17];
                a.step(&mut src, &act_a).unwrap();
                b.step(&mut lanes, &act_b).unwrap();
                assert_eq!(rows_of(&b, &into, d), rows_of(&a, &sources, d), "{task} comp={comp} step {k}");
                assert_eq!(rows_of(&a, &[30, 31], d), rows_of(&a, &[17, 17], d), "{task} comp={comp} step {k}");
            }
        }
    }
}

#[test]
fn a_bad_fork_is_an_error_and_changes_nothing() {
    let opts = json!({"episode_seconds": 1.0});
    let mut src = BatchEnv::new("TipInRobust-v0", 4, Some(1), &opts, Some(1)).unwrap();
    let mut env = BatchEnv::new("TipInRobust-v0", 6, Some(2), &opts, Some(1)).unwrap();
    let fork_error = |r: Result<(), EnvError>| match r {
        Err(EnvError::Fork(why)) => why,
        other => panic!("expected a fork error, got {other:?}"),
    };
    assert_eq!(env.fork(Some(&src), &[0], &[1]), Err(EnvError::NotReset), "the source is not reset");
    let mut b = Bufs::for_env(&src);
    src.reset(None, None, &mut b.obs).unwrap();
    assert_eq!(env.fork(Some(&src), &[0], &[1]), Err(EnvError::NotReset), "the target is not reset");
    let mut c = Bufs::for_env(&env);
    env.reset(None, None, &mut c.obs).unwrap();
    c.step(&mut env, &[0.2; 6]).unwrap();
    let before = env.snapshot();
    assert!(fork_error(env.fork(Some(&src), &[4], &[1])).contains("source index 4"));
    assert!(fork_error(env.fork(Some(&src), &[0], &[6])).contains("target index 6"));
    assert!(fork_error(env.fork(Some(&src), &[0, 1], &[1, 2, 3])).contains("2 sources for 3 targets"));
    let other = BatchEnv::new("TipInRobust-v0", 4, Some(1), &json!({}), Some(1)).unwrap();
    let mut other = other;
    let mut o = Bufs::for_env(&other);
    other.reset(None, None, &mut o.obs).unwrap();
    assert!(fork_error(env.fork(Some(&other), &[0], &[1])).contains("another task or configuration"));
    let tipin = BatchEnv::new("TipIn-v0", 4, Some(1), &opts, Some(1)).unwrap();
    let mut tipin = tipin;
    let mut t = Bufs::for_env(&tipin);
    tipin.reset(None, None, &mut t.obs).unwrap();
    assert!(fork_error(env.fork(Some(&tipin), &[0], &[1])).contains("TipIn-v0 into TipInRobust-v0"));
    assert_eq!(env.snapshot(), before, "failed forks leave the batch as it was");
    env.fork(Some(&src), &[], &[]).unwrap();
    assert_eq!(env.snapshot(), before, "an empty fork changes nothing");
}

//! Property tests of the physics (proptest, fixed seed so every run checks the same cases;
//! `PROPTEST_CASES` raises the count):
//! - with zero engine torque the stored plus kinetic energy never increases;
//! - mirrored torque inputs from rest give mirrored responses (every law is odd);
//! - the nonlinear model equals its linear twin while the twists stay inside first stages
//!   whose stiffnesses are the twin's;
//! - a batch instance's trajectory does not depend on the batch size or the thread count.

use driveline::batch::{BatchEnv, StepBuffers};
use driveline::integrator::{Integrator, PiecewiseExact};
use driveline::model::{Driveline, ModelKind, State, idx};
use driveline::params::DrivelineParams;
use proptest::prelude::*;
use proptest::test_runner::{Config, RngSeed};
use serde_json::json;

fn config(cases: u32) -> Config {
    let cases = std::env::var("PROPTEST_CASES").ok().and_then(|v| v.parse().ok()).unwrap_or(cases);
    Config { cases, rng_seed: RngSeed::Fixed(20_261_213), failure_persistence: None, ..Config::default() }
}

fn nonlinear() -> Driveline {
    Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap()
}

/// A state anywhere in the operating range: twists across every spring region, speeds up to
/// ~60 km/h in first gear with relative motion.
fn any_state() -> impl Strategy<Value = State> {
    (-0.05..0.05f64, -0.3..0.3f64, -0.05..0.05f64, 0.0..300.0f64, -20.0..20.0f64, -3.0..3.0f64, -3.0..3.0f64).prop_map(
        |(cl, bl, sh, we, dwt, dwc, dww)| {
            let ww = we / 13.873 / 1.2;
            let wc = ww + dwc * 0.1;
            let wt = 13.873 * (wc + dww * 0.1);
            State::from([cl, bl, sh, wt + dwt, wt, wc, ww])
        },
    )
}

/// Piecewise-constant torques, one per 10 ms period.
fn torques(n: usize) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(-100.0..400.0f64, n)
}

proptest! {
    #![proptest_config(config(48))]

    #[test]
    fn energy_never_increases_without_torque(x0 in any_state()) {
        let m = nonlinear();
        let integ = PiecewiseExact::new(m, 1e-3);
        let mut x = x0;
        let mut e = m.energy(&x);
        let e0 = e;
        for _ in 0..400 {
            integ.advance(&mut x, 1e-3, 0.0);
            let next = m.energy(&x);
            prop_assert!(next <= e + 1e-9 * e0 + 1e-12, "energy rose {e} -> {next} at {x:?}");
            e = next;
        }
    }

    #[test]
    fn mirrored_inputs_give_mirrored_responses(te in torques(60)) {
        let integ = PiecewiseExact::new(nonlinear(), 1e-3);
        let (mut a, mut b) = (State::zeros(), State::zeros());
        for &t in &te {
            integ.advance(&mut a, 0.01, t);
            integ.advance(&mut b, 0.01, -t);
            for i in 0..7 {
                prop_assert!((a[i] + b[i]).abs() <= 1e-9 * (1.0 + a[i].abs()), "var {i}: {} vs {}", a[i], b[i]);
            }
        }
    }

    #[test]
    fn nonlinear_equals_linear_twin_inside_matching_first_stages(te in torques(80)) {
        let mut p = DrivelineParams::default();
        // First stages as stiff as the twin's springs and wide enough for every input here.
        for (name, v) in [("M1cl", p.Kcl), ("M1bl", p.Kbl), ("alpha_cl", 3.0), ("alpha_bl", 3.0)] {
            p.set(name, v).unwrap();
        }
        let nl = PiecewiseExact::new(Driveline::new(p, ModelKind::Nonlinear).unwrap(), 1e-3);
        let lin = PiecewiseExact::new(Driveline::new(p, ModelKind::Linear).unwrap(), 1e-3);
        let (mut a, mut b) = (State::zeros(), State::zeros());
        for &t in &te {
            nl.advance(&mut a, 0.01, t);
            lin.advance(&mut b, 0.01, t);
            prop_assert!(a[idx::CLUTCH_TWIST].abs() < 3.0 && a[idx::BACKLASH_TWIST].abs() < 3.0);
            prop_assert!((a - b).norm() <= 1e-9 * (1.0 + b.norm()), "{a:?} vs {b:?}");
        }
    }
}

proptest! {
    #![proptest_config(config(12))]

    #[test]
    fn batch_results_do_not_depend_on_batch_size_or_threads(
        n in 1usize..70, threads in 1usize..4, seed in 0u64..1000, robust in any::<bool>(), comp in any::<bool>(),
    ) {
        let task = if robust { "TipInRobust-v0" } else { "SpeedTracking-v0" };
        let opts = json!({"compensator": comp && !robust});
        let run = |n: usize, threads: usize, seed: u64| {
            let mut env = BatchEnv::new(task, n, Some(seed), &opts, Some(threads)).unwrap();
            let mut b = StepBuffers::for_env(&env);
            env.reset(None, None, &mut b.obs).unwrap();
            let d = env.obs_dim();
            let mut rows = vec![b.obs[(n - 1) * d..].to_vec()];
            for k in 0..120 {
                let a: Vec<f32> = (0..n).map(|i| (((k * 7 + i * 3) % 11) as f32 / 5.0) - 1.0).collect();
                env.step(&a, b.out()).unwrap();
                rows.push(b.obs[(n - 1) * d..].to_vec());
                rows.push(vec![b.reward[n - 1] as f32]);
            }
            rows
        };
        // The last instance of an n-batch is seeded seed + n − 1: alone (n = 1, that seed), its
        // actions must match too, so compare against a batch whose last row gets the same ones.
        let big = run(n, threads, seed);
        let small = run_single(task, &opts, seed + n as u64 - 1, n - 1);
        prop_assert_eq!(big, small);
    }
}

/// The trajectory of one instance alone in its batch, driven with the actions row `row` of the
/// batch run above gets.
fn run_single(task: &str, opts: &serde_json::Value, seed: u64, row: usize) -> Vec<Vec<f32>> {
    let mut env = BatchEnv::new(task, 1, Some(seed), opts, Some(1)).unwrap();
    let mut b = StepBuffers::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    let mut rows = vec![b.obs.clone()];
    for k in 0..120 {
        let a = [(((k * 7 + row * 3) % 11) as f32 / 5.0) - 1.0];
        env.step(&a, b.out()).unwrap();
        rows.push(b.obs.clone());
        rows.push(vec![b.reward[0] as f32]);
    }
    rows
}

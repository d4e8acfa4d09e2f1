//! The batch engine: one `BatchEnv::step` of N TipIn-v0 instances (driver's demand as the action).
//!
//! `cargo bench -p driveline --bench batch` — criterion reports `thrpt` in env-steps/s
//! (one element = one instance advanced by one 10 ms control period).

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use driveline::batch::{BatchEnv, StepBuffers, torque_to_action};
use serde_json::json;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("batch_step");
    // One 10 ms substep a period samples the reward at 100 Hz, not the task's 1 kHz (and holds the
    // lagged torque over 10 ms): not a task, the bound of what cheaper quiet substeps could gain.
    let tasks = [
        ("TipIn-v0", json!({})),
        ("TipIn-v0+comp", json!({"compensator": true})),
        ("TipIn-v0 substep=10ms", json!({"substep": 0.01})),
    ];
    for (task, options) in tasks {
        for (n, threads) in [(1, 1), (1024, 1), (1024, 2), (4096, 1), (4096, 2)] {
            let mut env = BatchEnv::new("TipIn-v0", n, Some(0), &options, Some(threads)).unwrap();
            let mut buf = StepBuffers::for_env(&env);
            env.reset(None, None, &mut buf.obs).unwrap();
            let d = env.obs_dim();
            let k = env.channels().iter().position(|c| c.name == "demand").unwrap();
            let mut actions = vec![0.0f32; n];
            group.throughput(Throughput::Elements(n as u64));
            group.bench_function(BenchmarkId::new(format!("{task} threads={threads}"), n), |b| {
                b.iter(|| {
                    for (a, row) in actions.iter_mut().zip(buf.obs.chunks(d)) {
                        *a = torque_to_action(f64::from(row[k]));
                    }
                    env.step(&actions, buf.out()).unwrap();
                })
            });
            // Random actions in [-1, 1] every step (exploration): the lash is crossed often.
            let mut rng = driveline::rng::Rng::new(1);
            let random: Vec<f32> = (0..32 * n).map(|_| rng.range(-1.0, 1.0) as f32).collect();
            let mut step = 0;
            group.bench_function(BenchmarkId::new(format!("{task} random threads={threads}"), n), |b| {
                b.iter(|| {
                    let j = step % 32;
                    step += 1;
                    env.step(&random[j * n..(j + 1) * n], buf.out()).unwrap();
                })
            });
        }
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2)).sample_size(20);
    targets = bench
}
criterion_main!(benches);

//! One 10 ms control period of one driveline instance: the baseline for the batch engine.
//!
//! `cargo bench -p driveline --bench step` — criterion reports `thrpt` in env-steps/s
//! (one element = one control period).

use criterion::{Criterion, Throughput, criterion_group, criterion_main};
use driveline::cases::{lash_chatter, tip_out_tip_in};
use driveline::input::InputProfile;
use driveline::integrator::Scheme;
use driveline::model::{Driveline, ModelKind, State};
use driveline::params::DrivelineParams;
use std::hint::black_box;

const PERIOD: f64 = 0.01;

fn bench(c: &mut Criterion) {
    let mut group = c.benchmark_group("control_period");
    group.throughput(Throughput::Elements(1));
    let inputs = [
        ("tip-in 100", InputProfile::Step { from: 0.0, to: 100.0, onset: 0.0 }),
        ("tip-out/tip-in", tip_out_tip_in()),
        ("lash chatter", lash_chatter()),
    ];
    let schemes = [
        ("exact 1ms", Scheme::Exact { substep: 1e-3 }),
        ("exact 10ms", Scheme::Exact { substep: 1e-2 }),
        ("rk4 0.1ms", Scheme::Rk4 { substep: 1e-4 }),
    ];
    for (input_name, input) in &inputs {
        for (scheme_name, scheme) in schemes {
            let model = Driveline::new(DrivelineParams::default(), ModelKind::Nonlinear).unwrap();
            let integrator = scheme.build(model);
            // Step through the 5 s scenario period by period, restarting from rest at its end.
            let torques: Vec<f64> = (0..500).map(|k| input.value((k as f64 + 0.5) * PERIOD)).collect();
            let mut x = State::zeros();
            let mut k = 0;
            group.bench_function(format!("{scheme_name} / {input_name}"), |b| {
                b.iter(|| {
                    if k == torques.len() {
                        k = 0;
                        x = State::zeros();
                    }
                    integrator.advance(&mut x, PERIOD, black_box(torques[k]));
                    k += 1;
                })
            });
        }
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(std::time::Duration::from_millis(500))
        .measurement_time(std::time::Duration::from_secs(2)).sample_size(30);
    targets = bench
}
criterion_main!(benches);

//! The gRPC wire form of a step: encoding and decoding one 1024-instance `StepResponse` (TipIn-v0
//! outputs) with its tensors and per-instance values raw (`raw_tensors`, what both Python clients
//! ask for), against two baselines: every value in its own protobuf field (what a client that
//! knows only `data` gets), and raw tensors with the rewards and flags packed (the raw form
//! before `rewards_raw` and `flags_raw`).
//!
//! `cargo bench -p driveline --bench wire`

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use driveline::batch::{BatchEnv, INFO_LEN, StepBuffers};
use driveline::proto as pb;
use driveline::tensor::{step_outputs, step_response};
use prost::Message;
use prost::bytes::Bytes;
use serde_json::json;

fn bench(c: &mut Criterion) {
    let n = 1024;
    // A real step's outputs (same-step autoreset, so final observations are sent as well).
    let mut env = BatchEnv::new("TipIn-v0", n, Some(0), &json!({"autoreset_mode": "same_step"}), Some(1)).unwrap();
    let mut out = StepBuffers::for_env(&env);
    env.reset(None, None, &mut out.obs).unwrap();
    env.step(&vec![0.5; n], out.out()).unwrap();
    let d = env.obs_dim();
    let mut group = c.benchmark_group("step_response");
    group.throughput(Throughput::Elements(n as u64));
    // Raw tensors, packed rewards and flags.
    let tensors_raw = |o: StepBuffers| pb::StepResponse {
        rewards: o.reward.clone(),
        terminated: o.terminated.clone(),
        truncated: o.truncated.clone(),
        final_mask: o.final_mask.clone(),
        rewards_raw: Bytes::new(),
        flags_raw: Bytes::new(),
        ..step_response(o, n, d, INFO_LEN, true)
    };
    let forms: [(&str, &dyn Fn(StepBuffers) -> pb::StepResponse); 3] = [
        ("all packed (baseline)", &|o| step_response(o, n, d, INFO_LEN, false)),
        ("tensors raw (baseline)", &tensors_raw),
        ("raw", &|o| step_response(o, n, d, INFO_LEN, true)),
    ];
    for (form, make) in forms {
        let mut buf = Vec::with_capacity(1 << 20);
        group.bench_function(BenchmarkId::new("encode", form), |b| {
            b.iter_batched(
                || make(out.clone()),
                |r| {
                    buf.clear();
                    r.encode(&mut buf).unwrap();
                },
                criterion::BatchSize::SmallInput,
            )
        });
        let bytes = Bytes::from(make(out.clone()).encode_to_vec());
        group.bench_function(BenchmarkId::new("decode", form), |b| {
            b.iter(|| pb::StepResponse::decode(bytes.clone()).unwrap())
        });
        // The decoded message's values as the output vectors (what the native client hands NumPy).
        group.bench_function(BenchmarkId::new("decode and unpack", form), |b| {
            b.iter(|| step_outputs(pb::StepResponse::decode(bytes.clone()).unwrap(), n, d, INFO_LEN).unwrap())
        });
    }
    group.finish();
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(std::time::Duration::from_millis(300))
        .measurement_time(std::time::Duration::from_secs(1)).sample_size(30);
    targets = bench
}
criterion_main!(benches);

//! Replays every fuzz target's corpus (`fuzz/corpus/TARGET/*`: the seeds plus what `make fuzz`
//! found worth keeping) and a fixed-seed burst of random and mutated inputs, on the stable
//! toolchain, in the test command. `DRIVELINE_WRITE_CORPUS=1` rewrites the seed files.

use std::path::{Path, PathBuf};

use driveline::batch::{BatchEnv, StepBuffers};
use driveline::proto as pb;
use driveline::rng::Rng;
use prost::Message;
use serde_json::json;

type Target = fn(&[u8]);

const TARGETS: [(&str, Target); 4] = [
    ("request_decoding", driveline_fuzz::request_decoding),
    ("step_path", driveline_fuzz::step_path),
    ("snapshot", driveline_fuzz::snapshot),
    ("cli_inputs", driveline_fuzz::cli_inputs),
];

fn corpus_dir(target: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("corpus").join(target)
}

fn record(kind: u8, msg: &impl Message) -> Vec<u8> {
    let bytes = msg.encode_to_vec();
    let mut out = vec![kind];
    out.extend_from_slice(&(bytes.len() as u16).to_le_bytes());
    out.extend_from_slice(&bytes);
    out
}

fn step(actions: Vec<f32>) -> pb::StepRequest {
    pb::StepRequest {
        batch_id: String::new(),
        actions: Some(pb::Tensor { shape: vec![actions.len() as u32], data: actions, ..Default::default() }),
        ..Default::default()
    }
}

/// Valid sessions (create, reset, steps, spec, simulate, close) for `request_decoding`.
fn request_seeds() -> Vec<Vec<u8>> {
    let create = |task: &str, n: u32, config: pb::BatchConfig| pb::CreateBatchRequest {
        task: task.into(),
        num_envs: n,
        seed: Some(3),
        config: Some(config),
    };
    let robust = pb::BatchConfig {
        compensator: Some(true),
        episode_seconds: Some(0.05),
        autoreset_mode: pb::AutoresetMode::SameStep as i32,
        ..Default::default()
    };
    let speed = pb::BatchConfig { observe: pb::Observe::Full as i32, delay_steps: Some(2), ..Default::default() };
    let sessions = [
        create("TipIn-v0", 2, pb::BatchConfig::default()),
        create("TipInRobust-v0", 3, robust),
        create("SpeedTracking-v0", 1, speed),
    ];
    let mut out = Vec::new();
    for c in sessions {
        let n = c.num_envs as usize;
        let mut s = record(0, &c);
        s.extend(record(1, &pb::ResetRequest::default()));
        for k in 0..6 {
            s.extend(record(2, &step((0..n).map(|i| (k as f32 * 0.3 - 0.8) + 0.1 * i as f32).collect())));
        }
        s.extend(record(6, &pb::ListBatchesRequest {}));
        s.extend(record(5, &pb::CloseBatchRequest::default()));
        out.push(s);
    }
    let mut misc = record(3, &pb::GetSpecRequest { task: "SpeedTrackingRobust-v0".into(), config: None });
    misc.extend(record(
        4,
        &pb::SimulateRequest {
            input: Some(pb::simulate_request::Input::Step(pb::StepInput {
                from: 0.0,
                to: 200.0,
                onset: 0.1,
                zeta: Some(0.7),
                omega_n: Some(3.0),
                ramp_seconds: None,
            })),
            duration: 1.0,
            rate: 100.0,
            linear: false,
            params: [("Ks".to_owned(), 9000.0)].into(),
        },
    ));
    out.push(misc);
    out
}

/// Real snapshots and edits of them for `snapshot` (see its docs for the modes).
fn snapshot_seeds() -> Vec<Vec<u8>> {
    let mut env =
        BatchEnv::new("TipInRobust-v0", 2, Some(1), &json!({"compensator": true, "episode_seconds": 0.2}), Some(1))
            .unwrap();
    let mut b = StepBuffers::for_env(&env);
    env.reset(None, None, &mut b.obs).unwrap();
    env.step(&[0.2, -0.4], b.out()).unwrap();
    let mut raw = vec![0u8];
    raw.extend(env.snapshot());
    vec![raw, vec![3, 40, 0, 1, 200, 0, 0x80], vec![4, 10, 1, 0xff], vec![6, 100, 0, 2]]
}

fn cli_seeds() -> Vec<Vec<u8>> {
    let with = |head: u8, text: &str| [&[head][..], text.as_bytes()].concat();
    vec![
        with(0, "t,te\n0,0\n0.5,100\n1.0,-50\n"),
        with(0, "\u{feff}T, TE\n\n0.0, 20\n0.25, 400\n"),
        with(1, "Ks = 9000\nJeq = 120.5\nalpha_bl = 0.05\n"),
        with(1, "preset = \"abass2010\"\nCs = 100\n"),
    ]
}

fn random_bytes(rng: &mut Rng, max: usize) -> Vec<u8> {
    let len = (rng.next_u64() as usize) % max;
    (0..len).map(|_| rng.next_u64() as u8).collect()
}

fn seeds(target: &str) -> Vec<Vec<u8>> {
    match target {
        "request_decoding" => request_seeds(),
        "snapshot" => snapshot_seeds(),
        "cli_inputs" => cli_seeds(),
        // `arbitrary` reads any bytes: fixed random strings of a few lengths.
        _ => {
            let mut rng = Rng::new(11);
            [16, 64, 256, 1024].iter().map(|&m| random_bytes(&mut rng, m).into_iter().chain([7; 8]).collect()).collect()
        }
    }
}

#[test]
fn every_corpus_input_passes_its_target() {
    for (name, target) in TARGETS {
        let dir = corpus_dir(name);
        if std::env::var_os("DRIVELINE_WRITE_CORPUS").is_some() {
            std::fs::create_dir_all(&dir).unwrap();
            for (k, s) in seeds(name).iter().enumerate() {
                std::fs::write(dir.join(format!("seed-{k:02}")), s).unwrap();
            }
        }
        let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
            .unwrap_or_else(|e| panic!("{}: {e} (write the seeds with DRIVELINE_WRITE_CORPUS=1)", dir.display()))
            .map(|e| e.unwrap().path())
            .collect();
        files.sort();
        assert!(files.len() >= seeds(name).len(), "{name}: the corpus lost its seeds");
        for f in &files {
            let data = std::fs::read(f).unwrap();
            let r = std::panic::catch_unwind(|| target(&data));
            assert!(r.is_ok(), "{name}: {} fails", f.display());
        }
    }
}

/// A short fixed-seed burst per target: random inputs and byte-level mutations of the seeds.
#[test]
fn random_and_mutated_inputs_pass_every_target() {
    let mut rng = Rng::new(2026);
    for (name, target) in TARGETS {
        let seeds = seeds(name);
        for k in 0..300 {
            let data = if k % 2 == 0 {
                random_bytes(&mut rng, 512)
            } else {
                let mut s = seeds[k / 2 % seeds.len()].clone();
                for _ in 0..1 + rng.next_u64() % 8 {
                    if !s.is_empty() {
                        let at = rng.next_u64() as usize % s.len();
                        s[at] ^= 1 << (rng.next_u64() % 8);
                    }
                }
                s
            };
            let r = std::panic::catch_unwind(|| target(&data));
            assert!(r.is_ok(), "{name}: input {k} fails: {data:?}");
        }
    }
}

//! The gRPC service on a real port (127.0.0.1, chosen by the OS): parity with the in-process
//! engine, status codes, concurrent clients, health and reflection.

#![cfg(feature = "grpc")]

use std::time::Duration;

use driveline::batch::{BatchEnv, INFO_LEN, StepBuffers};
use driveline::channel::{Client, ConnectError, Tls};
use driveline::proto as pb;
use driveline::proto::driveline_env_client::DrivelineEnvClient;
use driveline::service::{ServeOptions, serve_on};
use driveline::tasks::info_index;
use driveline::tensor::{f32_tensor, f32_values, step_outputs};
use serde_json::json;
use tokio_stream::StreamExt;
use tonic::Code;
use tonic::transport::Channel;

/// Starts a server on a free port; returns its address.
async fn start(opts: ServeOptions) -> String {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    tokio::spawn(async move { serve_on(listener, opts, std::future::pending()).await.unwrap() });
    format!("http://{addr}")
}

/// A client over the crate's own connection (`driveline::channel`, the one the Python
/// package's stream uses); the TLS test also serves tonic's `Channel`, and the Python tests grpcio.
async fn client(addr: &str) -> Client {
    let address = addr.strip_prefix("http://").unwrap();
    for _ in 0..50 {
        if let Ok(c) = driveline::channel::connect(address, None, Duration::from_secs(5)).await {
            return c;
        }
        tokio::time::sleep(Duration::from_millis(20)).await;
    }
    panic!("server at {addr} did not come up");
}

/// The health status the server reports for the environment service.
async fn env_health(channel: Channel) -> i32 {
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel);
    health
        .check(tonic_health::pb::HealthCheckRequest { service: "driveline.v1.DrivelineEnv".into() })
        .await
        .unwrap()
        .into_inner()
        .status
}

fn same_step_config(episode_seconds: f64) -> pb::BatchConfig {
    pb::BatchConfig {
        episode_seconds: Some(episode_seconds),
        autoreset_mode: pb::AutoresetMode::SameStep as i32,
        ..Default::default()
    }
}

/// Deterministic pseudo-random actions for step k of instance i.
fn action(k: usize, i: usize) -> f32 {
    (((k * 31 + i * 17) % 41) as f32 / 20.0) - 1.0
}

struct Local {
    env: BatchEnv,
    out: StepBuffers,
}

impl Local {
    fn new(task: &str, n: usize, seed: u64, options: serde_json::Value) -> Self {
        let env = BatchEnv::new(task, n, Some(seed), &options, Some(1)).unwrap();
        let out = StepBuffers::for_env(&env);
        Self { env, out }
    }

    fn step(&mut self, actions: &[f32]) {
        self.env.step(actions, self.out.out()).unwrap();
    }
}

/// The response's values against the in-process step's, bit for bit, whichever tensor form
/// (`data` or `raw`) they came in; its info holds the columns `selection` asked for.
fn assert_same(local: &Local, r: &pb::StepResponse, selection: Option<&pb::InfoSelection>, what: &str) {
    let b = &local.out;
    let columns: Vec<usize> = match selection {
        Some(s) => s.fields.iter().map(|f| info_index(f).unwrap()).collect(),
        None => (0..INFO_LEN).collect(),
    };
    let got = step_outputs(r.clone(), b.reward.len(), local.env.obs_dim(), columns.len()).unwrap();
    assert_eq!(got.obs, b.obs, "{what}: observations");
    assert_eq!(got.reward, b.reward, "{what}: rewards");
    assert_eq!(got.terminated, b.terminated, "{what}: terminated");
    assert_eq!(got.truncated, b.truncated, "{what}: truncated");
    let want: Vec<f64> = b.info.chunks(INFO_LEN).flat_map(|row| columns.iter().map(|&c| row[c])).collect();
    assert_eq!(got.info, want, "{what}: info");
    // Final observations only on a step in which an instance ended.
    if b.final_mask.contains(&true) {
        assert_eq!(got.final_mask, b.final_mask, "{what}: final mask");
        assert_eq!(got.final_obs, b.final_obs, "{what}: final obs");
    } else {
        assert!(r.final_observations.is_none() && got.final_mask.is_empty(), "{what}: no final obs");
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn parity_with_in_process_unary_and_streaming() {
    let addr = start(ServeOptions::default()).await;
    let mut c = client(&addr).await;
    // 130 instances: the shared pool's parallel step and the stream's polling wait (`Gaps`);
    // 1 500: responses of about 200 KB, frames far above HTTP/2's default 16 KiB.
    for n in [7, 130, 1500] {
        for task in ["TipInRobust-v0", "SpeedTracking-v0"] {
            for streaming in [false, true] {
                let created = c
                    .create_batch(pb::CreateBatchRequest {
                        task: task.into(),
                        num_envs: n as u32,
                        seed: Some(42),
                        config: Some(same_step_config(0.25)),
                    })
                    .await
                    .unwrap()
                    .into_inner();
                let id = created.batch_id;
                let mut local =
                    Local::new(task, n, 42, json!({"episode_seconds": 0.25, "autoreset_mode": "same_step"}));
                let reset = c.reset(pb::ResetRequest { batch_id: id.clone(), ..Default::default() }).await.unwrap();
                let mut obs = vec![0.0; n * local.env.obs_dim()];
                local.env.reset(None, None, &mut obs).unwrap();
                assert_eq!(reset.into_inner().observations.unwrap().data, obs);
                let steps = 60; // over two autoresets
                // Both tensor forms: raw responses on odd steps, raw actions on every third; some
                // steps select info columns (two out of order, or none).
                let selection = |k: usize| match k % 5 {
                    2 => Some(pb::InfoSelection { fields: vec!["jerk_peak".into(), "accel".into()] }),
                    4 => Some(pb::InfoSelection { fields: vec![] }),
                    _ => None,
                };
                let requests: Vec<pb::StepRequest> = (0..steps)
                    .map(|k| pb::StepRequest {
                        batch_id: id.clone(),
                        actions: Some(f32_tensor((0..n).map(|i| action(k, i)).collect(), n, 1, k % 3 == 0)),
                        raw_tensors: k % 2 == 1,
                        info: selection(k),
                    })
                    .collect();
                let responses: Vec<pb::StepResponse> = if streaming {
                    let outbound = tokio_stream::iter(
                        requests.clone().into_iter().map(|s| pb::StepStreamRequest { step: Some(s) }),
                    );
                    let mut inbound = c.step_stream(outbound).await.unwrap().into_inner();
                    let mut out = Vec::new();
                    while let Some(r) = inbound.next().await {
                        out.push(r.unwrap().step.unwrap());
                    }
                    out
                } else {
                    let mut out = Vec::new();
                    for (k, r) in requests.iter().enumerate() {
                        if k % 7 == 3 {
                            // A selection with an unknown name steps nothing (the parity below
                            // would break).
                            let fields = vec!["accel".into(), "nope".into()];
                            let bad = pb::StepRequest { info: Some(pb::InfoSelection { fields }), ..r.clone() };
                            let e = c.step(bad).await.unwrap_err();
                            assert_eq!(e.code(), Code::InvalidArgument);
                            assert!(e.message().contains("unknown info field \"nope\""), "{}", e.message());
                        }
                        out.push(c.step(r.clone()).await.unwrap().into_inner());
                    }
                    out
                };
                assert_eq!(responses.len(), steps);
                let mut ended = 0;
                for (k, r) in responses.iter().enumerate() {
                    local.step(&f32_values(requests[k].actions.clone().unwrap()).unwrap());
                    let what = format!("{task} n={n} streaming={streaming} step {k}");
                    assert_same(&local, r, requests[k].info.as_ref(), &what);
                    let raw = requests[k].raw_tensors;
                    assert_eq!(r.observations.as_ref().unwrap().raw.is_empty(), !raw, "step {k}: form of observations");
                    let info = r.info.as_ref().unwrap();
                    if info.shape[1] > 0 {
                        assert_eq!(info.data.is_empty(), raw, "step {k}: form of info");
                    } else {
                        assert!(info.data.is_empty() && info.raw.is_empty(), "step {k}: no info columns, no values");
                    }
                    assert_eq!(r.rewards_raw.is_empty(), !raw, "step {k}: form of rewards");
                    assert_eq!(r.flags_raw.is_empty(), !raw, "step {k}: form of flags");
                    assert_eq!(r.truncated.is_empty(), raw, "step {k}: form of flags");
                    ended += local.out.truncated.iter().filter(|t| **t).count();
                }
                assert_eq!(ended, 2 * n, "two episode ends per instance");
                c.close_batch(pb::CloseBatchRequest { batch_id: id }).await.unwrap();
            }
        }
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn errors_map_to_status_codes_and_spare_other_batches() {
    let addr = start(ServeOptions { max_envs: 100, ..Default::default() }).await;
    let mut c = client(&addr).await;
    let good = c
        .create_batch(pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: 4, seed: Some(1), config: None })
        .await
        .unwrap()
        .into_inner()
        .batch_id;
    c.reset(pb::ResetRequest { batch_id: good.clone(), ..Default::default() }).await.unwrap();
    let step = |id: &str, data: Vec<f32>, shape: Vec<u32>| pb::StepRequest {
        batch_id: id.into(),
        actions: Some(pb::Tensor { shape, data, ..Default::default() }),
        ..Default::default()
    };
    let code = |r: Result<tonic::Response<pb::StepResponse>, tonic::Status>| r.unwrap_err();
    let e = code(c.step(step("b-nope", vec![0.0; 4], vec![4, 1])).await);
    assert_eq!(e.code(), Code::NotFound);
    assert!(e.message().contains("b-nope"));
    let e = code(c.step(step(&good, vec![0.0; 3], vec![3, 1])).await);
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("actions"), "{}", e.message());
    let e = code(c.step(step(&good, vec![0.0, f32::NAN, 0.0, 0.0], vec![4, 1])).await);
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("finite"));
    let e = code(c.step(pb::StepRequest { batch_id: good.clone(), actions: None, ..Default::default() }).await);
    assert_eq!(e.code(), Code::InvalidArgument);
    // Raw actions: both forms at once, bytes that are not whole values, a wrong count, NaN.
    let raw = |data: Vec<f32>, raw: Vec<u8>| pb::StepRequest {
        batch_id: good.clone(),
        actions: Some(pb::Tensor { shape: vec![4, 1], data, raw: raw.into() }),
        ..Default::default()
    };
    let select = |fields: &[&str]| pb::StepRequest {
        info: Some(pb::InfoSelection { fields: fields.iter().map(|f| f.to_string()).collect() }),
        ..raw(vec![], vec![0; 16])
    };
    for (req, needle) in [
        (raw(vec![0.0; 4], vec![0; 16]), "both data and raw"),
        (raw(vec![], vec![0; 15]), "15 bytes"),
        (raw(vec![], vec![0; 12]), "actions"),
        (raw(vec![], [0.0f32, 0.0, f32::NAN, 0.0].iter().flat_map(|v| v.to_le_bytes()).collect()), "finite"),
        (select(&["Accel"]), "unknown info field \"Accel\" (known: track_error_sq, jerk_rms_sq, "),
        (select(&["jerk_peak", "accel", "jerk_peak"]), "\"jerk_peak\" is selected twice"),
    ] {
        let e = code(c.step(req).await);
        assert_eq!(e.code(), Code::InvalidArgument);
        assert!(e.message().contains(needle), "{needle}: {}", e.message());
    }
    // The batch is untouched by all of that and steps on, raw.
    let ok = c.step(raw(vec![], vec![0; 16])).await.unwrap().into_inner();
    assert_eq!(ok.rewards.len(), 4);
    let bad_config = |config: pb::BatchConfig| pb::CreateBatchRequest {
        task: "TipIn-v0".into(),
        num_envs: 2,
        seed: None,
        config: Some(config),
    };
    let mut params = std::collections::HashMap::new();
    params.insert("Ks".to_owned(), -1.0);
    let e = c.create_batch(bad_config(pb::BatchConfig { params, ..Default::default() })).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("Ks"));
    let e =
        c.create_batch(bad_config(pb::BatchConfig { lag_tau: Some(-1.0), ..Default::default() })).await.unwrap_err();
    assert!(e.code() == Code::InvalidArgument && e.message().contains("lag_tau"));
    // Non-finite numbers, which JSON would carry as `null` ("the default"), and enum values this
    // server does not know are refused by name, in CreateBatch and GetSpec alike.
    let tip =
        |t1: f64| pb::scenario::Kind::TipIn(pb::TipInScenario { t0: 0.0, t1, onset: 0.1, zeta: 1.0, omega_n: 3.0 });
    let nan_params: std::collections::HashMap<String, f64> = [("Ks".to_owned(), f64::NAN)].into();
    for (config, needle) in [
        (
            pb::BatchConfig { lag_tau: Some(f64::NAN), ..Default::default() },
            "config.lag_tau: NaN is not a finite number",
        ),
        (pb::BatchConfig { control_period: Some(f64::INFINITY), ..Default::default() }, "config.control_period: inf"),
        (
            pb::BatchConfig {
                noise: Some(pb::Noise { kind: Some(pb::noise::Kind::Scale(f64::NAN)) }),
                ..Default::default()
            },
            "config.noise.scale: NaN",
        ),
        (pb::BatchConfig { params: nan_params, ..Default::default() }, "config.params[\"Ks\"]: NaN"),
        (
            pb::BatchConfig {
                scenario: Some(pb::Scenario { kind: Some(tip(f64::NEG_INFINITY)) }),
                ..Default::default()
            },
            "config.scenario.tip_in.t1: -inf",
        ),
        (pb::BatchConfig { observe: 9, ..Default::default() }, "config.observe: unknown value 9"),
        (pb::BatchConfig { autoreset_mode: -2, ..Default::default() }, "config.autoreset_mode: unknown value -2"),
    ] {
        let e = c.create_batch(bad_config(config.clone())).await.unwrap_err();
        assert!(e.code() == Code::InvalidArgument && e.message().contains(needle), "{needle}: {}", e.message());
        let spec = pb::GetSpecRequest { task: "TipIn-v0".into(), config: Some(config) };
        let e = c.get_spec(spec).await.unwrap_err();
        assert!(e.code() == Code::InvalidArgument && e.message().contains(needle), "{needle}: {}", e.message());
    }
    let e = c
        .create_batch(pb::CreateBatchRequest { task: "Nope-v0".into(), num_envs: 1, seed: None, config: None })
        .await
        .unwrap_err();
    assert!(e.code() == Code::InvalidArgument && e.message().contains("Nope-v0"));
    let e = c
        .create_batch(pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: 97, seed: None, config: None })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::ResourceExhausted);
    let e = c
        .create_batch(pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: 0, seed: None, config: None })
        .await
        .unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    // Step before reset is a precondition failure.
    let fresh = c
        .create_batch(pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: 1, seed: None, config: None })
        .await
        .unwrap()
        .into_inner()
        .batch_id;
    let e = code(c.step(step(&fresh, vec![0.0], vec![1, 1])).await);
    assert_eq!(e.code(), Code::FailedPrecondition);
    let e =
        c.reset(pb::ResetRequest { batch_id: fresh.clone(), seeds: vec![1, 2], reset_mask: vec![] }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    let e = c.close_batch(pb::CloseBatchRequest { batch_id: "b-nope".into() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    // Simulate validates its input.
    let e = c.simulate(pb::SimulateRequest::default()).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    // The good batch still steps after all that.
    let r = c.step(step(&good, vec![0.1; 4], vec![4, 1])).await.unwrap().into_inner();
    assert_eq!(r.rewards.len(), 4);
    let listed = c.list_batches(pb::ListBatchesRequest {}).await.unwrap().into_inner();
    assert_eq!(listed.batches.len(), 2);
    assert_eq!(listed.total_envs, 5);
    assert_eq!(listed.max_envs, 100);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn eight_concurrent_clients_get_correct_results() {
    let addr = start(ServeOptions::default()).await;
    let mut tasks = Vec::new();
    for k in 0..8u64 {
        let addr = addr.clone();
        tasks.push(tokio::spawn(async move {
            let mut c = client(&addr).await;
            let n = 3 + k as usize;
            let task = if k % 2 == 0 { "TipIn-v0" } else { "SpeedTrackingRobust-v0" };
            let id = c
                .create_batch(pb::CreateBatchRequest {
                    task: task.into(),
                    num_envs: n as u32,
                    seed: Some(100 + k),
                    config: Some(same_step_config(0.2)),
                })
                .await
                .unwrap()
                .into_inner()
                .batch_id;
            c.reset(pb::ResetRequest { batch_id: id.clone(), ..Default::default() }).await.unwrap();
            let mut local =
                Local::new(task, n, 100 + k, json!({"episode_seconds": 0.2, "autoreset_mode": "same_step"}));
            let mut obs = vec![0.0; n * local.env.obs_dim()];
            local.env.reset(None, None, &mut obs).unwrap();
            for s in 0..45 {
                let data: Vec<f32> = (0..n).map(|i| action(s, i)).collect();
                let r = c
                    .step(pb::StepRequest {
                        batch_id: id.clone(),
                        actions: Some(pb::Tensor {
                            shape: vec![n as u32, 1],
                            data: data.clone(),
                            ..Default::default()
                        }),
                        ..Default::default()
                    })
                    .await
                    .unwrap()
                    .into_inner();
                local.step(&data);
                assert_same(&local, &r, None, &format!("client {k} step {s}"));
            }
            c.close_batch(pb::CloseBatchRequest { batch_id: id }).await.unwrap();
        }));
    }
    for t in tasks {
        t.await.unwrap();
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn idle_batches_expire() {
    let addr = start(ServeOptions { idle_timeout: Duration::from_millis(200), ..Default::default() }).await;
    let mut c = client(&addr).await;
    let id = c
        .create_batch(pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: 2, seed: None, config: None })
        .await
        .unwrap()
        .into_inner()
        .batch_id;
    tokio::time::sleep(Duration::from_millis(600)).await;
    let e = c.reset(pb::ResetRequest { batch_id: id, ..Default::default() }).await.unwrap_err();
    assert_eq!(e.code(), Code::NotFound);
    assert_eq!(c.list_batches(pb::ListBatchesRequest {}).await.unwrap().into_inner().total_envs, 0);
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn spec_simulate_health_and_reflection_answer() {
    let addr = start(ServeOptions::default()).await;
    let mut c = client(&addr).await;
    let spec = c
        .get_spec(pb::GetSpecRequest { task: "driveline_env/SpeedTracking-v0".into(), config: None })
        .await
        .unwrap()
        .into_inner()
        .spec
        .unwrap();
    assert_eq!(spec.observation.unwrap().channels.len(), 10);
    assert_eq!(spec.tasks.len(), driveline::tasks::TASK_NAMES.len());
    assert_eq!(spec.driver.map(|d| (d.gain, d.pedal.is_none())), Some((100.0, true)));
    assert_eq!(spec.episode_steps, 3000);
    let sim = c
        .simulate(pb::SimulateRequest {
            input: Some(pb::simulate_request::Input::Step(pb::StepInput { to: 100.0, ..Default::default() })),
            duration: 0.5,
            rate: 100.0,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    let local = driveline::sim::simulate(
        &driveline::sim::SimConfig { duration: 0.5, rate: 100.0, ..Default::default() },
        &driveline::input::InputProfile::Step { from: 0.0, to: 100.0, onset: 0.0 },
    )
    .unwrap();
    let data = sim.data.unwrap();
    assert_eq!(data.shape, vec![51, sim.columns.len() as u32]);
    assert_eq!(&data.data[..sim.columns.len()], local.row(0));
    assert_eq!(&data.data[50 * sim.columns.len()..], local.row(50));

    let channel = Channel::from_shared(addr.clone()).unwrap().connect().await.unwrap();
    let status = env_health(channel.clone()).await;
    assert_eq!(status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);

    use tonic_reflection::pb::{v1, v1alpha};
    let mut r1 = v1::server_reflection_client::ServerReflectionClient::new(channel.clone());
    let req = v1::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(v1::server_reflection_request::MessageRequest::ListServices(String::new())),
    };
    let mut resp = r1.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let Some(v1::server_reflection_response::MessageResponse::ListServicesResponse(list)) =
        resp.next().await.unwrap().unwrap().message_response
    else {
        panic!("no service list")
    };
    assert!(list.service.iter().any(|s| s.name == "driveline.v1.DrivelineEnv"));
    let mut ra = v1alpha::server_reflection_client::ServerReflectionClient::new(channel);
    let req = v1alpha::ServerReflectionRequest {
        host: String::new(),
        message_request: Some(v1alpha::server_reflection_request::MessageRequest::FileContainingSymbol(
            "driveline.v1.DrivelineEnv".into(),
        )),
    };
    let mut resp = ra.server_reflection_info(tokio_stream::iter([req])).await.unwrap().into_inner();
    let msg = resp.next().await.unwrap().unwrap().message_response.unwrap();
    assert!(matches!(msg, v1alpha::server_reflection_response::MessageResponse::FileDescriptorResponse(_)));
}

#[tokio::test]
async fn bearer_token_is_required_when_configured() {
    let addr = start(ServeOptions { auth_token: Some("s3cret-token".into()), ..Default::default() }).await;
    let mut c = client(&addr).await;
    let create = || pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: 2, seed: Some(0), config: None };
    // No token, a wrong one, a right one.
    let err = c.create_batch(create()).await.unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated, "{err:?}");
    assert!(err.message().contains("Bearer"), "{}", err.message());
    let mut wrong = tonic::Request::new(create());
    wrong.metadata_mut().insert("authorization", "Bearer s3cret-tokem".parse().unwrap());
    assert_eq!(c.create_batch(wrong).await.unwrap_err().code(), Code::Unauthenticated);
    let mut right = tonic::Request::new(create());
    right.metadata_mut().insert("authorization", "Bearer s3cret-token".parse().unwrap());
    let created = c.create_batch(right).await.unwrap().into_inner();
    assert!(!created.batch_id.is_empty());
    // Streams are checked too.
    let req = pb::StepStreamRequest {
        step: Some(pb::StepRequest { batch_id: created.batch_id, actions: None, ..Default::default() }),
    };
    let err = c.step_stream(tokio_stream::iter(vec![req])).await.unwrap_err();
    assert_eq!(err.code(), Code::Unauthenticated);
    // Health checking stays open (load balancers probe without credentials).
    let channel = Channel::from_shared(addr.clone()).unwrap().connect().await.unwrap();
    let status = env_health(channel).await;
    assert_eq!(status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
}

#[tokio::test]
async fn batches_beyond_the_message_limit_are_refused_at_creation() {
    let addr = start(ServeOptions { max_message_bytes: 1 << 20, ..Default::default() }).await;
    let mut c = client(&addr).await;
    let create = |n| pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: n, seed: Some(0), config: None };
    let err = c.create_batch(create(300_000)).await.unwrap_err();
    assert_eq!(err.code(), Code::ResourceExhausted, "{err:?}");
    assert!(err.message().contains("--max-message-mib"), "{}", err.message());
    // The largest batch the message names is accepted and steps.
    let most: u32 = err.message().rsplit("at most ").next().unwrap().split(' ').next().unwrap().parse().unwrap();
    assert!(most > 1000, "{most}");
    let id = c.create_batch(create(most)).await.unwrap().into_inner().batch_id;
    c.reset(pb::ResetRequest { batch_id: id.clone(), ..Default::default() }).await.unwrap();
    let actions = pb::Tensor { shape: vec![most, 1], data: vec![0.0; most as usize], ..Default::default() };
    c.step(pb::StepRequest { batch_id: id.clone(), actions: Some(actions), ..Default::default() }).await.unwrap();
    // A request above the limit: RESOURCE_EXHAUSTED, and the batch steps on.
    let huge = pb::Tensor { shape: vec![most, 1], data: vec![0.0; 1 << 19], ..Default::default() };
    let err =
        c.step(pb::StepRequest { batch_id: id.clone(), actions: Some(huge), ..Default::default() }).await.unwrap_err();
    assert_eq!(err.code(), Code::ResourceExhausted, "{err:?}");
    assert!(err.message().contains("decoded message length too large"), "{}", err.message());
    let actions = pb::Tensor { shape: vec![most, 1], data: vec![0.0; most as usize], ..Default::default() };
    c.step(pb::StepRequest { batch_id: id, actions: Some(actions), ..Default::default() }).await.unwrap();
    // A Simulate whose response would pass the limit is refused before it runs (it failed only
    // once encoded, after the whole simulation), naming the largest record that fits; that one runs.
    let sim = |duration: f64, rate: f64| pb::SimulateRequest {
        input: Some(pb::simulate_request::Input::Step(pb::StepInput { to: 100.0, ..Default::default() })),
        duration,
        rate,
        ..Default::default()
    };
    let err = c.simulate(sim(1000.0, 1000.0)).await.unwrap_err();
    assert_eq!(err.code(), Code::ResourceExhausted, "{err:?}");
    assert!(
        err.message().contains("1000001 samples") && err.message().contains("--max-message-mib"),
        "{}",
        err.message()
    );
    let most: f64 = err.message().rsplit("at most ").next().unwrap().split(' ').next().unwrap().parse().unwrap();
    let fits = c.simulate(sim((most - 1.0) / 1000.0, 1000.0)).await.unwrap().into_inner();
    assert_eq!(fits.data.unwrap().shape[0] as f64, most);
}

/// A bounded load test: 32 concurrent clients create, step and close batches for a fixed time;
/// every result must equal the in-process engine's, the only errors allowed are the documented
/// env limit, and the server holds nothing once they are done.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn thirty_two_clients_under_load_lose_nothing() {
    let addr = start(ServeOptions { max_envs: 1500, ..Default::default() }).await;
    let deadline = std::time::Instant::now() + Duration::from_secs(3);
    let mut tasks = Vec::new();
    for client_id in 0..32u64 {
        let addr = addr.clone();
        tasks.push(tokio::spawn(async move {
            let mut c = client(&addr).await;
            let (mut served, mut refused, mut round) = (0usize, 0usize, 0u64);
            while std::time::Instant::now() < deadline {
                round += 1;
                let n = 1 + ((client_id * 7 + round * 13) % 90) as usize;
                let seed = client_id * 1000 + round;
                let task = if (client_id + round) % 2 == 0 { "TipIn-v0" } else { "SpeedTrackingRobust-v0" };
                let req =
                    pb::CreateBatchRequest { task: task.into(), num_envs: n as u32, seed: Some(seed), config: None };
                let id = match c.create_batch(req).await {
                    Ok(r) => r.into_inner().batch_id,
                    Err(e) if e.code() == Code::ResourceExhausted => {
                        refused += 1;
                        continue;
                    }
                    Err(e) => panic!("client {client_id}: {e:?}"),
                };
                let mut local = Local::new(task, n, seed, json!({}));
                let mut obs = vec![0.0; n * local.env.obs_dim()];
                local.env.reset(None, None, &mut obs).unwrap();
                let reset = c.reset(pb::ResetRequest { batch_id: id.clone(), ..Default::default() }).await.unwrap();
                assert_eq!(reset.into_inner().observations.unwrap().data, obs);
                for k in 0..15 {
                    let data: Vec<f32> = (0..n).map(|i| action(k, i)).collect();
                    let actions =
                        Some(pb::Tensor { shape: vec![n as u32, 1], data: data.clone(), ..Default::default() });
                    let r = c
                        .step(pb::StepRequest { batch_id: id.clone(), actions, ..Default::default() })
                        .await
                        .unwrap()
                        .into_inner();
                    local.step(&data);
                    assert_same(&local, &r, None, &format!("client {client_id} round {round} step {k}"));
                    served += 1;
                }
                c.close_batch(pb::CloseBatchRequest { batch_id: id }).await.unwrap();
            }
            (served, refused)
        }));
    }
    let (mut served, mut refused) = (0, 0);
    for t in tasks {
        let (s, r) = t.await.unwrap();
        served += s;
        refused += r;
    }
    assert!(served > 32 * 15, "only {served} steps served");
    println!(
        "load test: 32 clients, 3 s: {served} steps served and checked, {refused} creations refused at the env limit"
    );
    let mut c = client(&addr).await;
    let left = c.list_batches(pb::ListBatchesRequest {}).await.unwrap().into_inner();
    assert!(left.batches.is_empty(), "{} batches left", left.batches.len());
    assert_eq!(left.total_envs, 0);
}

async fn save(c: &mut Client, id: &str) -> Result<Vec<u8>, tonic::Status> {
    let mut chunks = c.save_batch(pb::SaveBatchRequest { batch_id: id.into() }).await?.into_inner();
    let mut bytes = Vec::new();
    let mut count = 0;
    while let Some(chunk) = chunks.next().await {
        let chunk = chunk?;
        if count == 0 {
            bytes.reserve(chunk.total_bytes as usize);
        }
        bytes.extend_from_slice(&chunk.data);
        count += 1;
    }
    Ok(bytes)
}

async fn restore(c: &mut Client, id: &str, bytes: &[u8], chunk: usize) -> Result<(), tonic::Status> {
    let msgs: Vec<pb::RestoreBatchRequest> = bytes
        .chunks(chunk)
        .enumerate()
        .map(|(k, d)| pb::RestoreBatchRequest {
            batch_id: if k == 0 { id.into() } else { String::new() },
            data: d.to_vec(),
        })
        .collect();
    c.restore_batch(tokio_stream::iter(msgs)).await.map(|_| ())
}

/// SaveBatch on one server, RestoreBatch on another: the restored batch steps on exactly as the
/// saved one (and as the in-process engine), the snapshot is the in-process snapshot's bytes, and
/// bad snapshots are refused with the batch left as it was.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_batch_saved_on_one_server_continues_bit_exactly_on_another() {
    let (a, b) = (start(ServeOptions::default()).await, start(ServeOptions::default()).await);
    let (mut ca, mut cb) = (client(&a).await, client(&b).await);
    // Large enough for a snapshot of several 1 MiB chunks.
    let (task, n) = ("TipInRobust-v0", 3000);
    let create = |seed| pb::CreateBatchRequest {
        task: task.into(),
        num_envs: n as u32,
        seed: Some(seed),
        config: Some(same_step_config(0.3)),
    };
    let step = |id: &str, k: usize| pb::StepRequest {
        batch_id: id.into(),
        actions: Some(pb::Tensor {
            shape: vec![n as u32, 1],
            data: (0..n).map(|i| action(k, i)).collect(),
            ..Default::default()
        }),
        ..Default::default()
    };
    let ida = ca.create_batch(create(7)).await.unwrap().into_inner().batch_id;
    let idb = cb.create_batch(create(8)).await.unwrap().into_inner().batch_id;
    let mut local = Local::new(task, n, 7, json!({"episode_seconds": 0.3, "autoreset_mode": "same_step"}));
    let mut obs = vec![0.0; n * local.env.obs_dim()];
    local.env.reset(None, None, &mut obs).unwrap();
    ca.reset(pb::ResetRequest { batch_id: ida.clone(), ..Default::default() }).await.unwrap();
    cb.reset(pb::ResetRequest { batch_id: idb.clone(), ..Default::default() }).await.unwrap();
    for k in 0..20 {
        ca.step(step(&ida, k)).await.unwrap();
        local.step(&step(&ida, k).actions.unwrap().data);
    }
    let bytes = save(&mut ca, &ida).await.unwrap();
    assert!(bytes.len() > 1 << 20, "{} bytes: more than one chunk", bytes.len());
    assert_eq!(bytes, local.env.snapshot(), "the same bytes as the in-process snapshot");

    // Bad snapshots: NOT_FOUND, INVALID_ARGUMENT (corrupt, other configuration), RESOURCE_EXHAUSTED
    // (larger than any snapshot of the batch); none changes the batch.
    let before = save(&mut cb, &idb).await.unwrap();
    assert_eq!(restore(&mut cb, "b-nope", &bytes, 1 << 20).await.unwrap_err().code(), Code::NotFound);
    let mut corrupt = bytes.clone();
    corrupt[100] ^= 1;
    let e = restore(&mut cb, &idb, &corrupt, 1 << 20).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("checksum"), "{}", e.message());
    let small = Local::new(task, 2, 7, json!({})).env.snapshot();
    let e = restore(&mut cb, &idb, &small, 1 << 20).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("configuration"), "{}", e.message());
    let huge = vec![0u8; 40 << 20];
    assert_eq!(restore(&mut cb, &idb, &huge, 4 << 20).await.unwrap_err().code(), Code::ResourceExhausted);
    assert_eq!(save(&mut cb, &idb).await.unwrap(), before, "failed restores change nothing");

    restore(&mut cb, &idb, &bytes, 300_000).await.unwrap();
    for k in 20..50 {
        let ra = ca.step(step(&ida, k)).await.unwrap().into_inner();
        let rb = cb.step(step(&idb, k)).await.unwrap().into_inner();
        local.step(&step(&ida, k).actions.unwrap().data);
        assert_same(&local, &ra, None, &format!("saved batch, step {k}"));
        assert_same(&local, &rb, None, &format!("restored batch, step {k}"));
    }
}

/// `--tls-cert/--tls-key`: a TLS client that trusts the certificate is served; a plaintext
/// client is not. (tests/data/tls: a self-signed test certificate for localhost and 127.0.0.1.)
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn tls_serves_tls_clients_only() {
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/data/tls");
    let (cert, key) = (std::fs::read(dir.join("server.crt")).unwrap(), std::fs::read(dir.join("server.key")).unwrap());
    let tls = driveline::service::TlsIdentity { cert_pem: cert.clone(), key_pem: key };
    let addr = start(ServeOptions { tls: Some(tls), ..Default::default() }).await;
    let port = addr.rsplit(':').next().unwrap().to_owned();
    let config = tonic::transport::ClientTlsConfig::new()
        .ca_certificate(tonic::transport::Certificate::from_pem(&cert))
        .domain_name("localhost");
    let channel = Channel::from_shared(format!("https://localhost:{port}"))
        .unwrap()
        .tls_config(config)
        .unwrap()
        .connect()
        .await
        .unwrap();
    let mut c = DrivelineEnvClient::new(channel);
    let spec = c.get_spec(pb::GetSpecRequest { task: "TipIn-v0".into(), config: None }).await.unwrap();
    assert_eq!(spec.into_inner().spec.unwrap().task, "TipIn-v0");
    // The crate's own connection, trusting the certificate, by name and by address.
    let trusting = Tls { ca_pem: Some(cert.clone()) };
    for host in ["localhost", "127.0.0.1"] {
        let address = format!("{host}:{port}");
        let mut c = driveline::channel::connect(&address, Some(&trusting), Duration::from_secs(5)).await.unwrap();
        let spec = c.get_spec(pb::GetSpecRequest { task: "TipIn-v0".into(), config: None }).await.unwrap();
        assert_eq!(spec.into_inner().spec.unwrap().task, "TipIn-v0", "{address}");
    }
    // The system's roots do not hold the test certificate.
    let address = format!("localhost:{port}");
    match driveline::channel::connect(&address, Some(&Tls::default()), Duration::from_secs(5)).await {
        Err(ConnectError::Unreachable(m)) => assert!(m.contains("TLS") || m.contains("root certificates"), "{m}"),
        other => panic!("a certificate outside the trusted roots was accepted: {:?}", other.map(|_| ())),
    }
    let plain = Channel::from_shared(addr.clone()).unwrap().connect().await;
    let refused = match plain {
        Err(_) => true,
        Ok(ch) => DrivelineEnvClient::new(ch)
            .get_spec(pb::GetSpecRequest { task: "TipIn-v0".into(), config: None })
            .await
            .is_err(),
    };
    assert!(refused, "a plaintext client must not be served by a TLS server");
    let plain = driveline::channel::connect(addr.strip_prefix("http://").unwrap(), None, Duration::from_secs(5)).await;
    let refused = match plain {
        Err(_) => true,
        Ok(mut c) => c.get_spec(pb::GetSpecRequest { task: "TipIn-v0".into(), config: None }).await.is_err(),
    };
    assert!(refused, "nor the crate's own plaintext connection");
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn fork_copies_instances_within_and_between_batches() {
    let addr = start(ServeOptions::default()).await;
    let mut c = client(&addr).await;
    let (task, n) = ("TipInRobust-v0", 4);
    let create = |seed| pb::CreateBatchRequest { task: task.into(), num_envs: n, seed: Some(seed), config: None };
    let src = c.create_batch(create(1)).await.unwrap().into_inner().batch_id;
    let dst = c.create_batch(create(2)).await.unwrap().into_inner().batch_id;
    let fork = |id: &str, from: &str, sources: Vec<u32>, into: Vec<u32>| pb::ForkRequest {
        batch_id: id.into(),
        source_batch_id: from.into(),
        sources,
        into,
    };
    // Before a reset: FAILED_PRECONDITION; an unknown batch: NOT_FOUND.
    let e = c.fork(fork(&dst, &src, vec![0], vec![])).await.unwrap_err();
    assert_eq!(e.code(), Code::FailedPrecondition, "{}", e.message());
    assert_eq!(c.fork(fork(&dst, "b-nope", vec![0], vec![])).await.unwrap_err().code(), Code::NotFound);
    for id in [&src, &dst] {
        c.reset(pb::ResetRequest { batch_id: id.clone(), ..Default::default() }).await.unwrap();
    }
    let step = |id: &str, k: usize| pb::StepRequest {
        batch_id: id.into(),
        actions: Some(pb::Tensor {
            shape: vec![n, 1],
            data: (0..n as usize).map(|i| action(k, i)).collect(),
            ..Default::default()
        }),
        ..Default::default()
    };
    for k in 0..7 {
        c.step(step(&src, k)).await.unwrap();
    }
    // Instance 2 of the source into every instance of the target (empty `into`).
    let obs = c.fork(fork(&dst, &src, vec![2], vec![])).await.unwrap().into_inner().observations.unwrap();
    let obs = f32_values(obs).unwrap();
    let d = obs.len() / n as usize;
    assert!(obs.chunks(d).all(|row| row == &obs[..d]));
    // Out of range: INVALID_ARGUMENT with the index; the target unchanged.
    let e = c.fork(fork(&dst, &src, vec![9], vec![0])).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("source index 9"), "{}", e.message());
    // The forked instances continue as their source: same actions, same rewards.
    for k in 7..30 {
        let a = action(k, 2);
        let rs = c.step(step(&src, k)).await.unwrap().into_inner();
        let req = pb::StepRequest {
            batch_id: dst.clone(),
            actions: Some(pb::Tensor { shape: vec![n, 1], data: vec![a; n as usize], ..Default::default() }),
            ..Default::default()
        };
        let rd = c.step(req).await.unwrap().into_inner();
        assert!(rd.rewards.iter().all(|&r| r == rs.rewards[2]), "step {k}: {:?} vs {}", rd.rewards, rs.rewards[2]);
    }
    // Within one batch (empty source id): instance 0 into 3.
    let obs =
        f32_values(c.fork(fork(&src, "", vec![0], vec![3])).await.unwrap().into_inner().observations.unwrap()).unwrap();
    assert_eq!(&obs[3 * d..4 * d], &obs[..d]);
}

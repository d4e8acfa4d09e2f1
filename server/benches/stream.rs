//! One lock-step `StepStream` round trip over loopback at N = 1024 (raw tensors, as the Python
//! package's native client asks): a real server (`serve_on` on one runtime thread, as `driveline
//! serve` runs on two cores) and a client on a current-thread runtime awaiting with
//! [`RoundTrips`], as that native client does. The crate's connection (`driveline::channel`,
//! frames of up to 1 MiB) against tonic's `Channel` (HTTP/2's 16 KiB frames) as the baseline,
//! with the no-op model (the messaging alone) and with TipIn-v0; and the crate's connection with
//! requests that select no info columns (`StepRequest.info`, what a learner needs).
//!
//! `cargo bench -p driveline --bench stream`

use std::time::Duration;

use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use driveline::client::RoundTrips;
use driveline::proto as pb;
use driveline::proto::driveline_env_client::DrivelineEnvClient;
use driveline::service::{ServeOptions, serve_on};
use driveline::tensor::f32_tensor;
use tokio::runtime::Runtime;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::client::GrpcService;
use tonic::codegen::{Body, Bytes, StdError};

const N: usize = 1024;

/// A stream to a fresh batch of `N` instances, stepped one request at a time.
struct Stepper {
    tx: mpsc::Sender<pb::StepStreamRequest>,
    responses: tonic::Streaming<pb::StepStreamResponse>,
    batch_id: String,
    trips: RoundTrips,
    k: usize,
    /// The info columns asked for (`None`: all).
    info: Option<pb::InfoSelection>,
}

impl Stepper {
    async fn open<T>(mut c: DrivelineEnvClient<T>, noop: bool, info: Option<pb::InfoSelection>) -> Self
    where
        T: GrpcService<tonic::body::Body>,
        T::Error: Into<StdError>,
        T::ResponseBody: Body<Data = Bytes> + Send + 'static,
        <T::ResponseBody as Body>::Error: Into<StdError> + Send,
    {
        let config = pb::BatchConfig { noop_model: noop.then_some(true), ..Default::default() };
        let create =
            pb::CreateBatchRequest { task: "TipIn-v0".into(), num_envs: N as u32, seed: Some(0), config: Some(config) };
        let batch_id = c.create_batch(create).await.unwrap().into_inner().batch_id;
        c.reset(pb::ResetRequest { batch_id: batch_id.clone(), ..Default::default() }).await.unwrap();
        let (tx, rx) = mpsc::channel(1);
        let responses = c.step_stream(ReceiverStream::new(rx)).await.unwrap().into_inner();
        Self { tx, responses, batch_id, trips: RoundTrips::new(), k: 0, info }
    }

    async fn step(&mut self) -> pb::StepResponse {
        self.k += 1;
        let actions = (0..N).map(|i| ((self.k * 7 + i * 13) % 200) as f32 / 100.0 - 1.0).collect();
        let step = pb::StepRequest {
            batch_id: self.batch_id.clone(),
            actions: Some(f32_tensor(actions, N, 1, true)),
            raw_tensors: true,
            info: self.info.clone(),
        };
        let Self { tx, responses, trips, .. } = self;
        trips
            .wait(async {
                tx.send(pb::StepStreamRequest { step: Some(step) }).await.unwrap();
                responses.message().await.unwrap().unwrap().step.unwrap()
            })
            .await
    }
}

fn bench(c: &mut Criterion) {
    // The server on runtime threads of its own, as `driveline serve` with its default of one.
    let server = tokio::runtime::Builder::new_multi_thread().worker_threads(1).enable_all().build().unwrap();
    let listener = server.block_on(tokio::net::TcpListener::bind("127.0.0.1:0")).unwrap();
    let address = listener.local_addr().unwrap().to_string();
    server.spawn(serve_on(listener, ServeOptions::default(), std::future::pending()));
    let client: Runtime = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
    let mut group = c.benchmark_group("step_stream");
    group.throughput(Throughput::Elements(N as u64));
    for noop in [true, false] {
        let model = if noop { "noop_model" } else { "TipIn-v0" };
        let (mut ours, mut tonics, mut bare) = client.block_on(async {
            let connect = || driveline::channel::connect(&address, None, Duration::from_secs(10));
            let endpoint = tonic::transport::Endpoint::from_shared(format!("http://{address}")).unwrap();
            let tonics = DrivelineEnvClient::new(endpoint.tcp_nodelay(true).connect().await.unwrap());
            let none = Some(pb::InfoSelection { fields: vec![] });
            (
                Stepper::open(connect().await.unwrap(), noop, None).await,
                Stepper::open(tonics, noop, None).await,
                Stepper::open(connect().await.unwrap(), noop, none).await,
            )
        });
        group.bench_function(BenchmarkId::new("tonic Channel, 16 KiB frames (baseline)", model), |b| {
            b.iter(|| client.block_on(tonics.step()))
        });
        group.bench_function(BenchmarkId::new("driveline::channel, 1 MiB frames", model), |b| {
            b.iter(|| client.block_on(ours.step()))
        });
        group.bench_function(BenchmarkId::new("driveline::channel, 1 MiB frames, no info columns", model), |b| {
            b.iter(|| client.block_on(bare.step()))
        });
    }
    group.finish();
    drop(server);
}

criterion_group! {
    name = benches;
    config = Criterion::default().warm_up_time(Duration::from_millis(500))
        .measurement_time(Duration::from_secs(2)).sample_size(30);
    targets = bench
}
criterion_main!(benches);

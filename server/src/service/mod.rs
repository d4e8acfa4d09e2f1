//! The gRPC service `driveline.v1.DrivelineEnv`: thin handlers over the batch engine.
//!
//! Each handler validates, converts (`convert`), calls the library and converts back; errors map
//! to status codes in `status`. Batches live in the `registry`. Stepping a large batch runs on
//! the blocking pool (and the physics on the shared rayon pool), not on the async runtime's
//! threads, so it does not stall other clients; a small one steps on the async worker, which
//! saves two thread wake-ups per step.

mod convert;
mod linger;
mod registry;
mod server;
mod status;

use std::pin::Pin;
use std::sync::Arc;

use tokio_stream::{Stream, StreamExt};
use tonic::{Request, Response, Status, Streaming};

use self::convert::{config_to_json, input_from_proto, spec_to_proto};
pub use self::convert::{options_proto_bytes, options_to_proto};
use self::registry::Entry;
pub use self::registry::Registry;
pub use self::server::{ServeOptions, TlsIdentity, serve, serve_on, shutdown_signal};
use self::status::{config_status, env_status, sim_status};
use crate::batch::{BatchEnv, INFO_LEN, StepBuffers};
use crate::client::RoundTrips;
use crate::proto as pb;
use crate::proto::driveline_env_server::DrivelineEnv;
use crate::tasks::{TaskConfig, info_selection};
use crate::tensor::{f32_tensor, f32_values, f64_tensor, step_response};

/// The service: shared state only.
#[derive(Clone)]
pub struct DrivelineService {
    registry: Arc<Registry>,
    /// Set once the server shuts down: open step streams end between steps, so a graceful
    /// shutdown does not wait for clients that keep a stream open.
    stopping: Arc<tokio::sync::watch::Sender<bool>>,
}

impl DrivelineService {
    pub fn new(registry: Arc<Registry>) -> Self {
        Self { registry, stopping: Arc::new(tokio::sync::watch::Sender::new(false)) }
    }

    pub fn registry(&self) -> &Arc<Registry> {
        &self.registry
    }

    /// Ends every open `StepStream` (after its step in progress) with `UNAVAILABLE`, and the
    /// streams opened after it at once.
    pub fn stop_streams(&self) {
        self.stopping.send_replace(true);
    }
}

/// Runs `f` on the blocking pool.
async fn blocking<T: Send + 'static>(f: impl FnOnce() -> Result<T, Status> + Send + 'static) -> Result<T, Status> {
    tokio::task::spawn_blocking(f).await.map_err(|e| Status::internal(format!("worker failed: {e}")))?
}

/// Steps of at most this much work (instances × integration substeps per control period: 2048
/// instances at the default 10) run on the async worker itself. Such a step takes at most about
/// half a millisecond; handing it to the blocking pool and back costs two thread wake-ups,
/// 20–50 µs each on a 2-core VM (measured: inline steps gave `StepStream` at N = 1024 about
/// 15 % more throughput). The bound is on the work, not the batch size, because the runtime may
/// have a single worker (`driveline serve`'s default on 2 cores): an inline step holds up every
/// other call for its length, so a small batch with a long period or a fine substep must not
/// run inline. Larger steps go to the blocking pool.
const INLINE_STEP_WORK: usize = 2048 * 10;

/// Whether `env`'s steps are short enough to run on the async worker (see [`INLINE_STEP_WORK`]).
fn steps_inline(env: &BatchEnv) -> bool {
    env.num_envs().saturating_mul(env.substeps_per_period()) <= INLINE_STEP_WORK
}

/// One step of a batch, on the blocking pool unless it is short.
async fn step_on_worker(registry: &Registry, req: pb::StepRequest) -> Result<pb::StepResponse, Status> {
    let entry = registry.get(&req.batch_id)?;
    if entry.inline_step { step_batch(&entry, req) } else { blocking(move || step_batch(&entry, req)).await }
}

/// One step of a batch (shared by `Step` and `StepStream`).
fn step_batch(entry: &Entry, req: pb::StepRequest) -> Result<pb::StepResponse, Status> {
    let actions = req.actions.ok_or_else(|| Status::invalid_argument("actions: missing"))?;
    let n = entry.num_envs;
    let shape_ok = matches!(actions.shape.as_slice(), [r] if *r as usize == n)
        || matches!(actions.shape.as_slice(), [r, 1] if *r as usize == n)
        || actions.shape.is_empty();
    if !shape_ok {
        return Err(Status::invalid_argument(format!(
            "actions: shape {:?} does not match num_envs {n} (expected [{n}, 1] or [{n}])",
            actions.shape
        )));
    }
    let values = f32_values(actions).map_err(|e| Status::invalid_argument(format!("actions: {e}")))?;
    // Checked before the step, so that a bad selection steps nothing.
    let columns = info_columns(req.info.as_ref())?;
    let raw = req.raw_tensors;
    let mut env = entry.lock();
    let d = env.obs_dim();
    let mut b = StepBuffers::for_env(&env);
    env.step(&values, b.out()).map_err(env_status)?;
    drop(env); // the selection's copy needs no lock
    let k = match &columns {
        Some(cols) => {
            b.info = b.info.chunks_exact(INFO_LEN).flat_map(|row| cols.iter().map(|&c| row[c])).collect();
            cols.len()
        }
        None => INFO_LEN,
    };
    Ok(step_response(b, n, d, k, raw))
}

/// The info columns a step's response carries ([`pb::StepRequest::info`]): `None` for all of
/// them. Each field at most once, so a response is never larger than the full one.
fn info_columns(selection: Option<&pb::InfoSelection>) -> Result<Option<Vec<usize>>, Status> {
    let Some(selection) = selection else { return Ok(None) };
    let columns =
        info_selection(&selection.fields).map_err(|e| Status::invalid_argument(format!("info.fields: {e}")))?;
    Ok(Some(columns))
}

/// Batches from this size on await a stream's next request polling (see [`Gaps`]).
const POLL_NEXT_ENVS: usize = 128;

/// How a step stream awaits its next request. Large batches' streams poll while the client comes
/// back quickly (`RoundTrips`): asleep, the worker's wake-up when the request lands costs
/// 20–50 µs on a VM whose core halted (N = 1024: 0.24–0.31 → 0.28–0.36 of in-process). Small
/// ones sleep: their round trips are short, and with the client polling as well, the polling
/// worker took a core from the runtime's other worker, which still had to wake to read the
/// socket (N = 1: median round trips 42–67 µs asleep, 27–122 µs polling).
#[derive(Default)]
struct Gaps {
    trips: RoundTrips,
    /// The batch's size, known after its first step.
    envs: usize,
}

impl Gaps {
    async fn next<S: Stream + Unpin>(&mut self, inbound: &mut S) -> Option<S::Item> {
        if self.envs >= POLL_NEXT_ENVS { self.trips.wait(inbound.next()).await } else { inbound.next().await }
    }
}

/// Chunk size of streamed snapshots (well below every message limit).
const SNAPSHOT_CHUNK: usize = 1 << 20;

type StepStreamOut = Pin<Box<dyn Stream<Item = Result<pb::StepStreamResponse, Status>> + Send>>;

#[tonic::async_trait]
impl DrivelineEnv for DrivelineService {
    async fn get_spec(&self, req: Request<pb::GetSpecRequest>) -> Result<Response<pb::GetSpecResponse>, Status> {
        let req = req.into_inner();
        let cfg = TaskConfig::from_json(&req.task, &config_to_json(req.config.as_ref())?).map_err(config_status)?;
        Ok(Response::new(pb::GetSpecResponse { spec: Some(spec_to_proto(&cfg)) }))
    }

    async fn create_batch(
        &self,
        req: Request<pb::CreateBatchRequest>,
    ) -> Result<Response<pb::CreateBatchResponse>, Status> {
        let req = req.into_inner();
        let cfg = TaskConfig::from_json(&req.task, &config_to_json(req.config.as_ref())?).map_err(config_status)?;
        let spec = spec_to_proto(&cfg);
        let registry = self.registry.clone();
        let entry = blocking(move || registry.create(cfg, req.num_envs as usize, req.seed)).await?;
        Ok(Response::new(pb::CreateBatchResponse { batch_id: entry.id.clone(), spec: Some(spec) }))
    }

    async fn reset(&self, req: Request<pb::ResetRequest>) -> Result<Response<pb::ResetResponse>, Status> {
        let req = req.into_inner();
        let entry = self.registry.get(&req.batch_id)?;
        let obs = blocking(move || {
            let mut env = entry.lock();
            let (n, d) = (env.num_envs(), env.obs_dim());
            let seeds = (!req.seeds.is_empty()).then_some(req.seeds.as_slice());
            let mask = (!req.reset_mask.is_empty()).then_some(req.reset_mask.as_slice());
            let mut obs = vec![0.0f32; n * d];
            env.reset(seeds, mask, &mut obs).map_err(env_status)?;
            Ok(f32_tensor(obs, n, d, false))
        })
        .await?;
        Ok(Response::new(pb::ResetResponse { observations: Some(obs) }))
    }

    async fn fork(&self, req: Request<pb::ForkRequest>) -> Result<Response<pb::ForkResponse>, Status> {
        let req = req.into_inner();
        let target = self.registry.get(&req.batch_id)?;
        let own = req.source_batch_id.is_empty() || req.source_batch_id == req.batch_id;
        let source = if own { None } else { Some(self.registry.get(&req.source_batch_id)?) };
        let obs = blocking(move || {
            let sources: Vec<usize> = req.sources.iter().map(|&i| i as usize).collect();
            // The source's images are taken under its lock alone: two forks between the same two
            // batches in opposite directions never wait for each other.
            let images = match &source {
                Some(src) => Some(src.lock().images(&sources).map_err(env_status)?),
                None => None,
            };
            let mut env = target.lock();
            let (n, d) = (env.num_envs(), env.obs_dim());
            let into: Vec<usize> =
                if req.into.is_empty() { (0..n).collect() } else { req.into.iter().map(|&j| j as usize).collect() };
            match &images {
                Some(images) => env.apply(images, &into),
                None => env.fork(None, &sources, &into),
            }
            .map_err(env_status)?;
            Ok(f32_tensor(env.observations().to_vec(), n, d, false))
        })
        .await?;
        Ok(Response::new(pb::ForkResponse { observations: Some(obs) }))
    }

    async fn step(&self, req: Request<pb::StepRequest>) -> Result<Response<pb::StepResponse>, Status> {
        Ok(Response::new(step_on_worker(&self.registry, req.into_inner()).await?))
    }

    type StepStreamStream = StepStreamOut;

    async fn step_stream(
        &self,
        req: Request<Streaming<pb::StepStreamRequest>>,
    ) -> Result<Response<Self::StepStreamStream>, Status> {
        // The response stream itself reads the requests and steps: no task or channel between
        // the connection and the step (each hop is a wake-up). It ends after an error, when the
        // client ends its requests, or, between steps, when the server shuts down. A large
        // batch's next request is awaited polling while the client comes back quickly (`Gaps`).
        let state = (req.into_inner(), self.registry.clone(), self.stopping.subscribe(), Gaps::default());
        let out = futures_util::stream::unfold(Some(state), |state| async move {
            let (mut inbound, registry, mut stopping, mut gaps) = state?;
            let next = tokio::select! {
                biased;
                () = async { drop(stopping.wait_for(|&s| s).await) } => None,
                msg = gaps.next(&mut inbound) => Some(msg),
            };
            let result = match next {
                None => Err(Status::unavailable("driveline server shutting down: step stream ended")),
                Some(None) => return None,
                Some(Some(Err(status))) => Err(status),
                Some(Some(Ok(m))) => match m.step {
                    Some(step) => step_on_worker(&registry, step).await,
                    None => Err(Status::invalid_argument("step: missing")),
                },
            };
            if let Ok(step) = &result {
                gaps.envs = step.observations.as_ref().and_then(|t| t.shape.first()).map_or(0, |&rows| rows as usize);
            }
            let more = result.is_ok().then_some((inbound, registry, stopping, gaps));
            Some((result.map(|s| pb::StepStreamResponse { step: Some(s) }), more))
        });
        Ok(Response::new(Box::pin(out)))
    }

    type SaveBatchStream = Pin<Box<dyn Stream<Item = Result<pb::SaveBatchResponse, Status>> + Send>>;

    async fn save_batch(&self, req: Request<pb::SaveBatchRequest>) -> Result<Response<Self::SaveBatchStream>, Status> {
        let entry = self.registry.get(&req.into_inner().batch_id)?;
        let bytes = blocking(move || Ok(entry.lock().snapshot())).await?;
        let total = bytes.len() as u64;
        let chunks: Vec<Result<pb::SaveBatchResponse, Status>> = bytes
            .chunks(SNAPSHOT_CHUNK)
            .enumerate()
            .map(|(k, c)| Ok(pb::SaveBatchResponse { data: c.to_vec(), total_bytes: if k == 0 { total } else { 0 } }))
            .collect();
        Ok(Response::new(Box::pin(tokio_stream::iter(chunks))))
    }

    async fn restore_batch(
        &self,
        req: Request<Streaming<pb::RestoreBatchRequest>>,
    ) -> Result<Response<pb::RestoreBatchResponse>, Status> {
        let mut inbound = req.into_inner();
        let first = inbound.next().await.ok_or_else(|| Status::invalid_argument("RestoreBatch: no message"))??;
        let entry = self.registry.get(&first.batch_id)?;
        // Bounded by what a snapshot of this batch can take: a client cannot make the server
        // buffer more.
        let limit = {
            // Off the async runtime: the lock waits for a step in progress.
            let entry = entry.clone();
            blocking(move || Ok(entry.lock().max_snapshot_bytes())).await?
        };
        let mut data = Vec::new();
        let mut next = Some(first);
        while let Some(msg) = next {
            if !msg.batch_id.is_empty() && msg.batch_id != entry.id {
                return Err(Status::invalid_argument(format!(
                    "batch_id {:?}: one RestoreBatch call restores one batch ({:?})",
                    msg.batch_id, entry.id
                )));
            }
            if data.len() + msg.data.len() > limit {
                return Err(Status::resource_exhausted(format!(
                    "snapshot: more than {limit} bytes, larger than any snapshot of batch {:?}",
                    entry.id
                )));
            }
            data.extend_from_slice(&msg.data);
            next = inbound.next().await.transpose()?;
        }
        blocking(move || entry.lock().restore(&data).map_err(env_status)).await?;
        Ok(Response::new(pb::RestoreBatchResponse {}))
    }

    async fn close_batch(
        &self,
        req: Request<pb::CloseBatchRequest>,
    ) -> Result<Response<pb::CloseBatchResponse>, Status> {
        self.registry.close(&req.into_inner().batch_id)?;
        Ok(Response::new(pb::CloseBatchResponse {}))
    }

    async fn list_batches(
        &self,
        _req: Request<pb::ListBatchesRequest>,
    ) -> Result<Response<pb::ListBatchesResponse>, Status> {
        let batches: Vec<pb::BatchSummary> = self
            .registry
            .list()
            .iter()
            .map(|e| pb::BatchSummary {
                batch_id: e.id.clone(),
                task: e.task.into(),
                num_envs: e.num_envs as u32,
                idle_seconds: e.idle().as_secs_f64(),
            })
            .collect();
        let total = batches.iter().map(|b| u64::from(b.num_envs)).sum();
        Ok(Response::new(pb::ListBatchesResponse {
            batches,
            total_envs: total,
            max_envs: self.registry.max_envs as u64,
        }))
    }

    async fn simulate(&self, req: Request<pb::SimulateRequest>) -> Result<Response<pb::SimulateResponse>, Status> {
        let req = req.into_inner();
        let input = input_from_proto(req.input.as_ref())?;
        let mut params = crate::params::DrivelineParams::default();
        for (name, v) in &req.params {
            params.set(name, *v).map_err(|e| Status::invalid_argument(format!("params: {e}")))?;
        }
        let cfg = crate::sim::SimConfig {
            params,
            kind: if req.linear { crate::model::ModelKind::Linear } else { crate::model::ModelKind::Nonlinear },
            duration: if req.duration == 0.0 { crate::sim::DEFAULT_DURATION } else { req.duration },
            rate: if req.rate == 0.0 { crate::sim::DEFAULT_RATE } else { req.rate },
            ..Default::default()
        };
        if cfg.duration * cfg.rate > 10_000_000.0 {
            return Err(Status::resource_exhausted("duration × rate: at most 10 million samples per Simulate call"));
        }
        // Refused before simulating: a response above the message limit would fail only once
        // encoded, after the whole run (seconds of work for a long record).
        let row_bytes = 8 * crate::sim::COLUMNS.len();
        let limit = self.registry.max_message_bytes;
        if cfg.duration.is_finite() && cfg.rate.is_finite() && cfg.duration > 0.0 && cfg.rate > 0.0 {
            let samples = cfg.samples();
            let bytes = samples.saturating_mul(row_bytes).saturating_add(1024);
            if bytes > limit {
                return Err(Status::resource_exhausted(format!(
                    "duration × rate: {samples} samples would take about {bytes} bytes, above the server's message limit of {limit} bytes (--max-message-mib); ask for at most {} samples (a lower rate or a shorter duration)",
                    limit.saturating_sub(1024) / row_bytes
                )));
            }
        }
        let traj = blocking(move || crate::sim::simulate(&cfg, &input).map_err(sim_status)).await?;
        let cols = crate::sim::COLUMNS;
        let rows = traj.len();
        let mut data = Vec::with_capacity(rows * cols.len());
        for i in 0..rows {
            data.extend_from_slice(traj.row(i));
        }
        Ok(Response::new(pb::SimulateResponse {
            columns: cols.iter().map(|c| c.0.into()).collect(),
            units: cols.iter().map(|c| c.1.into()).collect(),
            data: Some(f64_tensor(data, rows, cols.len(), false)),
        }))
    }
}

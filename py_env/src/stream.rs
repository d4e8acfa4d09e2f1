//! The hot path of the gRPC backend: one `StepStream` to a batch on a `driveline serve` server,
//! driven by the crate's tonic client inside the extension.
//!
//! Python's grpcio hands every message of a stream to a thread of its own and back (a floor near
//! 200 µs per round trip on this kind of machine), and protobuf turns arrays into Python floats
//! one element at a time. Here a step is one exchange on the calling thread with the GIL released,
//! and the decoded vectors become NumPy arrays without a copy. The control calls (create, reset,
//! snapshots, close) stay on grpcio in `remote.py`: they are not on the hot path.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use std::time::Duration;

use driveline::batch::INFO_LEN;
use driveline::channel::{self, Client, ConnectError, Tls};
use driveline::client::RoundTrips;
use driveline::proto as pb;
use driveline::tensor::{f32_tensor, step_outputs};
use numpy::{IntoPyArray, PyReadonlyArray1};
use pyo3::exceptions::{PyException, PyValueError};
use pyo3::prelude::*;
use tokio::runtime::Runtime;
use tokio::sync::mpsc;
use tokio_stream::wrappers::ReceiverStream;
use tonic::metadata::{Ascii, MetadataValue};
use tonic::{Code, Status, Streaming};

use crate::{StepResult, to_2d};

/// Largest message either way [bytes].
const MAX_MESSAGE: usize = 64 << 20;

pyo3::create_exception!(
    _core,
    RpcError,
    PyException,
    "A gRPC status from the server or the transport: args are (code name as in grpc.StatusCode, message)."
);

/// A lock-step `StepStream` to one batch (`_core.StepStream`).
#[pyclass(name = "StepStream", module = "driveline_env._core")]
pub struct PyStepStream {
    /// `None` once closed. A mutex because tonic's stream is `Send` but not `Sync`.
    inner: Mutex<Option<Native>>,
    num_envs: usize,
    obs_dim: usize,
    /// Info columns per response.
    info_cols: usize,
    /// The process that connected: threads do not survive a fork, so a forked child's copy must
    /// neither step nor wait for the connection's keeper thread when it is dropped.
    pid: u32,
}

impl Drop for PyStepStream {
    fn drop(&mut self) {
        if std::process::id() != self.pid {
            // In a forked child: the keeper thread does not exist here, and joining it
            // would hang. Leave the parent's copy alone.
            if let Some(native) = self.inner.get_mut().unwrap_or_else(PoisonError::into_inner).take() {
                std::mem::forget(native);
            }
        }
    }
}

struct Native {
    /// Declared first, so it stops before the runtime goes.
    _keeper: Keeper,
    /// A current-thread runtime: a step's exchange runs all on the caller's thread, which sends
    /// the request and reads the response itself. A worker thread doing the I/O instead costs
    /// two thread wake-ups per step (each 20–50 µs on a 2-core VM, where a woken thread's core
    /// is often halted): measured, 15–25 % of `StepStream` throughput at N = 1024 and 20–40 µs
    /// of the round trip at N = 1. Between steps the [`Keeper`] drives the connection.
    rt: Arc<Runtime>,
    client: Client,
    batch_id: String,
    token: Option<MetadataValue<Ascii>>,
    /// Longest wait for one step's response.
    timeout: Duration,
    /// The open stream: requests in, responses out. The server ends a stream on an error; the
    /// next step then opens a new one.
    open: Option<(mpsc::Sender<pb::StepStreamRequest>, Streaming<pb::StepStreamResponse>)>,
    /// Short round trips are awaited polling the socket, not asleep (see [`RoundTrips`]).
    round_trips: RoundTrips,
    /// The info columns asked for (`None`: all).
    info: Option<pb::InfoSelection>,
}

/// Interval at which [`Keeper`] lets the connection catch up between steps.
const KEEP_EVERY: Duration = Duration::from_millis(20);

/// Lets the idle connection answer the server: its pings and the GOAWAY of a graceful shutdown
/// (which waits for the client's answer). Every [`KEEP_EVERY`] it enters the runtime for a few
/// scheduler ticks; during a step the caller's thread holds the runtime, and the keeper's ticks
/// return at once.
struct Keeper {
    stop: Arc<AtomicBool>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Keeper {
    fn start(rt: Arc<Runtime>) -> std::io::Result<Self> {
        let stop = Arc::new(AtomicBool::new(false));
        let stopped = stop.clone();
        let thread = std::thread::Builder::new().name("driveline-grpc-keeper".into()).spawn(move || {
            loop {
                std::thread::park_timeout(KEEP_EVERY);
                if stopped.load(Ordering::Acquire) {
                    break;
                }
                rt.block_on(async {
                    // Each yield lets the runtime poll the socket and run the connection's task.
                    for _ in 0..4 {
                        tokio::task::yield_now().await;
                    }
                });
            }
        })?;
        Ok(Self { stop, thread: Some(thread) })
    }
}

impl Drop for Keeper {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Release);
        if let Some(t) = self.thread.take() {
            t.thread().unpark();
            let _ = t.join();
        }
    }
}

impl Native {
    fn exchange(&mut self, actions: Vec<f32>) -> Result<pb::StepResponse, Status> {
        let Native { rt, client, batch_id, token, timeout, open, round_trips, info, .. } = self;
        let n = actions.len();
        let request = pb::StepStreamRequest {
            // Raw tensors both ways: one copy per tensor instead of one protobuf field per value.
            step: Some(pb::StepRequest {
                batch_id: batch_id.clone(),
                actions: Some(f32_tensor(actions, n, 1, true)),
                raw_tensors: true,
                info: info.clone(),
            }),
        };
        let result = rt.block_on(async {
            let round_trip = async {
                if open.is_none() {
                    let (tx, rx) = mpsc::channel(1);
                    let mut call = tonic::Request::new(ReceiverStream::new(rx));
                    if let Some(token) = token {
                        call.metadata_mut().insert("authorization", token.clone());
                    }
                    *open = Some((tx, client.step_stream(call).await?.into_inner()));
                }
                let (tx, responses) = open.as_mut().expect("opened above");
                // A refused send means the server ended the stream: its status is in `responses`.
                let sent = tx.send(request).await.is_ok();
                match responses.message().await? {
                    Some(m) if sent => m.step.ok_or_else(|| Status::internal("a step response without its step")),
                    _ => Err(Status::unavailable("driveline server closed the step stream")),
                }
            };
            round_trips.wait(tokio::time::timeout(*timeout, round_trip)).await.unwrap_or_else(|_| {
                Err(Status::deadline_exceeded(format!("no step response within {:.1} s", timeout.as_secs_f64())))
            })
        });
        if result.is_err() {
            *open = None;
        }
        result
    }
}

/// The status as the Python exception `RpcError(code, message)`; `remote.py` maps it onto the
/// exceptions of the in-process backend.
fn rpc_err(s: &Status) -> PyErr {
    let code = match s.code() {
        Code::Ok => "OK",
        Code::Cancelled => "CANCELLED",
        Code::Unknown => "UNKNOWN",
        Code::InvalidArgument => "INVALID_ARGUMENT",
        Code::DeadlineExceeded => "DEADLINE_EXCEEDED",
        Code::NotFound => "NOT_FOUND",
        Code::AlreadyExists => "ALREADY_EXISTS",
        Code::PermissionDenied => "PERMISSION_DENIED",
        Code::ResourceExhausted => "RESOURCE_EXHAUSTED",
        Code::FailedPrecondition => "FAILED_PRECONDITION",
        Code::Aborted => "ABORTED",
        Code::OutOfRange => "OUT_OF_RANGE",
        Code::Unimplemented => "UNIMPLEMENTED",
        Code::Internal => "INTERNAL",
        Code::Unavailable => "UNAVAILABLE",
        Code::DataLoss => "DATA_LOSS",
        Code::Unauthenticated => "UNAUTHENTICATED",
    };
    // Transport failures carry their cause in the source chain, not the message.
    let message = match std::error::Error::source(s) {
        Some(cause) => format!("{}: {}", s.message(), chain(cause)),
        None => s.message().to_string(),
    };
    RpcError::new_err((code, message))
}

/// An error with its causes, "outer: inner: ...".
fn chain(e: &dyn std::error::Error) -> String {
    let mut text = e.to_string();
    let mut source = e.source();
    while let Some(cause) = source {
        text = format!("{text}: {cause}");
        source = cause.source();
    }
    text
}

fn unavailable(e: impl std::fmt::Display) -> PyErr {
    RpcError::new_err(("UNAVAILABLE", e.to_string()))
}

impl PyStepStream {
    fn same_process(&self) -> PyResult<()> {
        if std::process::id() == self.pid {
            return Ok(());
        }
        Err(RpcError::new_err((
            "FAILED_PRECONDITION",
            format!(
                "this gRPC connection was opened by process {} and does not survive a fork: create the environment in this process",
                self.pid
            ),
        )))
    }
}

#[pymethods]
impl PyStepStream {
    /// Connects to `address` (HOST:PORT) for the batch `batch_id` of `num_envs` instances with
    /// `obs_dim` observation channels. `tls` connects over TLS, trusting `ca_pem` (PEM bytes) or
    /// else the system's roots; `token` is sent as a bearer token; `timeout` [s] bounds the wait
    /// for each step; `info_fields`, if given, are the info columns each step's response carries
    /// (names the server checks), else all of them.
    #[new]
    #[pyo3(signature = (address, batch_id, num_envs, obs_dim, timeout, tls=false, ca_pem=None, token=None, info_fields=None))]
    #[allow(clippy::too_many_arguments)]
    fn new(
        py: Python<'_>,
        address: &str,
        batch_id: String,
        num_envs: usize,
        obs_dim: usize,
        timeout: f64,
        tls: bool,
        ca_pem: Option<Vec<u8>>,
        token: Option<&str>,
        info_fields: Option<Vec<String>>,
    ) -> PyResult<Self> {
        if !(timeout.is_finite() && timeout > 0.0) {
            return Err(PyValueError::new_err(format!("timeout must be a positive number of seconds, got {timeout}")));
        }
        let token = token
            .map(|t| format!("Bearer {t}").parse::<MetadataValue<Ascii>>())
            .transpose()
            .map_err(|_| PyValueError::new_err("the auth token must be printable ASCII"))?;
        let tls = tls.then_some(Tls { ca_pem });
        let rt = Arc::new(tokio::runtime::Builder::new_current_thread().enable_all().build().map_err(unavailable)?);
        let client = py
            .detach(|| rt.block_on(channel::connect(address, tls.as_ref(), Duration::from_secs_f64(timeout))))
            .map_err(|e| match e {
                ConnectError::Address(_) => PyValueError::new_err(e.to_string()),
                ConnectError::Unreachable(_) => unavailable(e),
            })?
            // The limits of the grpcio channel in `remote.py`.
            .max_decoding_message_size(MAX_MESSAGE)
            .max_encoding_message_size(MAX_MESSAGE);
        let keeper = Keeper::start(rt.clone()).map_err(unavailable)?;
        let native = Native {
            _keeper: keeper,
            rt,
            client,
            batch_id,
            token,
            timeout: Duration::from_secs_f64(timeout),
            open: None,
            round_trips: RoundTrips::new(),
            info: info_fields.map(|fields| pb::InfoSelection { fields }),
        };
        let info_cols = native.info.as_ref().map_or(INFO_LEN, |s| s.fields.len());
        Ok(Self { inner: Mutex::new(Some(native)), num_envs, obs_dim, info_cols, pid: std::process::id() })
    }

    /// One step of the batch: `actions` (float32, one per instance) in, and the in-process
    /// `BatchEnv.step` tuple out.
    fn step<'py>(&self, py: Python<'py>, actions: PyReadonlyArray1<'py, f32>) -> PyResult<StepResult<'py>> {
        self.same_process()?;
        let actions = actions.as_slice()?.to_vec();
        let response = py.detach(|| {
            let mut inner = self.inner.lock().unwrap_or_else(PoisonError::into_inner);
            inner.as_mut().map(|native| native.exchange(actions))
        });
        let r = response.ok_or_else(|| unavailable("the step stream is closed"))?.map_err(|s| rpc_err(&s))?;
        let (n, d, k) = (self.num_envs, self.obs_dim, self.info_cols);
        let b = step_outputs(r, n, d, k)
            .map_err(|e| RpcError::new_err(("INTERNAL", format!("malformed step response: {e}"))))?;
        let finals = if b.final_mask.is_empty() {
            None
        } else {
            Some((to_2d(py, b.final_obs, n, d)?, b.final_mask.into_pyarray(py)))
        };
        Ok((
            to_2d(py, b.obs, n, d)?,
            b.reward.into_pyarray(py),
            b.terminated.into_pyarray(py),
            b.truncated.into_pyarray(py),
            to_2d(py, b.info, n, k)?,
            finals,
        ))
    }

    /// Ends the stream and the connection (idempotent; in a forked child it only lets go).
    fn close(&self, py: Python<'_>) {
        if self.same_process().is_err() {
            return;
        }
        let native = self.inner.lock().unwrap_or_else(PoisonError::into_inner).take();
        py.detach(|| drop(native));
    }
}

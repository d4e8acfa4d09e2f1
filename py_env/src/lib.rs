//! `driveline_env._core`: the driveline batch engine and open-loop simulation for Python.
//!
//! A thin adapter: arrays cross as NumPy buffers (no per-instance Python work), the GIL is
//! released while the engine steps, and every library error becomes a Python exception with the
//! library's message (see `error.rs`). Options travel as a JSON object so that the Python
//! package, the gRPC service and the CLI share one parser and one set of error messages.

mod error;
mod stream;

use driveline::batch::{BatchEnv, EnvError, INFO_LEN, StepBuffers, StepOut};
use driveline::input::InputProfile;
use driveline::integrator::Scheme;
use driveline::model::{ModelKind, NX};
use driveline::params::DrivelineParams;
use driveline::sim::{COLUMNS, SimConfig};
use driveline::tasks::{AutoresetMode, INFO_FIELDS, TASK_NAMES, TaskConfig, spec_json};
use numpy::ndarray::Array2;
use numpy::{IntoPyArray, PyArray1, PyArray2, PyArrayMethods, PyReadonlyArray1, ToPyArray};
use pyo3::exceptions::PyValueError;
use pyo3::prelude::*;
use pyo3::types::{PyBytes, PyDict};
use serde_json::Value;

use crate::error::{config_err, env_err, sim_err};

fn parse_json(what: &str, text: &str) -> PyResult<Value> {
    serde_json::from_str(text).map_err(|e| {
        // Python's `json.dumps` writes NaN and ±Infinity, for which JSON has no numbers: name them.
        let line = text.lines().nth(e.line().saturating_sub(1)).unwrap_or("");
        let near = |back: usize| line.get(e.column().saturating_sub(back)..).unwrap_or("");
        let token =
            ["-Infinity", "Infinity", "NaN"].into_iter().find(|t| near(2).starts_with(t) || near(1).starts_with(t));
        let msg = match token {
            Some(t) => format!(
                "{what}: {t} is not a JSON number (line {}, column {}): every number must be finite",
                e.line(),
                e.column()
            ),
            None => format!("{what}: invalid JSON: {e}"),
        };
        PyValueError::new_err(msg)
    })
}

/// A batch of driveline environments of one task, stepped in one call.
#[pyclass(name = "BatchEnv", module = "driveline_env._core")]
struct PyBatchEnv {
    inner: BatchEnv,
    /// The options and thread count it was made with, for `__reduce__` (pickle, `copy`).
    config: String,
    threads: Option<usize>,
    /// Reused output buffers of `step1`.
    single: StepBuffers,
    /// Output arrays of `step`, written again once Python has let go of them.
    outputs: StepArrays,
}

/// Arrays that earlier calls handed to Python, written again by a later call once nothing but
/// this pool refers to them (reference count 1). A step then allocates nothing and writes into
/// memory that is already mapped and warm. An array still referenced anywhere (a variable, a
/// view such as an info column, a buffer export, a tensor made from it) is never reused, so no
/// caller ever sees an array it holds change.
struct Recycled<T> {
    arrays: Vec<Py<T>>,
}

impl<T> Default for Recycled<T> {
    fn default() -> Self {
        Self { arrays: Vec::new() }
    }
}

impl<T> Recycled<T> {
    /// Arrays kept per kind: the caller's current and previous results, and one to write.
    const KEEP: usize = 3;

    /// An array that only this pool refers to, or a new one from `make` (then kept).
    fn take<'py>(&mut self, py: Python<'py>, make: impl FnOnce() -> Bound<'py, T>) -> Bound<'py, T> {
        if let Some(free) = self.arrays.iter().find(|a| references(a) == 1) {
            return free.bind(py).clone();
        }
        let new = make();
        if self.arrays.len() >= Self::KEEP {
            // Let go of one the caller still holds (it stays alive with the caller), else the oldest.
            let i = self.arrays.iter().position(|a| references(a) > 1).unwrap_or(0);
            self.arrays.remove(i);
        }
        self.arrays.push(new.clone().unbind());
        new
    }
}

/// The references to `a`, this pool's included (read with the GIL held, which `take`'s `py` proves).
fn references<T>(a: &Py<T>) -> isize {
    // SAFETY: `a` is a live object (the pool holds a reference to it).
    unsafe { pyo3::ffi::Py_REFCNT(a.as_ptr()) }
}

/// The recycled output arrays of [`PyBatchEnv::step`], one pool per output.
#[derive(Default)]
struct StepArrays {
    obs: Recycled<PyArray2<f32>>,
    reward: Recycled<PyArray1<f64>>,
    terminated: Recycled<PyArray1<bool>>,
    truncated: Recycled<PyArray1<bool>>,
    info: Recycled<PyArray2<f64>>,
}

type Step1Result<'py> = (Bound<'py, PyArray1<f32>>, f64, bool, bool, Vec<f64>);

pub(crate) type StepResult<'py> = (
    Bound<'py, PyArray2<f32>>,
    Bound<'py, PyArray1<f64>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray1<bool>>,
    Bound<'py, PyArray2<f64>>,
    Option<(Bound<'py, PyArray2<f32>>, Bound<'py, PyArray1<bool>>)>,
);

/// The error of a call on a batch that another thread's call is still using: `reset`, `step` and
/// the state calls release the GIL while they run, so two threads' calls can meet (PyO3's own
/// message, "Already borrowed", does not say why).
fn busy(e: impl std::fmt::Display) -> PyErr {
    pyo3::exceptions::PyRuntimeError::new_err(format!(
        "this batch is in use by another thread's call ({e}): calls on one batch cannot overlap; give each thread its own env"
    ))
}

#[pymethods]
impl PyBatchEnv {
    #[new]
    #[pyo3(signature = (task, num_envs, seed=None, config="{}", threads=None))]
    fn new(task: &str, num_envs: i64, seed: Option<u64>, config: &str, threads: Option<i64>) -> PyResult<Self> {
        // Signed, so that a negative count is a ValueError that says so, not an OverflowError.
        let num_envs = usize::try_from(num_envs)
            .map_err(|_| PyValueError::new_err(format!("num_envs must be at least 1, got {num_envs}")))?;
        let threads = threads.map(|t| usize::try_from(t).map_err(|_| env_err(EnvError::Threads(t)))).transpose()?;
        let options = parse_json("config", config)?;
        let inner = BatchEnv::new(task, num_envs, seed, &options, threads).map_err(env_err)?;
        let (config, single, outputs) = (config.to_owned(), StepBuffers::default(), StepArrays::default());
        Ok(Self { inner, config, threads, single, outputs })
    }

    /// Pickling and `copy.deepcopy`: a new batch of the same task, options, size and thread
    /// count, restored from this one's snapshot, so it continues bit-exactly and on its own.
    fn __reduce__<'py>(slf: &Bound<'py, Self>) -> PyResult<(Bound<'py, PyAny>, Bound<'py, PyAny>)> {
        let (py, this) = (slf.py(), Self::get(slf)?);
        let env = &this.inner;
        let state = PyBytes::new(py, &py.detach(|| env.snapshot()));
        let args = (env.config().task.name(), env.num_envs(), this.config.as_str(), this.threads, state);
        Ok((slf.get_type().getattr("_from_state")?, args.into_pyobject(py)?.into_any()))
    }

    /// The batch `__reduce__` describes (a class method, so that pickle finds it by name).
    #[classmethod]
    fn _from_state(
        _cls: &Bound<'_, pyo3::types::PyType>,
        py: Python<'_>,
        task: &str,
        num_envs: i64,
        config: &str,
        threads: Option<i64>,
        state: &[u8],
    ) -> PyResult<Self> {
        let mut this = Self::new(task, num_envs, None, config, threads)?;
        let env = &mut this.inner;
        py.detach(|| env.restore(state)).map_err(env_err)?;
        Ok(this)
    }

    /// Resets the masked instances (all if `mask` is None), reseeding them from `seeds` if given;
    /// returns every instance's observation, shape (num_envs, obs_dim), float32.
    #[pyo3(signature = (seeds=None, mask=None))]
    fn reset<'py>(
        slf: &Bound<'py, Self>,
        seeds: Option<PyReadonlyArray1<'py, u64>>,
        mask: Option<PyReadonlyArray1<'py, bool>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let (py, mut this) = (slf.py(), Self::get_mut(slf)?);
        let this = &mut *this;
        let (n, d) = (this.inner.num_envs(), this.inner.obs_dim());
        let seeds = seeds.as_ref().map(|s| s.as_slice()).transpose()?;
        let mask = mask.as_ref().map(|m| m.as_slice()).transpose()?;
        let mut obs = vec![0.0f32; n * d];
        let env = &mut this.inner;
        py.detach(|| env.reset(seeds, mask, &mut obs)).map_err(env_err)?;
        to_2d(py, obs, n, d)
    }

    /// Steps every instance with `actions` (float32, one per instance, in [-1, 1]; clipped);
    /// returns (obs, reward, terminated, truncated, info[num_envs, len(info_names)],
    /// (final_obs, final_mask) in same-step autoreset mode on a step in which an instance ended,
    /// else None; as the gRPC backend, whose responses carry them only then).
    fn step<'py>(slf: &Bound<'py, Self>, actions: PyReadonlyArray1<'py, f32>) -> PyResult<StepResult<'py>> {
        let (py, mut this) = (slf.py(), Self::get_mut(slf)?);
        let this = &mut *this;
        let (n, d) = (this.inner.num_envs(), this.inner.obs_dim());
        let actions = actions.as_slice()?;
        let out = &mut this.outputs;
        let obs = out.obs.take(py, || PyArray2::zeros(py, [n, d], false));
        let reward = out.reward.take(py, || PyArray1::zeros(py, n, false));
        let terminated = out.terminated.take(py, || PyArray1::zeros(py, n, false));
        let truncated = out.truncated.take(py, || PyArray1::zeros(py, n, false));
        let info = out.info.take(py, || PyArray2::zeros(py, [n, INFO_LEN], false));
        // Same-step autoreset writes only the rows of the instances that ended: fresh zeroed arrays.
        let same_step = this.inner.config().autoreset_mode == AutoresetMode::SameStep;
        let mut final_obs = if same_step { vec![0.0f32; n * d] } else { Vec::new() };
        let mut final_mask = if same_step { vec![false; n] } else { Vec::new() };
        let env = &mut this.inner;
        // SAFETY: each array is new or held by its pool alone (see `Recycled::take`), C-contiguous
        // and of the step's shape, and no other borrow of it exists, so nothing else reads or
        // writes it while the step does. The step writes every element of these five.
        let buffers = unsafe {
            StepOut {
                obs: obs.as_slice_mut()?,
                reward: reward.as_slice_mut()?,
                terminated: terminated.as_slice_mut()?,
                truncated: truncated.as_slice_mut()?,
                info: info.as_slice_mut()?,
                final_obs: same_step.then_some((&mut final_obs[..], &mut final_mask[..])),
            }
        };
        py.detach(|| env.step(actions, buffers)).map_err(env_err)?;
        let ended = final_mask.contains(&true);
        let finals = if ended { Some((to_2d(py, final_obs, n, d)?, final_mask.into_pyarray(py))) } else { None };
        Ok((obs, reward, terminated, truncated, info, finals))
    }

    /// Steps a batch of one instance with the scalar `action`; returns (obs[obs_dim], reward,
    /// terminated, truncated, info as a list): the single-environment path, without the
    /// batch arrays' allocations.
    fn step1<'py>(slf: &Bound<'py, Self>, action: f32) -> PyResult<Step1Result<'py>> {
        let (py, mut this) = (slf.py(), Self::get_mut(slf)?);
        let this = &mut *this;
        if this.inner.num_envs() != 1 {
            return Err(PyValueError::new_err(format!(
                "step1 needs a batch of one instance, this one has {}",
                this.inner.num_envs()
            )));
        }
        let env = &mut this.inner;
        let b = &mut this.single;
        if b.reward.len() != 1 || b.obs.len() != env.obs_dim() {
            *b = StepBuffers::for_env(env);
        }
        env.step(&[action], b.out()).map_err(env_err)?;
        Ok((b.obs.to_pyarray(py), b.reward[0], b.terminated[0], b.truncated[0], b.info.clone()))
    }

    /// True plant state of every instance, shape (num_envs, 7): clutch, backlash, shaft twist
    /// [rad]; engine, transmission, coupling, wheel speed [rad/s].
    fn plant_state<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyArray2<f64>>> {
        let (py, this) = (slf.py(), Self::get(slf)?);
        let n = this.inner.num_envs();
        let mut out = Vec::with_capacity(n * NX);
        for i in 0..n {
            out.extend(this.inner.state_of(i).iter().flat_map(|x| x.iter().copied()));
        }
        to_2d(py, out, n, NX)
    }

    /// The batch's complete state (plant, RNGs, clocks, scenarios, actuator and compensator
    /// memory, last observations) as bytes, for `set_state` on a batch of the same task,
    /// options and size.
    fn get_state<'py>(slf: &Bound<'py, Self>) -> PyResult<Bound<'py, PyBytes>> {
        let (py, this) = (slf.py(), Self::get(slf)?);
        let env = &this.inner;
        let bytes = py.detach(|| env.snapshot());
        Ok(PyBytes::new(py, &bytes))
    }

    /// Restores a `get_state` snapshot bit-exactly; a snapshot of another configuration or a
    /// corrupt one raises ValueError and leaves the batch unchanged.
    fn set_state(slf: &Bound<'_, Self>, state: &[u8]) -> PyResult<()> {
        let (py, mut this) = (slf.py(), Self::get_mut(slf)?);
        let env = &mut this.inner;
        py.detach(|| env.restore(state)).map_err(env_err)
    }

    /// Copies instance `sources[k]` of `source` (this batch if None) into instance `into[k]` of
    /// this batch, bit-exactly and in memory (`sources` may hold one index for every target); the
    /// source must be a batch of the same task and resolved configuration. Returns every
    /// instance's observation, shape (num_envs, obs_dim). An error changes nothing.
    #[pyo3(signature = (sources, into, source=None))]
    fn fork<'py>(
        slf: &Bound<'py, Self>,
        sources: PyReadonlyArray1<'py, u64>,
        into: PyReadonlyArray1<'py, u64>,
        source: Option<&Bound<'py, Self>>,
    ) -> PyResult<Bound<'py, PyArray2<f32>>> {
        let py = slf.py();
        let index = |a: &[u64]| a.iter().map(|&i| usize::try_from(i).unwrap_or(usize::MAX)).collect::<Vec<_>>();
        let (sources, into) = (index(sources.as_slice()?), index(into.as_slice()?));
        // A source batch other than this one is read under its own borrow, before this one is
        // borrowed to be written.
        let images = match source.filter(|s| !s.is(slf)) {
            Some(src) => {
                let src = Self::get(src)?;
                let env = &src.inner;
                Some(py.detach(|| env.images(&sources)).map_err(env_err)?)
            }
            None => None,
        };
        let mut this = Self::get_mut(slf)?;
        let env = &mut this.inner;
        py.detach(|| match &images {
            Some(images) => env.apply(images, &into),
            None => env.fork(None, &sources, &into),
        })
        .map_err(env_err)?;
        let (n, d) = (env.num_envs(), env.obs_dim());
        to_2d(py, env.observations().to_vec(), n, d)
    }

    #[getter]
    fn num_envs(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(Self::get(slf)?.inner.num_envs())
    }

    #[getter]
    fn obs_dim(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(Self::get(slf)?.inner.obs_dim())
    }

    #[getter]
    fn threads(slf: &Bound<'_, Self>) -> PyResult<usize> {
        Ok(Self::get(slf)?.inner.threads())
    }

    #[getter]
    fn task(slf: &Bound<'_, Self>) -> PyResult<&'static str> {
        Ok(Self::get(slf)?.inner.config().task.name())
    }

    /// The resolved configuration as JSON.
    #[getter]
    fn config(slf: &Bound<'_, Self>) -> PyResult<String> {
        Ok(Self::get(slf)?.inner.config().to_json().to_string())
    }

    /// The task's specification (observation and action spaces, info fields, configuration) as JSON.
    #[getter]
    fn spec(slf: &Bound<'_, Self>) -> PyResult<String> {
        Ok(spec_json(Self::get(slf)?.inner.config()).to_string())
    }

    /// The names of the info columns `step` returns: all of them, in the spec's order (the gRPC
    /// backend's batches may carry a selection).
    #[getter]
    fn info_fields(_slf: &Bound<'_, Self>) -> Vec<&'static str> {
        info_names()
    }

    fn __repr__(slf: &Bound<'_, Self>) -> PyResult<String> {
        let this = Self::get(slf)?;
        let env = &this.inner;
        Ok(format!(
            "BatchEnv(task={:?}, num_envs={}, threads={})",
            env.config().task.name(),
            env.num_envs(),
            env.threads()
        ))
    }
}

impl PyBatchEnv {
    /// The batch to read, or [`busy`]'s error while another thread's call changes it.
    fn get<'py>(slf: &Bound<'py, Self>) -> PyResult<PyRef<'py, Self>> {
        slf.try_borrow().map_err(busy)
    }

    /// The batch to change, or [`busy`]'s error while another thread's call has it.
    fn get_mut<'py>(slf: &Bound<'py, Self>) -> PyResult<PyRefMut<'py, Self>> {
        slf.try_borrow_mut().map_err(busy)
    }
}

pub(crate) fn to_2d<T: numpy::Element>(
    py: Python<'_>,
    v: Vec<T>,
    rows: usize,
    cols: usize,
) -> PyResult<Bound<'_, PyArray2<T>>> {
    let a = Array2::from_shape_vec((rows, cols), v).map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(a.into_pyarray(py))
}

/// Names of the registered tasks.
#[pyfunction]
fn tasks() -> Vec<&'static str> {
    TASK_NAMES.to_vec()
}

/// The specification of `task` under the JSON options `config`, as JSON.
#[pyfunction]
#[pyo3(signature = (task, config="{}"))]
fn task_spec(task: &str, config: &str) -> PyResult<String> {
    let cfg = TaskConfig::from_json(task, &parse_json("config", config)?).map_err(config_err)?;
    Ok(spec_json(&cfg).to_string())
}

/// The JSON options `config` of `task`, validated by the engine's parser, as an encoded proto
/// `BatchConfig` (the gRPC backend's request: one validator for both backends).
#[pyfunction]
fn config_proto<'py>(py: Python<'py>, task: &str, config: &str) -> PyResult<Bound<'py, PyBytes>> {
    let bytes = driveline::service::options_proto_bytes(task, &parse_json("config", config)?).map_err(config_err)?;
    Ok(PyBytes::new(py, &bytes))
}

/// The columns of the info fields `names` (each known, at most once; `ValueError` otherwise).
#[pyfunction]
fn info_columns(names: Vec<String>) -> PyResult<Vec<usize>> {
    driveline::tasks::info_selection(&names).map_err(PyValueError::new_err)
}

/// Names of the info columns returned by `BatchEnv.step`.
#[pyfunction]
fn info_names() -> Vec<&'static str> {
    INFO_FIELDS.iter().map(|f| f.0).collect()
}

/// The effective parameter set (paper preset with `overrides` applied) as a dict, validated.
#[pyfunction]
#[pyo3(signature = (overrides="{}"))]
fn params<'py>(py: Python<'py>, overrides: &str) -> PyResult<Bound<'py, PyDict>> {
    let p = params_from_json(overrides)?;
    let d = PyDict::new(py);
    for spec in driveline::params::PARAM_SPECS {
        d.set_item(spec.name, p.get(spec.name))?;
    }
    Ok(d)
}

fn params_from_json(text: &str) -> PyResult<DrivelineParams> {
    let v = parse_json("params", text)?;
    let mut p = DrivelineParams::default();
    let map = v.as_object().ok_or_else(|| PyValueError::new_err("params must be a dict of NAME: value"))?;
    for (name, val) in map {
        let x =
            val.as_f64().ok_or_else(|| PyValueError::new_err(format!("parameter {name}: `{val}` is not a number")))?;
        p.set(name, x).map_err(|e| PyValueError::new_err(e.to_string()))?;
    }
    Ok(p)
}

/// Open-loop simulation from rest (the CLI's `driveline simulate`). `input` is a JSON object:
/// `{"kind": "step"|"ramp"|"filtered"|"table"|"constant", ...}`; returns {column: float64 array}.
// One argument per Python keyword argument of `driveline_env.simulate`.
#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(signature = (input, duration=driveline::sim::DEFAULT_DURATION, rate=driveline::sim::DEFAULT_RATE, linear=false, params="{}", scheme="exact", substep=None, compensator=false, omega_b=None, torque_limits=None))]
fn simulate<'py>(
    py: Python<'py>,
    input: &str,
    duration: f64,
    rate: f64,
    linear: bool,
    params: &str,
    scheme: &str,
    substep: Option<f64>,
    compensator: bool,
    omega_b: Option<f64>,
    torque_limits: Option<(f64, f64)>,
) -> PyResult<Bound<'py, PyDict>> {
    let profile = input_from_json(&parse_json("input", input)?)?;
    let scheme = match scheme {
        "exact" => Scheme::Exact { substep: substep.unwrap_or(1e-3) },
        "exact-no-events" => Scheme::ExactNoEvents { substep: substep.unwrap_or(1e-3) },
        "rk4" => Scheme::Rk4 { substep: substep.unwrap_or(1e-4) },
        other => {
            return Err(PyValueError::new_err(format!("scheme must be exact, exact-no-events or rk4, got {other:?}")));
        }
    };
    let cfg = SimConfig {
        params: params_from_json(params)?,
        kind: if linear { ModelKind::Linear } else { ModelKind::Nonlinear },
        duration,
        rate,
        scheme,
        initial: None,
        compensator: compensator_config(compensator, omega_b, torque_limits)?,
        torque_limits,
    };
    let traj = py.detach(|| driveline::sim::simulate(&cfg, &profile)).map_err(sim_err)?;
    let d = PyDict::new(py);
    for (name, _) in COLUMNS {
        d.set_item(*name, traj.column(name).unwrap_or_default().into_pyarray(py))?;
    }
    Ok(d)
}

/// The compensator of `simulate(compensator=True, omega_b=..., torque_limits=...)`.
fn compensator_config(
    on: bool,
    omega_b: Option<f64>,
    limits: Option<(f64, f64)>,
) -> PyResult<Option<driveline::compensator::CompensatorConfig>> {
    use driveline::compensator::CompensatorConfig;
    if !on {
        if omega_b.is_some() {
            return Err(PyValueError::new_err("omega_b= needs compensator=True"));
        }
        return Ok(None);
    }
    let d = CompensatorConfig::default();
    CompensatorConfig::new(omega_b.unwrap_or(d.omega_b), limits.unwrap_or(d.limits))
        .map(Some)
        .map_err(|e| PyValueError::new_err(e.to_string()))
}

fn input_from_json(v: &Value) -> PyResult<InputProfile> {
    let bad = |m: String| PyValueError::new_err(format!("input: {m}"));
    let get = |k: &str| v.get(k).and_then(Value::as_f64);
    let need = |k: &str| get(k).ok_or_else(|| bad(format!("missing number `{k}`")));
    let kind = v.get("kind").and_then(Value::as_str).ok_or_else(|| bad("missing `kind`".into()))?;
    let from = get("from").unwrap_or(0.0);
    let onset = get("onset").unwrap_or(0.0);
    let profile = match kind {
        "constant" => InputProfile::Constant(need("value")?),
        "step" => InputProfile::Step { from, to: need("to")?, onset },
        "ramp" => InputProfile::Ramp { from, to: need("to")?, onset, duration: need("duration")? },
        "filtered" => {
            InputProfile::Filtered { from, to: need("to")?, onset, zeta: need("zeta")?, omega_n: need("omega_n")? }
        }
        "table" => {
            let rows = v.get("rows").and_then(Value::as_array).ok_or_else(|| bad("missing `rows`".into()))?;
            let mut out = Vec::with_capacity(rows.len());
            for (i, r) in rows.iter().enumerate() {
                let pair = r.as_array().filter(|a| a.len() == 2).and_then(|a| Some((a[0].as_f64()?, a[1].as_f64()?)));
                out.push(pair.ok_or_else(|| bad(format!("row {i}: expected [t, te]")))?);
            }
            InputProfile::Table(out)
        }
        "csv" => {
            let path = v.get("path").and_then(Value::as_str).ok_or_else(|| bad("missing `path`".into()))?;
            InputProfile::from_csv_file(std::path::Path::new(path)).map_err(|e| PyValueError::new_err(e.to_string()))?
        }
        other => return Err(bad(format!("unknown kind `{other}`"))),
    };
    profile.validate().map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok(profile)
}

/// Real and imaginary parts of a complex vector.
type ComplexParts<'py> = (Bound<'py, PyArray1<f64>>, Bound<'py, PyArray1<f64>>);

/// Real and imaginary parts of a complex matrix.
type ComplexMatrix<'py> = (Bound<'py, PyArray2<f64>>, Bound<'py, PyArray2<f64>>);

/// Frequency response `Y/U` at `omegas` [rad/s] from records sampled at `fs` [Hz]; returns
/// (real parts, imaginary parts).
#[pyfunction]
#[pyo3(signature = (u, y, fs, omegas, nfft=driveline::ident::DEFAULT_NFFT, method="difference"))]
fn frf<'py>(
    py: Python<'py>,
    u: PyReadonlyArray1<'py, f64>,
    y: PyReadonlyArray1<'py, f64>,
    fs: f64,
    omegas: PyReadonlyArray1<'py, f64>,
    nfft: usize,
    method: &str,
) -> PyResult<ComplexParts<'py>> {
    let method = driveline::ident::FrfMethod::parse(method).ok_or_else(|| {
        PyValueError::new_err(format!("method must be \"difference\" or \"paper_hann\", got {method:?}"))
    })?;
    let (u, y, w) = (u.as_slice()?, y.as_slice()?, omegas.as_slice()?);
    let g = py
        .detach(|| driveline::ident::frf(u, y, fs, w, nfft, method))
        .map_err(|e| PyValueError::new_err(e.to_string()))?;
    Ok((
        g.iter().map(|c| c.re).collect::<Vec<_>>().into_pyarray(py),
        g.iter().map(|c| c.im).collect::<Vec<_>>().into_pyarray(py),
    ))
}

/// Template size in `plane` ("complex" or "nichols"): (hull area, covering radius, centre x, centre y).
#[pyfunction]
#[pyo3(signature = (re, im, plane="complex"))]
fn template_metrics(
    re: PyReadonlyArray1<'_, f64>,
    im: PyReadonlyArray1<'_, f64>,
    plane: &str,
) -> PyResult<(f64, f64, f64, f64)> {
    use driveline::templates::{Plane, hull_area, min_enclosing_circle, to_plane};
    let plane = Plane::parse(plane)
        .ok_or_else(|| PyValueError::new_err(format!("plane must be \"complex\" or \"nichols\", got {plane:?}")))?;
    let (re, im) = (re.as_slice()?, im.as_slice()?);
    if re.len() != im.len() {
        return Err(PyValueError::new_err(format!("re and im lengths differ: {} and {}", re.len(), im.len())));
    }
    if re.iter().chain(im).any(|v| !v.is_finite()) {
        return Err(PyValueError::new_err("template points must be finite"));
    }
    let pts: Vec<_> = re.iter().zip(im).map(|(a, b)| nalgebra::Complex::new(*a, *b)).collect();
    let xy = to_plane(&pts, plane);
    let (cx, cy, r) =
        min_enclosing_circle(&xy).ok_or_else(|| PyValueError::new_err("a template needs at least one point"))?;
    Ok((hull_area(&xy), r, cx, cy))
}

/// Exact FRFs of the linear twin over a parameter grid: `ranges` is a JSON object
/// `{name: [low, high]}` of factors; returns (real, imaginary) parts, shape (plants, frequencies).
#[pyfunction]
#[pyo3(signature = (omegas, ranges="{}", levels=3, params="{}", output="wheel_speed"))]
fn parametric_frf<'py>(
    py: Python<'py>,
    omegas: PyReadonlyArray1<'py, f64>,
    ranges: &str,
    levels: usize,
    params: &str,
    output: &str,
) -> PyResult<ComplexMatrix<'py>> {
    let base = params_from_json(params)?;
    let output = driveline::templates::Output::parse(output).ok_or_else(|| {
        PyValueError::new_err(format!("output must be wheel_speed, vehicle_speed or accel, got {output:?}"))
    })?;
    let v = parse_json("ranges", ranges)?;
    let map = v.as_object().ok_or_else(|| PyValueError::new_err("ranges must be a dict of NAME: [low, high]"))?;
    let mut list = Vec::new();
    for (name, r) in map {
        let pair = r.as_array().filter(|a| a.len() == 2).and_then(|a| Some((a[0].as_f64()?, a[1].as_f64()?)));
        let (lo, hi) = pair.ok_or_else(|| PyValueError::new_err(format!("ranges: {name}: expected [low, high]")))?;
        list.push((name.as_str(), lo, hi));
    }
    let w = omegas.as_slice()?;
    let set = py
        .detach(|| driveline::templates::parametric_responses(&base, &list, levels, w, output))
        .map_err(PyValueError::new_err)?;
    complex_matrix(py, &set, w.len())
}

/// `[row][column]` complex values as (real, imaginary) arrays of shape (rows, `cols`).
fn complex_matrix<'py>(
    py: Python<'py>,
    set: &[Vec<nalgebra::Complex<f64>>],
    cols: usize,
) -> PyResult<ComplexMatrix<'py>> {
    let re: Vec<f64> = set.iter().flat_map(|r| r.iter().map(|c| c.re)).collect();
    let im: Vec<f64> = set.iter().flat_map(|r| r.iter().map(|c| c.im)).collect();
    Ok((to_2d(py, re, set.len(), cols)?, to_2d(py, im, set.len(), cols)?))
}

/// The paper's input grid: `levels³` tuples (amplitude [N·m], ζ, ωn [rad/s]).
#[pyfunction]
#[pyo3(signature = (levels=3))]
fn paper_inputs(levels: usize) -> PyResult<Vec<(f64, f64, f64)>> {
    if levels == 0 || levels > 100 {
        return Err(PyValueError::new_err(format!("levels must be in 1..=100, got {levels}")));
    }
    Ok(driveline::templates::paper_inputs(levels))
}

/// Identified FRFs command → `output` for each input `(amplitude, ζ, ωn)` (filtered steps from
/// rest), in parallel; returns (real, imaginary) parts, shape (inputs, frequencies).
// One argument per keyword of `driveline_env.ident.identified_templates`.
#[allow(clippy::too_many_arguments)]
#[pyfunction]
#[pyo3(signature = (omegas, inputs, linear=false, compensator=false, omega_b=None, params="{}", output="wheel_speed", fs=driveline::templates::DEFAULT_FS, samples=driveline::templates::DEFAULT_SAMPLES, nfft=driveline::ident::DEFAULT_NFFT, method="difference", torque_limits=None))]
fn identified_frf<'py>(
    py: Python<'py>,
    omegas: PyReadonlyArray1<'py, f64>,
    inputs: Vec<(f64, f64, f64)>,
    linear: bool,
    compensator: bool,
    omega_b: Option<f64>,
    params: &str,
    output: &str,
    fs: f64,
    samples: usize,
    nfft: usize,
    method: &str,
    torque_limits: Option<(f64, f64)>,
) -> PyResult<ComplexMatrix<'py>> {
    use driveline::templates::{IdentSettings, Output};
    let base = params_from_json(params)?;
    let output = Output::parse(output).ok_or_else(|| {
        PyValueError::new_err(format!("output must be wheel_speed, vehicle_speed or accel, got {output:?}"))
    })?;
    let method = driveline::ident::FrfMethod::parse(method).ok_or_else(|| {
        PyValueError::new_err(format!("method must be \"difference\" or \"paper_hann\", got {method:?}"))
    })?;
    if linear && compensator {
        return Err(PyValueError::new_err("the compensator drives the nonlinear plant: linear=True excludes it"));
    }
    if inputs.is_empty() || inputs.len() > 100_000 {
        return Err(PyValueError::new_err(format!("need 1..=100000 inputs, got {}", inputs.len())));
    }
    let comp = compensator_config(compensator, omega_b, torque_limits)?;
    let settings = IdentSettings { fs, samples, nfft, method, output, torque_limits };
    let kind = if linear { ModelKind::Linear } else { ModelKind::Nonlinear };
    let w = omegas.as_slice()?;
    let set = py
        .detach(|| driveline::templates::identified_responses(&base, kind, comp, &inputs, w, &settings))
        .map_err(PyValueError::new_err)?;
    complex_matrix(py, &set, w.len())
}

/// The linearised twin at rest, `dx/dt = A x + b·te` (drag linearised at zero speed), the output rows
/// of the measured signals, and the rigid driveline: {"A", "b", "c_accel", "rigid": {...}, "tr", "rw"}.
#[pyfunction]
#[pyo3(signature = (params="{}"))]
fn linear_model<'py>(py: Python<'py>, params: &str) -> PyResult<Bound<'py, PyDict>> {
    use driveline::linear::StateSpace;
    use driveline::model::{Driveline, NX, State, idx};
    let p = params_from_json(params)?;
    let model = Driveline::new(p, ModelKind::Linear).map_err(|e| PyValueError::new_err(e.to_string()))?;
    let ss = StateSpace::linearise(&model, &State::zeros());
    let a: Vec<f64> = (0..NX).flat_map(|i| (0..NX).map(move |j| ss.a[(i, j)])).collect();
    let d = PyDict::new(py);
    d.set_item("A", to_2d(py, a, NX, NX)?)?;
    d.set_item("b", ss.b.as_slice().to_vec().into_pyarray(py))?;
    // Acceleration is rw times the wheel-speed row of A (te does not reach it directly).
    let c_accel: Vec<f64> = (0..NX).map(|j| p.rw * ss.a[(idx::WHEEL_SPEED, j)]).collect();
    d.set_item("c_accel", c_accel.into_pyarray(py))?;
    let r = driveline::rigid::RigidDriveline::of(&model);
    let rigid = PyDict::new(py);
    rigid.set_item("inertia", r.inertia)?;
    rigid.set_item("damping", r.damping)?;
    rigid.set_item("drag", r.drag)?;
    d.set_item("rigid", rigid)?;
    d.set_item("tr", p.tr)?;
    d.set_item("rw", p.rw)?;
    d.set_item("state_names", driveline::tasks::STATE_CHANNELS.iter().map(|c| c.name).collect::<Vec<_>>())?;
    Ok(d)
}

/// One dict per row of `info` (N × len(names)) keyed by `names`: the per-instance info dicts of
/// the stable-baselines3 `VecEnv`, built here because in Python they cost ~2 µs per instance.
#[pyfunction]
fn info_dicts<'py>(
    py: Python<'py>,
    info: numpy::PyReadonlyArray2<'py, f64>,
    names: Vec<String>,
) -> PyResult<Vec<Bound<'py, PyDict>>> {
    let view = info.as_array();
    if view.ncols() != names.len() {
        return Err(PyValueError::new_err(format!("info has {} columns for {} names", view.ncols(), names.len())));
    }
    let keys: Vec<_> = names.iter().map(|n| pyo3::types::PyString::intern(py, n)).collect();
    // Every row's dict is a copy of one holding all the keys: a copy clones the key table at
    // its final size, so filling in the values neither rehashes nor grows it.
    let template = PyDict::new(py);
    for k in &keys {
        template.set_item(k, py.None())?;
    }
    view.rows()
        .into_iter()
        .map(|row| {
            let d = template.copy()?;
            for (k, v) in keys.iter().zip(row.iter()) {
                d.set_item(k, *v)?;
            }
            Ok(d)
        })
        .collect()
}

#[pymodule]
fn _core(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyBatchEnv>()?;
    m.add_class::<stream::PyStepStream>()?;
    m.add("RpcError", m.py().get_type::<stream::RpcError>())?;
    m.add_function(wrap_pyfunction!(tasks, m)?)?;
    m.add_function(wrap_pyfunction!(task_spec, m)?)?;
    m.add_function(wrap_pyfunction!(config_proto, m)?)?;
    m.add_function(wrap_pyfunction!(info_columns, m)?)?;
    m.add_function(wrap_pyfunction!(info_names, m)?)?;
    m.add_function(wrap_pyfunction!(info_dicts, m)?)?;
    m.add_function(wrap_pyfunction!(params, m)?)?;
    m.add_function(wrap_pyfunction!(simulate, m)?)?;
    m.add_function(wrap_pyfunction!(frf, m)?)?;
    m.add_function(wrap_pyfunction!(template_metrics, m)?)?;
    m.add_function(wrap_pyfunction!(parametric_frf, m)?)?;
    m.add_function(wrap_pyfunction!(paper_inputs, m)?)?;
    m.add_function(wrap_pyfunction!(identified_frf, m)?)?;
    m.add_function(wrap_pyfunction!(linear_model, m)?)?;
    m.add("DEFAULT_OMEGA_B", driveline::compensator::DEFAULT_OMEGA_B)?;
    m.add("DEFAULT_DURATION", driveline::sim::DEFAULT_DURATION)?;
    m.add("DEFAULT_RATE", driveline::sim::DEFAULT_RATE)?;
    m.add("DEFAULT_NFFT", driveline::ident::DEFAULT_NFFT)?;
    m.add("DEFAULT_FS", driveline::templates::DEFAULT_FS)?;
    m.add("DEFAULT_SAMPLES", driveline::templates::DEFAULT_SAMPLES)?;
    m.add("TORQUE_LIMITS", driveline::tasks::TORQUE_LIMITS)?;
    m.add("STATE_NAMES", driveline::tasks::STATE_CHANNELS.iter().map(|c| c.name).collect::<Vec<_>>())?;
    m.add("COLUMNS", COLUMNS.iter().map(|c| c.0).collect::<Vec<_>>())?;
    m.add("OPTION_NAMES", driveline::tasks::OPTION_NAMES.to_vec())?;
    Ok(())
}

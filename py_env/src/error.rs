//! The one mapping from library errors to Python exceptions: bad input is a `ValueError`, a call
//! out of order a `RuntimeError`, both with the library's message.

use driveline::batch::EnvError;
use driveline::error::SimError;
use driveline::tasks::ConfigError;
use pyo3::PyErr;
use pyo3::exceptions::{PyRuntimeError, PyValueError};

pub fn env_err(e: EnvError) -> PyErr {
    match e {
        EnvError::NotReset | EnvError::NeedsReset(_) => PyRuntimeError::new_err(e.to_string()),
        EnvError::Config(_)
        | EnvError::Shape { .. }
        | EnvError::NonFiniteAction { .. }
        | EnvError::NumEnvs(_)
        | EnvError::Threads(_)
        | EnvError::Snapshot(_)
        | EnvError::Fork(_) => PyValueError::new_err(e.to_string()),
    }
}

pub fn config_err(e: ConfigError) -> PyErr {
    PyValueError::new_err(e.to_string())
}

pub fn sim_err(e: SimError) -> PyErr {
    match e {
        SimError::Diverged { .. } => PyRuntimeError::new_err(e.to_string()),
        _ => PyValueError::new_err(e.to_string()),
    }
}

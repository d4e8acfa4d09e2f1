//! The one mapping from library errors to gRPC status codes, with the library's message.

use tonic::Status;

use crate::batch::{EnvError, MAX_ENVS};
use crate::error::SimError;
use crate::tasks::ConfigError;

pub fn env_status(e: EnvError) -> Status {
    match &e {
        EnvError::Config(_)
        | EnvError::Shape { .. }
        | EnvError::NonFiniteAction { .. }
        | EnvError::Snapshot(_)
        | EnvError::Fork(_)
        | EnvError::Threads(_) => Status::invalid_argument(e.to_string()),
        EnvError::NumEnvs(n) if *n > MAX_ENVS => Status::resource_exhausted(e.to_string()),
        EnvError::NumEnvs(_) => Status::invalid_argument(e.to_string()),
        EnvError::NotReset | EnvError::NeedsReset(_) => Status::failed_precondition(e.to_string()),
    }
}

pub fn config_status(e: ConfigError) -> Status {
    Status::invalid_argument(e.to_string())
}

pub fn sim_status(e: SimError) -> Status {
    match e {
        SimError::Diverged { .. } => Status::internal(e.to_string()),
        _ => Status::invalid_argument(e.to_string()),
    }
}

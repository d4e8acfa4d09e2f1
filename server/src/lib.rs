//! Four-inertia nonlinear automotive driveline (Abass & Shenton, ISMS 2010): plant, linear twin,
//! integrators and the open-loop simulation runner.
//!
//! `DrivelineParams → Driveline (nonlinear | linear twin) → Integrator::advance (whole control
//! periods) → State → Outputs (accel, jerk, speeds, twists)`; `sim::simulate` drives that loop
//! from an `InputProfile` and samples a `Trajectory`; `batch::BatchEnv` drives it for N task
//! instances at once: `actions [N] → BatchEnv::step → obs/reward/terminated/truncated/info [N]`.

pub mod batch;
pub mod cases;
#[cfg(feature = "grpc")]
pub mod channel;
#[cfg(feature = "grpc")]
pub mod client;
pub mod compensator;
mod cpu;
pub mod error;
pub mod ident;
pub mod input;
pub mod integrator;
pub mod lanes;
pub mod linear;
pub mod metrics;
pub mod model;
pub mod paper;
pub mod params;
pub mod reference;
pub mod rigid;
pub mod rng;
#[cfg(feature = "grpc")]
pub mod service;
pub mod sim;
pub mod spring;
pub mod steady;
pub mod tasks;
pub mod templates;

/// Generated gRPC types and client/server of `proto/driveline/v1/driveline.proto`.
#[cfg(feature = "grpc")]
#[allow(clippy::all, missing_docs)]
pub mod proto {
    tonic::include_proto!("driveline.v1");
    /// Encoded file descriptor set of the proto, for reflection.
    pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/driveline_descriptor.bin"));
}

#[cfg(feature = "grpc")]
pub mod tensor;

/// The types most callers need.
pub mod prelude {
    pub use crate::batch::{BatchEnv, EnvError, StepBuffers, StepOut, Threads};
    pub use crate::error::{InputError, ParamError, SimError};
    pub use crate::input::InputProfile;
    pub use crate::integrator::{Integrator, PiecewiseExact, Rk4, Scheme};
    pub use crate::model::{Driveline, Mode, ModelKind, Outputs, State};
    pub use crate::params::DrivelineParams;
    pub use crate::rigid::RigidDriveline;
    pub use crate::sim::{SimConfig, Trajectory, simulate};
    pub use crate::spring::{Region, SpringLaw};
    pub use crate::tasks::{AutoresetMode, TaskConfig, TaskId};
}

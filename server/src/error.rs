//! Typed errors at the library boundary.

use thiserror::Error;

use crate::params::Rule;

/// A parameter set that cannot be used, naming the parameter and the rule it breaks.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum ParamError {
    #[error("unknown parameter `{0}` (run `driveline params` for the list)")]
    Unknown(String),
    #[error("unknown preset `{0}` (known: abass2010)")]
    UnknownPreset(String),
    #[error("parameter {name} = {value} is not finite")]
    NotFinite { name: &'static str, value: f64 },
    #[error("parameter {name} = {value} {}", rule.describe())]
    Rule { name: &'static str, value: f64, rule: Rule },
    #[error("parameter {name}: `{value}` is not a number")]
    NotANumber { name: String, value: String },
    #[error("parameter syntax: {0}")]
    Syntax(String),
    #[error("cannot read parameter file {path}: {message}")]
    Io { path: String, message: String },
    #[error("compensator {name}: {message}")]
    Compensator { name: &'static str, message: String },
}

/// An input time series that cannot be used, naming the line.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum InputError {
    #[error("{source_name}: empty input (expected a header `t,te` and at least one row)")]
    Empty { source_name: String },
    #[error("{source_name}:1: expected the header `t,te`, got `{found}`")]
    Header { source_name: String, found: String },
    #[error("{source_name}:{line}: {message}")]
    Line { source_name: String, line: usize, message: String },
    #[error("input: {0}")]
    Invalid(String),
    #[error("cannot read input file {path}: {message}")]
    Io { path: String, message: String },
}

/// A simulation request that cannot be run.
#[derive(Debug, Error, Clone, PartialEq)]
pub enum SimError {
    #[error(transparent)]
    Param(#[from] ParamError),
    #[error(transparent)]
    Input(#[from] InputError),
    #[error("option {name}: {message}")]
    Option { name: &'static str, message: String },
    #[error("the state became non-finite at t = {t} s (numerical divergence)")]
    Diverged { t: f64 },
}

//! Anti-jerk tasks: what an episode is (scenario, observation, reward), independent of how many
//! instances are stepped at once (that is `batch`).
//!
//! Registered tasks: `TipIn-v0`, `TipInRobust-v0`, `SpeedTracking-v1`, `SpeedTrackingRobust-v1`,
//! and for reproduction `SpeedTracking-v0`, `SpeedTrackingRobust-v0` (whose driver model is
//! unstable over part of the robust family, see [`DriverModel`]). The robust variants differ only
//! in their default configuration (randomised plant, sensor noise, torque delay and actuator lag).

mod config;
mod driver;
mod scenario;

pub use self::config::{AutoresetMode, ConfigError, OPTION_NAMES, Observe, RewardWeights, TORQUE_LIMITS, TaskConfig};
pub use self::driver::{DRIVER_V0, DRIVER_V1, DriverModel, Pedal, PedalFilter, PedalFilterState};
pub use self::scenario::{
    PedalLanes, PedalSampler, PedalState, PedalTransition, Scenario, SpeedProfile, TipInScenario,
};

/// The two task families.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Family {
    /// Follow the rigid driveline's acceleration under the driver's pedal demand.
    TipIn,
    /// Follow a stop-and-go vehicle-speed reference.
    SpeedTracking,
}

/// A registered task.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub struct TaskId {
    pub family: Family,
    pub robust: bool,
    /// The task's version (the `-vN` of its name).
    pub version: u8,
}

/// Every registered task name, in a stable order: the latest versions first.
pub const TASK_NAMES: [&str; 6] = [
    "TipIn-v0",
    "TipInRobust-v0",
    "SpeedTracking-v1",
    "SpeedTrackingRobust-v1",
    "SpeedTracking-v0",
    "SpeedTrackingRobust-v0",
];

impl TaskId {
    /// Parses a task name; a `driveline_env/` prefix is accepted.
    pub fn parse(name: &str) -> Result<Self, ConfigError> {
        let bare = name.strip_prefix("driveline_env/").unwrap_or(name);
        let (family, robust, version) = match bare {
            "TipIn-v0" => (Family::TipIn, false, 0),
            "TipInRobust-v0" => (Family::TipIn, true, 0),
            "SpeedTracking-v0" => (Family::SpeedTracking, false, 0),
            "SpeedTrackingRobust-v0" => (Family::SpeedTracking, true, 0),
            "SpeedTracking-v1" => (Family::SpeedTracking, false, 1),
            "SpeedTrackingRobust-v1" => (Family::SpeedTracking, true, 1),
            _ => return Err(ConfigError::UnknownTask(name.to_owned())),
        };
        Ok(Self { family, robust, version })
    }

    /// The registered name (without the `driveline_env/` prefix).
    pub fn name(self) -> &'static str {
        match (self.family, self.robust, self.version) {
            (Family::TipIn, false, _) => "TipIn-v0",
            (Family::TipIn, true, _) => "TipInRobust-v0",
            (Family::SpeedTracking, false, 0) => "SpeedTracking-v0",
            (Family::SpeedTracking, true, 0) => "SpeedTrackingRobust-v0",
            (Family::SpeedTracking, false, _) => "SpeedTracking-v1",
            (Family::SpeedTracking, true, _) => "SpeedTrackingRobust-v1",
        }
    }

    /// The SpeedTracking driver model of this task (`None` for TipIn, whose demand is the pedal).
    pub fn driver(self) -> Option<&'static DriverModel> {
        match (self.family, self.version) {
            (Family::TipIn, _) => None,
            (Family::SpeedTracking, 0) => Some(&DRIVER_V0),
            (Family::SpeedTracking, _) => Some(&DRIVER_V1),
        }
    }
}

/// One observation channel.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Channel {
    pub name: &'static str,
    pub unit: &'static str,
    /// Bounds of the observation space; values are clipped into them.
    pub low: f64,
    pub high: f64,
    /// Standard deviation of the sensor noise in the robust variants (0: not a measurement).
    pub robust_noise: f64,
    pub doc: &'static str,
}

const fn ch(
    name: &'static str,
    unit: &'static str,
    low: f64,
    high: f64,
    robust_noise: f64,
    doc: &'static str,
) -> Channel {
    Channel { name, unit, low, high, robust_noise, doc }
}

/// Measured plant channels common to both families.
const ENGINE_SPEED: Channel = ch("engine_speed", "rad/s", -200.0, 1200.0, 1.0, "engine speed ωe (measured)");
const WHEEL_SPEED: Channel = ch("wheel_speed", "rad/s", -50.0, 100.0, 0.05, "wheel speed ωw (measured)");
const ACCEL: Channel = ch("accel", "m/s^2", -40.0, 40.0, 0.05, "vehicle acceleration rw·dωw/dt (measured)");
const JERK: Channel = ch("jerk", "m/s^3", -2000.0, 2000.0, 2.0, "vehicle jerk (measured)");
const PREV_TORQUE: Channel = ch("prev_torque", "N*m", -100.0, 400.0, 0.0, "engine torque command of the previous step");

/// TipIn observation channels.
pub const TIP_IN_CHANNELS: [Channel; 7] = [
    ENGINE_SPEED,
    WHEEL_SPEED,
    ACCEL,
    JERK,
    ch("demand", "N*m", -100.0, 400.0, 0.0, "driver's torque demand (pedal through the pedal filter)"),
    ch("accel_ref", "m/s^2", -40.0, 40.0, 0.0, "reference: rigid driveline's acceleration under the demand"),
    PREV_TORQUE,
];

/// SpeedTracking observation channels.
pub const SPEED_CHANNELS: [Channel; 10] = [
    ENGINE_SPEED,
    WHEEL_SPEED,
    ch("vehicle_speed", "m/s", -15.0, 30.0, 0.015, "vehicle speed rw·ωw (measured)"),
    ACCEL,
    JERK,
    ch("speed_ref", "m/s", 0.0, 30.0, 0.0, "reference vehicle speed now"),
    ch("speed_ref_0p5s", "m/s", 0.0, 30.0, 0.0, "reference vehicle speed 0.5 s ahead"),
    ch("speed_ref_1s", "m/s", 0.0, 30.0, 0.0, "reference vehicle speed 1 s ahead"),
    ch("demand", "N*m", -100.0, 400.0, 0.0, "driver model's torque demand (see the task's `driver`)"),
    PREV_TORQUE,
];

/// The plant state appended with `observe = "full"`.
pub const STATE_CHANNELS: [Channel; 7] = [
    ch("clutch_twist", "rad", -5.0, 5.0, 0.0, "true clutch twist θe − θte"),
    ch("backlash_twist", "rad", -5.0, 5.0, 0.0, "true backlash twist θte/tr − θco"),
    ch("shaft_twist", "rad", -1.0, 1.0, 0.0, "true drive-shaft twist θco − θw"),
    ch("true_engine_speed", "rad/s", -200.0, 1200.0, 0.0, "true ωe"),
    ch("true_transmission_speed", "rad/s", -200.0, 1200.0, 0.0, "true ωte"),
    ch("true_coupling_speed", "rad/s", -50.0, 100.0, 0.0, "true ωco"),
    ch("true_wheel_speed", "rad/s", -50.0, 100.0, 0.0, "true ωw"),
];

/// Names of the per-step `info` arrays, in the order the batch engine writes them.
pub const INFO_FIELDS: [(&str, &str); 12] = [
    ("track_error_sq", "mean squared tracking error over the period ((m/s²)² for TipIn, (m/s)² for SpeedTracking)"),
    ("jerk_rms_sq", "squared RMS jerk over the period [(m/s³)²]"),
    ("torque_rate_sq", "squared change of the torque command [(N·m)²]"),
    ("jerk_peak", "peak |jerk| in the period [m/s³]"),
    ("reward_track", "weighted tracking term of the reward (≤ 0)"),
    ("reward_jerk", "weighted jerk term of the reward (≤ 0)"),
    ("reward_torque_rate", "weighted torque-rate term of the reward (≤ 0)"),
    ("accel", "true vehicle acceleration at the end of the period [m/s²]"),
    ("vehicle_speed", "true vehicle speed at the end of the period [m/s]"),
    ("reference", "reference at the end of the period (accel_ref [m/s²] or speed_ref [m/s])"),
    ("engine_torque", "engine torque acting at the end of the period (after delay, compensator and lag) [N·m]"),
    ("diverged", "1 if the state became non-finite this step (terminated), else 0"),
];

/// Index of an info field by name.
pub fn info_index(name: &str) -> Option<usize> {
    INFO_FIELDS.iter().position(|f| f.0 == name)
}

/// The columns of a selection of info fields by name, each at most once (so a selection is
/// never larger than all of them); `Err` says what is wrong. Every front end validates here.
pub fn info_selection<S: AsRef<str>>(names: &[S]) -> Result<Vec<usize>, String> {
    let mut columns = Vec::with_capacity(names.len().min(INFO_FIELDS.len()));
    for name in names.iter().map(AsRef::as_ref) {
        let Some(c) = info_index(name) else {
            let known: Vec<&str> = INFO_FIELDS.iter().map(|f| f.0).collect();
            return Err(format!("unknown info field {name:?} (known: {})", known.join(", ")));
        };
        if columns.contains(&c) {
            return Err(format!("info field {name:?} is selected twice"));
        }
        columns.push(c);
    }
    Ok(columns)
}

/// The observation channels of `task` under `observe`.
pub fn channels(family: Family, observe: Observe) -> Vec<Channel> {
    let mut out: Vec<Channel> = match family {
        Family::TipIn => TIP_IN_CHANNELS.to_vec(),
        Family::SpeedTracking => SPEED_CHANNELS.to_vec(),
    };
    if observe == Observe::Full {
        out.extend_from_slice(&STATE_CHANNELS);
    }
    out
}

/// Meaning of the single action channel.
pub fn action_doc() -> String {
    format!(
        "engine torque command, mapped linearly from [-1, 1] onto [{}, {}] N*m; clipped",
        TORQUE_LIMITS.0, TORQUE_LIMITS.1
    )
}

/// The specification of a configured task as JSON: observation and action spaces (names,
/// units, bounds, dtype), info fields, episode length and the resolved configuration. The gRPC
/// `GetSpec` and the Python package's spaces are built from this.
pub fn spec_json(cfg: &TaskConfig) -> serde_json::Value {
    let chans = channels(cfg.task.family, cfg.observe);
    serde_json::json!({
        "task": cfg.task.name(),
        "tasks": TASK_NAMES,
        "observation": {
            "shape": [chans.len()],
            "dtype": "float32",
            "names": chans.iter().map(|c| c.name).collect::<Vec<_>>(),
            "units": chans.iter().map(|c| c.unit).collect::<Vec<_>>(),
            "low": chans.iter().map(|c| c.low).collect::<Vec<_>>(),
            "high": chans.iter().map(|c| c.high).collect::<Vec<_>>(),
            "docs": chans.iter().map(|c| c.doc).collect::<Vec<_>>(),
        },
        "action": {
            "shape": [1],
            "dtype": "float32",
            "names": ["torque_command"],
            "units": ["-"],
            "low": [-1.0],
            "high": [1.0],
            "docs": [action_doc()],
            "torque_limits": [TORQUE_LIMITS.0, TORQUE_LIMITS.1],
        },
        "info_fields": INFO_FIELDS.iter().map(|f| f.0).collect::<Vec<_>>(),
        "info_docs": INFO_FIELDS.iter().map(|f| f.1).collect::<Vec<_>>(),
        "driver": cfg.task.driver().map(DriverModel::to_json),
        "episode_steps": cfg.episode_steps(),
        "control_period": cfg.control_period,
        "config": cfg.to_json(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip() {
        for name in TASK_NAMES {
            assert_eq!(TaskId::parse(name).unwrap().name(), name);
            assert_eq!(TaskId::parse(&format!("driveline_env/{name}")).unwrap().name(), name);
        }
        assert!(TaskId::parse("Pendulum-v1").unwrap_err().to_string().contains("Pendulum-v1"));
        assert!(TaskId::parse("TipIn-v1").is_err());
    }
}

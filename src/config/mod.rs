//! The companion's configuration: one serde struct per module, loaded from TOML.
//!
//! This file describes *what the controller may know* about the vehicle (nominal masses,
//! link lengths, bounds a user chooses). What the plant *is* lives in the simulator's own
//! vehicle file (`sitl/`), so a test can never pass by handing the controller the truth.
//!
//! Every section has `Default`, rejects unknown keys, and is checked by `validate()`, which
//! reports every violation with its key, value and allowed range. Numeric ranges are written
//! once, in the field table of [`reference`], and the same table produces the book's config
//! reference (docs/src/configuration.md), so documentation and checks cannot drift apart.

mod locate;
pub mod reference;
mod sections;

use std::fmt;
use std::path::{Path, PathBuf};

pub use sections::{
    ArmConfig, AutopilotConfig, AutopilotProfile, GuardsConfig, JointConfig, MocapConfig,
    MocapTransport, PositionConfig, ProjectionKind, RuntimeConfig, UpAxis, VehicleConfig,
};

use serde::{Deserialize, Serialize};

/// The whole configuration file. Every section is optional in the file; what is left out
/// takes its default (`osprey config show` prints the effective result).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Nominal vehicle geometry and masses (controller-side knowledge, not the plant).
    pub vehicle: VehicleConfig,
    /// OptiTrack Motive / NatNet client.
    pub mocap: MocapConfig,
    /// MAVLink link to the Pixhawk.
    pub autopilot: AutopilotConfig,
    /// Dynamixel arm on the U2D2 serial adapter.
    pub arm: ArmConfig,
    /// Adaptive/robust position law (paper eqs. 20, 23, 27, 30): gains, mass bounds, limits, thrust model.
    pub position: PositionConfig,
    /// Failsafe thresholds: mocap stale/lost, heartbeat, geofence, tilt, thrust, servo, policy, mass, shutdown.
    pub guards: GuardsConfig,
    /// The control loop: its rate.
    pub runtime: RuntimeConfig,
}

/// One broken rule in a configuration: which key, what it held, what is allowed.
#[derive(Debug, Clone, PartialEq)]
pub struct Violation {
    /// Dotted key path, e.g. `vehicle.quad_mass_kg`.
    pub key: String,
    /// The offending value as written (TOML syntax).
    pub value: String,
    /// What would have been accepted, in words, with units.
    pub allowed: String,
    /// 1-based line of the key in the source file, when the value came from a file.
    pub line: Option<usize>,
}

impl fmt::Display for Violation {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if let Some(line) = self.line {
            write!(f, "line {line}: ")?;
        }
        write!(
            f,
            "`{}` = {} is not allowed: {}",
            self.key, self.value, self.allowed
        )
    }
}

/// Why a configuration could not be used.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("cannot read config file {}", path.display())]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    /// Malformed TOML, an unknown key, or a value of the wrong type; `message` is toml's
    /// own report, which names the line, column and key.
    #[error("config file {}: {message}", path.display())]
    Parse { path: PathBuf, message: String },
    #[error("config file {}: {} invalid value(s):\n{}", path.display(), violations.len(), list(violations))]
    Invalid {
        path: PathBuf,
        violations: Vec<Violation>,
    },
}

fn list(violations: &[Violation]) -> String {
    violations
        .iter()
        .map(|v| format!("  - {v}"))
        .collect::<Vec<_>>()
        .join("\n")
}

impl Config {
    /// Read, parse and validate a config file.
    pub fn load(path: &Path) -> Result<Self, ConfigError> {
        let text = std::fs::read_to_string(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parse and validate TOML text; `path` is only used to name the source in errors.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<Self, ConfigError> {
        let config: Config = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: path.to_path_buf(),
            message: e.to_string().trim_end().to_string(),
        })?;
        let mut violations = config.validate();
        if violations.is_empty() {
            return Ok(config);
        }
        for v in &mut violations {
            v.line = locate::line_of_key(text, &v.key);
        }
        Err(ConfigError::Invalid {
            path: path.to_path_buf(),
            violations,
        })
    }

    /// Every rule the configuration breaks (empty when it is usable).
    pub fn validate(&self) -> Vec<Violation> {
        let mut out = Vec::new();
        self.vehicle.validate(&mut out);
        self.mocap.validate(&mut out);
        self.autopilot.validate(&mut out);
        self.arm.validate(&mut out);
        self.position.validate(&mut out);
        self.guards.validate(&mut out);
        self.runtime.validate(&mut out);
        out
    }

    /// The effective configuration as TOML, defaults filled in.
    pub fn to_toml_string(&self) -> Result<String, toml::ser::Error> {
        toml::to_string(self)
    }
}

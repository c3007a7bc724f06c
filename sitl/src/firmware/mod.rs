//! Real autopilot firmware in the loop: PX4 (and ArduPilot) SITL binaries flying the
//! coupled plant as the world's autopilot, in place of the emulator of [`crate::fc`].
//!
//! The world stays the same — emulated Motive streaming the plant's truth, the emulated
//! servo bus driving its joints, one simulated clock — and the companion flies the same
//! `fly` code path; only what turns its setpoints into motor speeds changes:
//!
//! * [`px4`] — PX4's `simulator_mavlink` (HIL_SENSOR / HIL_ACTUATOR_CONTROLS over TCP,
//!   lockstep on the sensor time), the companion on PX4's offboard UDP link through a
//!   [`proxy::Relay`] that tells the lockstep world when a setpoint went to the firmware.
//! * [`sensors`] — the IMU, magnetometer and barometer read off the plant.
//!
//! How to build the firmware: `sitl/firmware/README.md`. Nothing here contains or is built
//! from firmware code: Osprey starts the user's binary and speaks its simulator protocol.

pub mod ardupilot;
mod lockstep;
pub mod proxy;
pub mod px4;
pub mod sensors;

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::str::FromStr;

use crate::fc::plant_vehicle::PlantVehicle;

/// What the world needs of a firmware in the loop (PX4's simulator link, ArduPilot's JSON
/// backend): its clock moved with the plant, the relay on its MAVLink link, the plant.
pub trait Firmware: Send {
    fn time_s(&self) -> f64;
    /// Move the world to `to_s`, exchanging sensor data and motor outputs with the
    /// firmware at each of its physics instants on the way.
    fn advance_to(&mut self, to_s: f64) -> Result<(), FirmwareError>;
    /// One physics step on, with nobody's answer awaited (the lockstep wait's keep-alive).
    fn keepalive_step(&mut self) -> Result<(), FirmwareError>;
    fn relay(&self) -> &proxy::Relay;
    fn vehicle(&self) -> &PlantVehicle;
    fn vehicle_mut(&mut self) -> &mut PlantVehicle;
    fn run_dir(&self) -> &Path;
    /// Where the companion's MAVLink connects (`udpout:` this).
    fn companion_addr(&self) -> SocketAddr {
        self.relay().companion_addr()
    }
}

/// A real firmware binary to fly (`osprey sitl --autopilot px4-sitl:PATH`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum FirmwareSpec {
    /// PX4's `build/px4_sitl_default/bin/px4`.
    Px4Sitl(PathBuf),
    /// ArduPilot's `build/sitl/bin/arducopter` (in its source tree, whose
    /// `Tools/autotest/default_params` it reads).
    ArdupilotSitl(PathBuf),
}

impl FirmwareSpec {
    /// The scorecard's `autopilot` value.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Px4Sitl(_) => "px4-sitl",
            Self::ArdupilotSitl(_) => "ardupilot-sitl",
        }
    }
}

impl FromStr for FirmwareSpec {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.split_once(':') {
            Some(("px4-sitl", p)) if !p.is_empty() => Ok(Self::Px4Sitl(PathBuf::from(p))),
            Some(("ardupilot-sitl", p)) if !p.is_empty() => {
                Ok(Self::ArdupilotSitl(PathBuf::from(p)))
            }
            _ => Err(format!(
                "{s:?}: expected px4-sitl:PATH (PATH to PX4's bin/px4) or ardupilot-sitl:PATH \
                 (PATH to arducopter)"
            )),
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum FirmwareError {
    #[error("firmware: {0}")]
    Launch(String),
    #[error("firmware: {what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("firmware: {0}")]
    Exited(String),
    #[error("firmware: cannot advance to {to_s} s: the clock is at {now_s} s")]
    Clock { now_s: f64, to_s: f64 },
    #[error("firmware: {0} is not available with real firmware")]
    Unsupported(String),
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_spec_names_its_firmware_and_path_or_says_what_was_expected() {
        assert_eq!(
            "px4-sitl:/opt/px4/bin/px4".parse::<FirmwareSpec>(),
            Ok(FirmwareSpec::Px4Sitl("/opt/px4/bin/px4".into()))
        );
        assert_eq!(
            "ardupilot-sitl:/ap/build/sitl/bin/arducopter".parse::<FirmwareSpec>(),
            Ok(FirmwareSpec::ArdupilotSitl(
                "/ap/build/sitl/bin/arducopter".into()
            ))
        );
        for bad in ["px4-sitl:", "px4", "betaflight-sitl:/x", "ardupilot-sitl:"] {
            let e = bad.parse::<FirmwareSpec>().unwrap_err();
            assert!(e.contains("px4-sitl:PATH"), "{bad}: {e}");
        }
    }
}

//! The world's autopilot: the emulator of [`crate::fc`] or real firmware
//! ([`crate::firmware`]), behind the few calls the world makes. Both fly the same
//! [`PlantVehicle`] (the coupled plant with the servo bus on its joints): the emulator through
//! its own inner loop, the firmware by setting the motor speeds itself.

use std::time::Duration;

use super::WorldError;
use super::faults::FaultState;
use crate::fc::plant_vehicle::PlantVehicle;
use crate::fc::{Failsafe, FlightController};
use crate::firmware::Firmware;
use crate::firmware::FirmwareError;

pub(super) enum Autopilot {
    Emulated(FlightController),
    Firmware(Box<dyn Firmware>),
}

impl Autopilot {
    pub(super) fn time_s(&self) -> f64 {
        match self {
            Self::Emulated(fc) => fc.time_s(),
            Self::Firmware(p) => p.time_s(),
        }
    }

    pub(super) fn advance_to(&mut self, to_s: f64, substep_s: f64) -> Result<(), WorldError> {
        match self {
            Self::Emulated(fc) => Ok(fc.advance_to(to_s, substep_s)?),
            Self::Firmware(p) => Ok(p.advance_to(to_s)?),
        }
    }

    pub(super) fn setpoints_received(&self) -> u64 {
        match self {
            Self::Emulated(fc) => fc.setpoints_received(),
            Self::Firmware(p) => p.relay().setpoints_received(),
        }
    }

    /// Lockstep: until the companion's next setpoint has gone to the autopilot. Real
    /// firmware's threads run on its simulated clock, so a companion waiting for an
    /// answer (a command's ACK, a parameter) would wait for ever on a frozen world: after
    /// each 10 ms without a setpoint the firmware is stepped 4 ms on (counted in
    /// `Px4Stats::keepalive_steps`; the plant moves with it).
    pub(super) fn wait_for_setpoint(
        &mut self,
        count: u64,
        bound: Duration,
    ) -> Result<bool, WorldError> {
        match self {
            Self::Emulated(fc) => Ok(fc.wait_for_setpoint(count, bound)),
            Self::Firmware(p) => {
                let deadline = std::time::Instant::now() + bound;
                loop {
                    if p.relay()
                        .wait_for_setpoint(count, Duration::from_millis(10))
                    {
                        return Ok(true);
                    }
                    if std::time::Instant::now() > deadline {
                        return Ok(false);
                    }
                    p.keepalive_step()?;
                }
            }
        }
    }

    /// The autopilot side of a fault state. Real firmware takes the link fault (the relay
    /// drops everything: a pulled cable); faults that need the emulator's cooperation
    /// (refusing modes, a silent heartbeat with a live link) are refused by name.
    pub(super) fn apply_faults(&self, st: &FaultState) -> Result<(), WorldError> {
        match self {
            Self::Emulated(fc) => {
                fc.set_link_silent(st.link_silent);
                fc.set_refuse_mode_changes(st.refuse_mode_changes);
                fc.set_heartbeat_silent(st.heartbeat_silent);
                fc.set_refuse_land(st.refuse_land);
                fc.set_ignore_land(st.ignore_land);
                Ok(())
            }
            Self::Firmware(p) => {
                for (on, what) in [
                    (st.refuse_mode_changes, "refusing mode changes"),
                    (st.heartbeat_silent, "a silent heartbeat"),
                    (st.refuse_land, "refusing LAND"),
                    (st.ignore_land, "ignoring LAND"),
                ] {
                    if on {
                        return Err(FirmwareError::Unsupported(what.into()).into());
                    }
                }
                p.relay().set_silent(st.link_silent);
                Ok(())
            }
        }
    }

    pub(super) fn with_vehicle<R>(&self, f: impl FnOnce(&PlantVehicle) -> R) -> Option<R> {
        match self {
            Self::Emulated(fc) => fc.with_vehicle_as(|v: &mut PlantVehicle| f(v)),
            Self::Firmware(p) => Some(f(p.vehicle())),
        }
    }

    pub(super) fn with_vehicle_mut<R>(
        &mut self,
        f: impl FnOnce(&mut PlantVehicle) -> R,
    ) -> Option<R> {
        match self {
            Self::Emulated(fc) => fc.with_vehicle_as(f),
            Self::Firmware(p) => Some(f(p.vehicle_mut())),
        }
    }

    pub(super) fn armed(&self) -> bool {
        match self {
            Self::Emulated(fc) => fc.armed(),
            Self::Firmware(p) => p.relay().obs().armed,
        }
    }

    pub(super) fn custom_mode(&self) -> u32 {
        match self {
            Self::Emulated(fc) => fc.custom_mode(),
            Self::Firmware(p) => p.relay().obs().custom_mode,
        }
    }

    /// The autopilot's own failsafes: the emulator's record, or the firmware's STATUSTEXT
    /// that says it took one (PX4: "Failsafe…").
    pub(super) fn failsafes(&self) -> Vec<Failsafe> {
        match self {
            Self::Emulated(fc) => fc.failsafes(),
            Self::Firmware(p) => p
                .relay()
                .obs()
                .statustexts
                .into_iter()
                .filter(|(_, t)| t.to_ascii_lowercase().contains("failsafe"))
                .map(|(t_s, reason)| Failsafe {
                    t_s,
                    reason,
                    new_mode: 0,
                })
                .collect(),
        }
    }

    pub(super) fn emulated(&self) -> Option<&FlightController> {
        match self {
            Self::Emulated(fc) => Some(fc),
            Self::Firmware(_) => None,
        }
    }
}

impl From<FirmwareError> for WorldError {
    fn from(e: FirmwareError) -> Self {
        WorldError::Firmware(e)
    }
}

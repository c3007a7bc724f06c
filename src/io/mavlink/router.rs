//! GCS routing (mavlink-router style): QGroundControl cannot share the autopilot's serial
//! port with the companion, so Osprey forwards the autopilot's frames to a GCS endpoint
//! (usually `udpout:127.0.0.1:14550`) and the GCS's frames back to the autopilot.
//!
//! The GCS can do what a GCS does — parameters, missions, mode changes, arming, and above all
//! switching to LAND or RTL — but it cannot *fly*: setpoint and manual-control messages
//! (SET_ATTITUDE_TARGET, SET_POSITION_TARGET_*, SET_ACTUATOR_CONTROL_TARGET, MANUAL_CONTROL,
//! RC_CHANNELS_OVERRIDE) are dropped and counted unless `allow_setpoints`, because two sources
//! of setpoints would fight and PX4 takes any of them as the offboard keep-alive.
//!
//! Nor can it *start* a flight: arming, take-off, mission start and a switch into the
//! companion's external mode (PX4 OFFBOARD, ArduPilot GUIDED_NOGPS), as COMMAND_LONG,
//! COMMAND_INT or SET_MODE, are dropped and counted unless `allow_commands`. Disarming, LAND,
//! RTL and every other mode change always pass: the GCS can always take over.
//!
//! Frames are forwarded byte for byte (sequence numbers and signatures intact). With signing
//! required on the autopilot, the GCS must therefore sign with the same key; Osprey does not
//! re-sign frames it did not make.

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use ::mavlink::dialects::ardupilotmega::{MavCmd, MavMessage};

use super::endpoint::Endpoint;
use super::frame::{FrameParser, RxCounts};
use super::modes::{FlightMode, Mode};
use super::transport::{self, Received, RxHalf, TransportError, TxHalf};
use crate::config::AutopilotProfile;

#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GcsOptions {
    pub endpoint: Endpoint,
    /// Let the GCS's setpoint and manual-control messages through to the autopilot.
    pub allow_setpoints: bool,
    /// Let the GCS arm, take off, start a mission or select the external mode.
    pub allow_commands: bool,
    /// Decodes the mode a SET_MODE / DO_SET_MODE asks for.
    pub profile: AutopilotProfile,
}

impl GcsOptions {
    /// A GCS route with both filters on (the configuration's defaults).
    pub fn new(endpoint: Endpoint, profile: AutopilotProfile) -> Self {
        Self {
            endpoint,
            allow_setpoints: false,
            allow_commands: false,
            profile,
        }
    }
}

#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct RouterStats {
    pub to_gcs: u64,
    pub from_gcs: u64,
    pub setpoints_blocked: u64,
    pub commands_blocked: u64,
    pub send_errors: u64,
    pub gcs_rx: RxCounts,
}

/// Messages that steer the vehicle.
pub fn is_control_message(msg: &MavMessage) -> bool {
    matches!(
        msg,
        MavMessage::SET_ATTITUDE_TARGET(_)
            | MavMessage::SET_POSITION_TARGET_LOCAL_NED(_)
            | MavMessage::SET_POSITION_TARGET_GLOBAL_INT(_)
            | MavMessage::SET_ACTUATOR_CONTROL_TARGET(_)
            | MavMessage::MANUAL_CONTROL(_)
            | MavMessage::RC_CHANNELS_OVERRIDE(_)
    )
}

/// The mode a DO_SET_MODE's (param1, param2, param3) select, as `custom_mode` on the wire
/// (the inverse of [`super::modes::set_mode_params`]).
fn requested_mode(profile: AutopilotProfile, param2: f32, param3: f32) -> Mode {
    // Out-of-range and NaN floats saturate (`as`), which selects no real mode.
    let custom_mode = match profile {
        AutopilotProfile::Px4 => ((param2 as u8 as u32) << 16) | ((param3 as u8 as u32) << 24),
        AutopilotProfile::Ardupilot => param2 as u32,
    };
    Mode {
        profile,
        custom_mode,
    }
}

fn is_flight_command_id(profile: AutopilotProfile, cmd: MavCmd, p1: f32, p2: f32, p3: f32) -> bool {
    match cmd {
        // param1 = 1: arm (0 = disarm, which always passes).
        MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => p1 > 0.5,
        MavCmd::MAV_CMD_NAV_TAKEOFF
        | MavCmd::MAV_CMD_NAV_TAKEOFF_LOCAL
        | MavCmd::MAV_CMD_MISSION_START => true,
        MavCmd::MAV_CMD_DO_SET_MODE => {
            requested_mode(profile, p2, p3).kind() == FlightMode::External
        }
        _ => false,
    }
}

/// Commands that would start a flight or hand the vehicle to the companion's setpoints.
#[allow(deprecated)] // SET_MODE: superseded, but QGroundControl and MAVProxy still send it.
pub fn is_flight_command(profile: AutopilotProfile, msg: &MavMessage) -> bool {
    match msg {
        MavMessage::COMMAND_LONG(c) => {
            is_flight_command_id(profile, c.command, c.param1, c.param2, c.param3)
        }
        MavMessage::COMMAND_INT(c) => {
            is_flight_command_id(profile, c.command, c.param1, c.param2, c.param3)
        }
        MavMessage::SET_MODE(m) => {
            Mode {
                profile,
                custom_mode: m.custom_mode,
            }
            .kind()
                == FlightMode::External
        }
        _ => false,
    }
}

/// What the router does with one frame from the GCS.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    Forward,
    BlockSetpoint,
    BlockCommand,
}

/// The GCS filter, on its own (pure: the router's loop and the tests call it).
pub fn verdict(opts: &GcsOptions, msg: &MavMessage) -> Verdict {
    if !opts.allow_setpoints && is_control_message(msg) {
        Verdict::BlockSetpoint
    } else if !opts.allow_commands && is_flight_command(opts.profile, msg) {
        Verdict::BlockCommand
    } else {
        Verdict::Forward
    }
}

pub struct Router {
    opts: GcsOptions,
    rx: Mutex<Option<RxHalf>>,
    tx: Mutex<TxHalf>,
    to_gcs: AtomicU64,
    from_gcs: AtomicU64,
    blocked: AtomicU64,
    commands_blocked: AtomicU64,
    send_errors: AtomicU64,
    gcs_rx: Mutex<RxCounts>,
}

impl Router {
    pub fn open(opts: GcsOptions) -> Result<Self, TransportError> {
        let (rx, tx) = transport::open(&opts.endpoint)?;
        Ok(Self {
            opts,
            rx: Mutex::new(Some(rx)),
            tx: Mutex::new(tx),
            to_gcs: AtomicU64::new(0),
            from_gcs: AtomicU64::new(0),
            blocked: AtomicU64::new(0),
            commands_blocked: AtomicU64::new(0),
            send_errors: AtomicU64::new(0),
            gcs_rx: Mutex::new(RxCounts::default()),
        })
    }

    /// Copy one frame from the autopilot (or our own heartbeat) to the GCS.
    pub fn to_gcs(&self, bytes: &[u8]) {
        let mut tx = self.tx.lock().unwrap_or_else(|p| p.into_inner());
        match tx.send(bytes) {
            Ok(true) => {
                self.to_gcs.fetch_add(1, Ordering::Relaxed);
            }
            // udpin before the GCS spoke: nobody to send to yet.
            Ok(false) => {}
            Err(_) => {
                self.send_errors.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// The GCS side's loop: read, filter, hand frames to `forward`, until `stop`.
    pub fn run(&self, stop: &AtomicBool, forward: &mut dyn FnMut(&[u8])) {
        let Some(mut rx) = self.rx.lock().unwrap_or_else(|p| p.into_inner()).take() else {
            return;
        };
        let mut parser = FrameParser::new(None);
        let mut buf = vec![0u8; 65_536];
        while !stop.load(Ordering::Relaxed) {
            let (data, datagram) = match rx.recv(&mut buf) {
                Ok(Received::Nothing) => continue,
                Ok(Received::Datagram { len, from }) => {
                    self.tx
                        .lock()
                        .unwrap_or_else(|p| p.into_inner())
                        .learn_peer(from);
                    (buf.get(..len).unwrap_or(&[]), true)
                }
                Ok(Received::Stream { len }) => (buf.get(..len).unwrap_or(&[]), false),
                Err(_) => {
                    std::thread::sleep(transport::RECV_POLL);
                    continue;
                }
            };
            let mut on_frame =
                |f: super::frame::FrameInfo<'_>, m: MavMessage| match verdict(&self.opts, &m) {
                    Verdict::BlockSetpoint => {
                        self.blocked.fetch_add(1, Ordering::Relaxed);
                    }
                    Verdict::BlockCommand => {
                        self.commands_blocked.fetch_add(1, Ordering::Relaxed);
                    }
                    Verdict::Forward => {
                        self.from_gcs.fetch_add(1, Ordering::Relaxed);
                        forward(f.bytes);
                    }
                };
            if datagram {
                parser.push_datagram(data, &mut on_frame);
            } else {
                parser.push_stream(data, &mut on_frame);
            }
            *self.gcs_rx.lock().unwrap_or_else(|p| p.into_inner()) = parser.counts();
        }
    }

    pub fn stats(&self) -> RouterStats {
        RouterStats {
            to_gcs: self.to_gcs.load(Ordering::Relaxed),
            from_gcs: self.from_gcs.load(Ordering::Relaxed),
            setpoints_blocked: self.blocked.load(Ordering::Relaxed),
            commands_blocked: self.commands_blocked.load(Ordering::Relaxed),
            send_errors: self.send_errors.load(Ordering::Relaxed),
            gcs_rx: *self.gcs_rx.lock().unwrap_or_else(|p| p.into_inner()),
        }
    }
}

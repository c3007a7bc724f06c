//! The emulated flight controller: a MAVLink 2 endpoint on UDP that behaves, on the wire, like
//! PX4 or ArduPilot Copter towards a companion computer, and records exactly what it received.
//!
//! It uses the `mavlink` crate's own reader and writer (not Osprey's frame code), so a test
//! of Osprey's link against it checks Osprey's framing, CRC and signing against an
//! independent implementation.
//!
//! What it implements, per personality:
//!
//! | | PX4 | ArduPilot Copter |
//! |---|---|---|
//! | modes | DO_SET_MODE / SET_MODE custom mode, main<<16 \| sub<<24 | DO_SET_MODE / SET_MODE, mode number |
//! | external mode | OFFBOARD (6); refused unless setpoints arrive at ≥ 2 Hz | GUIDED_NOGPS (20) |
//! | loss of setpoints | after COM_OF_LOSS_T → the mode of COM_OBL_RC_ACT (default Position; without a remote: zero horizontal velocity, descend at the land speed), OFFBOARD again when setpoints return (`px4_failsafe`) | after GUID_TIMEOUT → level, hold altitude, stay in GUIDED_NOGPS until setpoints return (`mode_guided.cpp`); LAND only from the GCS failsafe |
//! | loss of the GCS heartbeat | — (PX4 only warns about a lost mission computer) | with FS_GCS_ENABLE ≠ 0: FS_GCS_TIMEOUT after the last HEARTBEAT from system MAV_GCS_SYSID (once one was seen) → "GCS Failsafe", LAND if armed, arming refused until it clears |
//! | landing mode | holds the entry position (MPC_XY_P, MPC_XY_VEL_P_ACC, MPC_TILTMAX_LND) | holds it (PSC_POSXY_P, PSC_VELXY_P, 20° lean) |
//! | thrust | normalised 0..1 | normalised only with GUID_OPTIONS bit 3, else climb rate |
//! | parameters | bytewise integer encoding | C-cast encoding |
//!
//! PX4 boots in Hold and arms only in OFFBOARD (no remote, no global position: its other modes
//! cannot arm).
//!
//! Both: arming checks (a fresh vision pose is needed — under mocap the EKF has no position
//! without it — and, in the external mode, a live setpoint stream), HEARTBEAT (1 Hz and on
//! every mode or arming change), ATTITUDE_QUATERNION, LOCAL_POSITION_NED (from the vision
//! input), SYS_STATUS, BATTERY_STATUS at the rates asked for with MAV_CMD_SET_MESSAGE_INTERVAL,
//! COMMAND_ACK, STATUSTEXT, the parameter protocol, optional MAVLink 2 signing.
//!
//! The landing mode holds position only while the vision pose is fresh (the estimator's
//! only position source under mocap); without it, or entered without it, it descends level.
//!
//! Deliberate difference from the real firmware, for testability: a heartbeat goes out at
//! once on every mode or arming change.
//!
//! It also writes the firmware's own flight log when asked (`FcConfig::log_path`,
//! [`own_log`]): the attitude setpoint it took, its attitude, the rotor outputs, the vision
//! it received and its status, in the firmware's format and names (PX4 ULog, [`ulog`];
//! ArduPilot DataFlash, [`dataflash`]).
//!
//! The vehicle is behind [`vehicle::Vehicle`]: [`plant_vehicle::PlantVehicle`] flies the
//! coupled plant through the emulated autopilot's inner loop (what SITL uses);
//! [`vehicle::KinematicStandIn`] holds the last commanded attitude, for protocol-only tests.
//!
//! # Clocks
//! Every rule above (stream rate, COM_OF_LOSS_T, GUID_TIMEOUT, vision freshness, message
//! intervals, heartbeat period) runs on the emulator's own clock, a number of seconds:
//!
//! * [`FlightController::spawn`] — the wall clock: a thread receives datagrams and steps the
//!   vehicle as time passes (≥ 2 ms steps), as a real autopilot does.
//! * [`FlightController::spawn_simulated`] — a simulated clock that only moves when the owner
//!   calls [`FlightController::advance_to`] (the lockstep world, `crate::world`). The receive
//!   thread still answers at once (commands, parameters, setpoints are stamped with the
//!   current simulated time), so a companion's blocking request/response calls work while
//!   the simulation stands still; [`FlightController::wait_for_setpoint`] lets the owner
//!   block until the companion's next SET_ATTITUDE_TARGET.

mod control;
pub mod dataflash;
mod emulator;
mod inbound;
mod own_log;
pub mod params;
pub mod plant_vehicle;
pub mod px4_failsafe;
mod telemetry;
pub mod ulog;
pub mod vehicle;

use emulator::{Emulator, receive_loop};

use std::collections::{HashMap, VecDeque};
use std::net::{SocketAddr, UdpSocket};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ::mavlink::dialects::ardupilotmega::{
    ATTITUDE_QUATERNION_DATA, BATTERY_STATUS_DATA, COMMAND_ACK_DATA, HEARTBEAT_DATA,
    LOCAL_POSITION_NED_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavResult, MavSeverity,
    MavState, MavType, PARAM_VALUE_DATA, SET_ATTITUDE_TARGET_DATA, STATUSTEXT_DATA,
    SYS_STATUS_DATA,
};
use ::mavlink::types::CharArray;
use ::mavlink::{
    MAVLinkMessageRaw, MavHeader, MavlinkReader, MavlinkVersion, Message, SigningConfig,
    SigningData,
};
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use params::Params;
use vehicle::{ThrustCommand, Vehicle, VehicleCommand};

/// Which firmware the emulator pretends to be.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Personality {
    Px4,
    Ardupilot,
}

// PX4 main modes and AUTO sub-modes (px4_custom_mode.h).
const PX4_POSCTL: u32 = px4_failsafe::POSCTL;
const PX4_OFFBOARD: u32 = 6 << 16;
const PX4_AUTO_LAND: u32 = px4_failsafe::AUTO_LAND;
const PX4_AUTO_LOITER: u32 = (4 << 16) | (3 << 24);
const PX4_KNOWN: [u32; 8] = [
    1 << 16,
    2 << 16,
    PX4_POSCTL,
    PX4_OFFBOARD,
    7 << 16,
    PX4_AUTO_LAND,
    PX4_AUTO_LOITER,
    (4 << 16) | (5 << 24),
];
// ArduCopter mode numbers (mode.h).
const AC_STABILIZE: u32 = 0;
const AC_GUIDED_NOGPS: u32 = 20;
const AC_LAND: u32 = 9;
const AC_KNOWN: [u32; 8] = [0, 2, 3, 4, 5, 6, 9, 20];

/// PX4's offboard entry rule: this many setpoints in the last second, the newest this fresh.
const STREAM_MIN_COUNT: usize = 2;
const STREAM_MAX_AGE_S: f64 = 0.5;
/// A vision pose older than this does not count for arming.
const VISION_MAX_AGE_S: f64 = 0.5;
/// ArduPilot's LAND flies its loiter controller, whose lean limit defaults to two thirds of
/// ANGLE_MAX (30°).
const LAND_TILT_MAX_DEG_ARDUPILOT: f64 = 20.0;
/// Streams the emulator can send, by message id.
const STREAMABLE: [u32; 4] = [1, 31, 32, 147];

/// ArduPilot's angle boost (`AC_AttitudeControl_Multi::get_throttle_boosted`, applied to
/// GUIDED_NOGPS thrust): `u / clamp(cos tilt, 0.1, 1)`, faded out between 60° and 90° of
/// tilt (`clamp(10 cos tilt, 0, 1)`). ArduPilot reads the thrust as its vertical part.
pub fn ardupilot_angle_boost(u: f64, cos_tilt: f64) -> f64 {
    let inverted = (10.0 * cos_tilt).clamp(0.0, 1.0);
    u * inverted / cos_tilt.clamp(0.1, 1.0)
}

/// MAVLink 2 signing on the emulator's side.
#[derive(Debug, Clone)]
pub struct FcSigning {
    pub key: [u8; 32],
    /// Refuse unsigned frames (the crate's reader skips them silently).
    pub require: bool,
    /// Sign what the emulator sends.
    pub sign_outgoing: bool,
}

#[derive(Debug, Clone)]
pub struct FcConfig {
    pub personality: Personality,
    pub bind: SocketAddr,
    /// Where to send before anyone has sent to us (a companion on `udpin:`); afterwards the
    /// emulator answers the last address it heard from, like PX4's UDP link.
    pub peer: Option<SocketAddr>,
    pub sysid: u8,
    pub compid: u8,
    /// Parameter overrides (name, value), applied over the firmware defaults.
    pub params: Vec<(String, f64)>,
    pub heartbeat_period: Duration,
    pub signing: Option<FcSigning>,
    /// Arming needs a fresh vision pose (true, as under mocap with GPS off).
    pub require_vision_to_arm: bool,
    /// The companion's (system, component) ids: SET_ATTITUDE_TARGET, ODOMETRY and
    /// VISION_POSITION_ESTIMATE from anyone else are dropped and counted (a GCS or a rogue
    /// node must not fly the vehicle or move its position estimate). Commands are accepted
    /// from anyone, as the firmwares do (the GCS must be able to land). `None`: no filter.
    pub companion: Option<(u8, u8)>,
    /// Delay between receiving a SET_ATTITUDE_TARGET and the inner loop using it, s (the
    /// serial link and the autopilot's scheduling; the fast SITL's `setpoint_latency_s`).
    pub setpoint_latency_s: f64,
    /// Keep every message received and every setpoint interpreted for inspection
    /// ([`FlightController::received`], [`FlightController::interpreted`]). Off for long runs
    /// (a soak), where the record would be the one thing that grows.
    pub record: bool,
    /// Write the firmware's own flight log here: PX4 ULog (`fc::ulog`), ArduPilot DataFlash
    /// (`fc::dataflash`).
    pub log_path: Option<std::path::PathBuf>,
}

impl FcConfig {
    pub fn new(personality: Personality, bind: SocketAddr) -> Self {
        Self {
            personality,
            bind,
            peer: None,
            sysid: 1,
            compid: 1,
            params: Vec::new(),
            heartbeat_period: Duration::from_secs(1),
            signing: None,
            require_vision_to_arm: true,
            // Osprey's defaults: its own system id 1, MAV_COMP_ID_ONBOARD_COMPUTER.
            companion: Some((1, 191)),
            setpoint_latency_s: 0.0,
            record: true,
            log_path: None,
        }
    }

    pub fn with_param(mut self, name: &str, value: f64) -> Self {
        self.params.push((name.to_string(), value));
        self
    }
}

/// What the emulator refused for security reasons.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FcSecurityCounts {
    /// Setpoints and vision poses from ids other than [`FcConfig::companion`].
    pub foreign_inputs: u64,
    /// Frames dropped by signing (unsigned while required, bad signature, replayed).
    pub signing_rejected: u64,
}

/// One frame the emulator received and decoded.
#[derive(Debug, Clone, PartialEq)]
pub struct Received {
    /// Seconds since the emulator started.
    pub t_s: f64,
    pub sysid: u8,
    pub compid: u8,
    pub seq: u8,
    pub signed: bool,
    pub msg: MavMessage,
}

/// An attitude target as the autopilot interpreted it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Interpreted {
    pub q_wxyz: [f32; 4],
    pub thrust: ThrustCommand,
}

/// A failsafe the emulator took.
#[derive(Debug, Clone, PartialEq)]
pub struct Failsafe {
    pub t_s: f64,
    pub reason: String,
    pub new_mode: u32,
}

#[derive(Debug)]
struct Observed {
    received: Vec<Received>,
    interpreted: Vec<Interpreted>,
    failsafes: Vec<Failsafe>,
    statustexts_sent: Vec<String>,
    mode: u32,
    armed: bool,
    params: Params,
    datagrams: u64,
    frames_undecodable: u64,
    /// ODOMETRY frames of an estimator type the firmware does not fuse (PX4: MOCAP).
    vision_not_fused: u64,
    /// The EKF origin set by SET_GPS_GLOBAL_ORIGIN (lat, lon in 1e-7 °; alt mm).
    ekf_origin: Option<(i32, i32, i32)>,
    security: FcSecurityCounts,
    peer: Option<SocketAddr>,
    /// SET_ATTITUDE_TARGET messages addressed to us (what [`FlightController::wait_for_setpoint`]
    /// counts).
    setpoints_rx: u64,
}

struct Shared {
    obs: Mutex<Observed>,
    /// Signalled on every SET_ATTITUDE_TARGET received.
    setpoint_cv: Condvar,
    stop: AtomicBool,
    /// Fault injection: the link is dead both ways (nothing received, nothing sent).
    silent: AtomicBool,
    /// Fault injection: every mode change the companion asks for is denied.
    refuse_modes: AtomicBool,
    heartbeat_silent: AtomicBool,
    refuse_land: AtomicBool,
    ignore_land: AtomicBool,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum ClockKind {
    Wall,
    Simulated,
}

/// Why [`FlightController::advance_to`] did nothing.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum AdvanceError {
    #[error("this flight controller runs on the wall clock (spawn_simulated to advance it)")]
    WallClock,
    #[error("cannot advance to {to_s} s: the clock is at {now_s} s (time is monotonic)")]
    Backwards { now_s: f64, to_s: f64 },
    #[error("sub-step {0} s must be finite and > 0")]
    BadSubstep(f64),
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    m.lock().unwrap_or_else(|p| p.into_inner())
}

/// A running emulated flight controller; dropping it stops the thread.
pub struct FlightController {
    shared: Arc<Shared>,
    core: Arc<Mutex<Emulator>>,
    clock: ClockKind,
    local: SocketAddr,
    thread: Option<JoinHandle<()>>,
}

impl FlightController {
    /// On the wall clock: a thread receives and steps the vehicle as time passes.
    pub fn spawn(cfg: FcConfig, vehicle: Box<dyn Vehicle>) -> std::io::Result<Self> {
        Self::start(cfg, vehicle, ClockKind::Wall)
    }

    /// On a simulated clock at 0 s that moves only with [`FlightController::advance_to`];
    /// datagrams are still answered at once, at the current simulated time.
    pub fn spawn_simulated(cfg: FcConfig, vehicle: Box<dyn Vehicle>) -> std::io::Result<Self> {
        Self::start(cfg, vehicle, ClockKind::Simulated)
    }

    fn start(cfg: FcConfig, vehicle: Box<dyn Vehicle>, clock: ClockKind) -> std::io::Result<Self> {
        if !(cfg.setpoint_latency_s.is_finite() && (0.0..=1.0).contains(&cfg.setpoint_latency_s)) {
            return Err(std::io::Error::new(
                std::io::ErrorKind::InvalidInput,
                format!(
                    "setpoint_latency_s = {} must be in [0, 1]",
                    cfg.setpoint_latency_s
                ),
            ));
        }
        let sock = UdpSocket::bind(cfg.bind)?;
        sock.set_read_timeout(Some(Duration::from_millis(5)))?;
        let local = sock.local_addr()?;
        let mut params = Params::defaults(cfg.personality);
        for (n, v) in &cfg.params {
            if !params.set(n, *v) {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::InvalidInput,
                    format!("emulator has no parameter {n}"),
                ));
            }
        }
        // PX4 SITL booted in Hold (nav state AUTO_LOITER, its ULog); ArduPilot in STABILIZE.
        let initial_mode = match cfg.personality {
            Personality::Px4 => PX4_AUTO_LOITER,
            Personality::Ardupilot => AC_STABILIZE,
        };
        let shared = Arc::new(Shared {
            obs: Mutex::new(Observed {
                received: Vec::new(),
                interpreted: Vec::new(),
                failsafes: Vec::new(),
                statustexts_sent: Vec::new(),
                mode: initial_mode,
                armed: false,
                params,
                datagrams: 0,
                frames_undecodable: 0,
                vision_not_fused: 0,
                ekf_origin: None,
                security: FcSecurityCounts::default(),
                peer: cfg.peer,
                setpoints_rx: 0,
            }),
            setpoint_cv: Condvar::new(),
            stop: AtomicBool::new(false),
            silent: AtomicBool::new(false),
            refuse_modes: AtomicBool::new(false),
            heartbeat_silent: AtomicBool::new(false),
            refuse_land: AtomicBool::new(false),
            ignore_land: AtomicBool::new(false),
        });
        let sock = Arc::new(sock);
        let core = Arc::new(Mutex::new(Emulator::new(
            cfg,
            Arc::clone(&sock),
            vehicle,
            shared.clone(),
            clock,
        )));
        let (s, c) = (shared.clone(), Arc::clone(&core));
        let thread = std::thread::Builder::new()
            .name("fc-emulator".into())
            .spawn(move || receive_loop(&sock, &c, &s, clock))?;
        Ok(Self {
            shared,
            core,
            clock,
            local,
            thread: Some(thread),
        })
    }

    pub fn local_addr(&self) -> SocketAddr {
        self.local
    }

    /// Fault injection: while set, the link is dead both ways — datagrams from the companion
    /// are discarded unread and the autopilot sends nothing (heartbeats, streams, ACKs). Its
    /// own rules keep running, so a silent link in the external mode ends in its
    /// setpoint-loss failsafe.
    pub fn set_link_silent(&self, silent: bool) {
        self.shared.silent.store(silent, Ordering::Release);
    }

    pub fn link_silent(&self) -> bool {
        self.shared.silent.load(Ordering::Acquire)
    }

    /// Fault injection: while set, DO_SET_MODE / SET_MODE requests are denied (a pre-flight
    /// check failing, a mode the airframe refuses). The autopilot's own failsafes still
    /// change mode.
    pub fn set_refuse_mode_changes(&self, refuse: bool) {
        self.shared.refuse_modes.store(refuse, Ordering::Release);
    }

    /// Fault injection: while set, no HEARTBEAT goes out (not even on a mode or arming
    /// change); streams, ACKs and STATUSTEXT flow as usual.
    pub fn set_heartbeat_silent(&self, silent: bool) {
        self.shared
            .heartbeat_silent
            .store(silent, Ordering::Release);
    }

    /// Fault injection: while set, a request for the land mode (DO_SET_MODE / SET_MODE) is
    /// denied. The autopilot's own failsafes still land.
    pub fn set_refuse_land(&self, refuse: bool) {
        self.shared.refuse_land.store(refuse, Ordering::Release);
    }

    /// Fault injection: while set, a request for the land mode is dropped unanswered (no
    /// COMMAND_ACK, no mode change). The autopilot's own failsafes still land.
    pub fn set_ignore_land(&self, ignore: bool) {
        self.shared.ignore_land.store(ignore, Ordering::Release);
    }

    /// The emulator's clock, s (wall: since spawn; simulated: as advanced).
    pub fn time_s(&self) -> f64 {
        let mut c = lock(&self.core);
        if self.clock == ClockKind::Wall {
            c.now_s = c.wall_s();
        }
        c.now_s
    }

    /// Simulated clock only: run the autopilot (failsafes, streams, heartbeat, the vehicle)
    /// up to `to_s` in equal sub-steps of at most `max_substep_s`. The vehicle is stepped
    /// once per sub-step; messages received meanwhile are stamped with the current time.
    pub fn advance_to(&self, to_s: f64, max_substep_s: f64) -> Result<(), AdvanceError> {
        if self.clock == ClockKind::Wall {
            return Err(AdvanceError::WallClock);
        }
        if !(max_substep_s.is_finite() && max_substep_s > 0.0) {
            return Err(AdvanceError::BadSubstep(max_substep_s));
        }
        let mut c = lock(&self.core);
        let from = c.now_s;
        if !(to_s.is_finite() && to_s >= from) {
            return Err(AdvanceError::Backwards { now_s: from, to_s });
        }
        let span = to_s - from;
        if span == 0.0 {
            return Ok(());
        }
        let n = (span / max_substep_s - 1e-9).ceil().max(1.0) as u64;
        for i in 1..=n {
            // From the start of the span, so that rounding does not accumulate.
            c.now_s = if i == n {
                to_s
            } else {
                from + span * i as f64 / n as f64
            };
            let now = c.now_s;
            c.tick(now);
        }
        Ok(())
    }

    /// SET_ATTITUDE_TARGET messages received so far (addressed to this autopilot).
    pub fn setpoints_received(&self) -> u64 {
        lock(&self.shared.obs).setpoints_rx
    }

    /// Block until more than `count` SET_ATTITUDE_TARGET messages have been received, or
    /// `timeout` passes (wall time). Returns whether one arrived.
    pub fn wait_for_setpoint(&self, count: u64, timeout: Duration) -> bool {
        crate::coupling::wait_until(&self.shared.obs, &self.shared.setpoint_cv, timeout, |o| {
            o.setpoints_rx > count
        })
    }

    /// Run `f` on the vehicle (under the emulator's lock: keep it short).
    pub fn with_vehicle<R>(&self, f: impl FnOnce(&mut dyn Vehicle) -> R) -> R {
        let mut c = lock(&self.core);
        f(c.vehicle.as_mut())
    }

    /// Run `f` on the vehicle if it is a `V` (e.g. [`plant_vehicle::PlantVehicle`], for the
    /// plant's truth, payloads and wind).
    pub fn with_vehicle_as<V: Vehicle, R>(&self, f: impl FnOnce(&mut V) -> R) -> Option<R> {
        let mut c = lock(&self.core);
        let any: &mut dyn std::any::Any = c.vehicle.as_mut();
        any.downcast_mut::<V>().map(f)
    }

    /// Every frame received, decoded, in order.
    pub fn received(&self) -> Vec<Received> {
        lock(&self.shared.obs).received.clone()
    }

    /// The SET_ATTITUDE_TARGET messages received, as decoded from the wire.
    pub fn attitude_targets(&self) -> Vec<SET_ATTITUDE_TARGET_DATA> {
        lock(&self.shared.obs)
            .received
            .iter()
            .filter_map(|r| match &r.msg {
                MavMessage::SET_ATTITUDE_TARGET(d) => Some(d.clone()),
                _ => None,
            })
            .collect()
    }

    /// How the autopilot interpreted each attitude target it accepted.
    pub fn interpreted(&self) -> Vec<Interpreted> {
        lock(&self.shared.obs).interpreted.clone()
    }

    pub fn failsafes(&self) -> Vec<Failsafe> {
        lock(&self.shared.obs).failsafes.clone()
    }

    pub fn statustexts_sent(&self) -> Vec<String> {
        lock(&self.shared.obs).statustexts_sent.clone()
    }

    pub fn custom_mode(&self) -> u32 {
        lock(&self.shared.obs).mode
    }

    pub fn armed(&self) -> bool {
        lock(&self.shared.obs).armed
    }

    pub fn param(&self, name: &str) -> Option<f64> {
        lock(&self.shared.obs).params.get(name)
    }

    pub fn security_counts(&self) -> FcSecurityCounts {
        lock(&self.shared.obs).security
    }

    /// Datagrams received and frames the crate's reader could not decode.
    pub fn datagram_counts(&self) -> (u64, u64) {
        let o = lock(&self.shared.obs);
        (o.datagrams, o.frames_undecodable)
    }

    /// Vision frames received but not fused (PX4: ODOMETRY with a MOCAP estimator type).
    pub fn vision_not_fused(&self) -> u64 {
        lock(&self.shared.obs).vision_not_fused
    }

    /// The EKF origin the companion set, if any (lat, lon in 1e-7 °; alt mm).
    pub fn ekf_origin(&self) -> Option<(i32, i32, i32)> {
        lock(&self.shared.obs).ekf_origin
    }
}

impl Drop for FlightController {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::ardupilot_angle_boost;

    #[test]
    fn ardupilot_angle_boost_is_one_over_cos_tilt_and_fades_out_past_84_degrees() {
        let at = |deg: f64| ardupilot_angle_boost(0.4, deg.to_radians().cos()) / 0.4;
        assert!((at(0.0) - 1.0).abs() < 1e-12);
        // 20°: 6.4 % more than asked.
        assert!((at(20.0) - 1.0 / 20f64.to_radians().cos()).abs() < 1e-12);
        assert!((at(20.0) - 1.0642).abs() < 1e-4);
        // cos tilt 0.1 (84.26°): the largest boost, 10 ×; beyond it the fade wins.
        assert!((ardupilot_angle_boost(0.4, 0.1) - 4.0).abs() < 1e-12);
        assert!((ardupilot_angle_boost(0.4, 0.05) - 2.0).abs() < 1e-12);
        assert_eq!(ardupilot_angle_boost(0.4, 0.0), 0.0);
        assert_eq!(ardupilot_angle_boost(0.4, -0.5), 0.0);
    }
}

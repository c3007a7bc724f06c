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

pub mod dataflash;
mod own_log;
pub mod params;
pub mod plant_vehicle;
pub mod px4_failsafe;
pub mod ulog;
pub mod vehicle;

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

struct Vision {
    at_s: f64,
    usec: u64,
    pos_ned: Vector3<f64>,
}

/// The receive thread: every datagram is handled at once, at the emulator's current time.
/// On the wall clock the thread also runs the autopilot as time passes.
fn receive_loop(sock: &UdpSocket, core: &Mutex<Emulator>, shared: &Shared, clock: ClockKind) {
    let mut buf = vec![0u8; 65_536];
    while !shared.stop.load(Ordering::Relaxed) {
        let got = match sock.recv_from(&mut buf) {
            Ok((n, from)) => Some((n, from)),
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                None
            }
            Err(_) => {
                std::thread::sleep(Duration::from_millis(5));
                None
            }
        };
        // A dead link: what arrives is lost on the way.
        let got = got.filter(|_| !shared.silent.load(Ordering::Acquire));
        let mut c = lock(core);
        if clock == ClockKind::Wall {
            c.now_s = c.wall_s();
        }
        if let Some((n, from)) = got {
            let new_peer = c.on_datagram(buf.get(..n).unwrap_or(&[]), from);
            // Greet a new peer at once: on a simulated clock that stands still (a lockstep
            // world before its first step) the 1 Hz heartbeat would never come.
            if new_peer {
                c.send_heartbeat();
            }
        }
        if clock == ClockKind::Wall {
            let now = c.now_s;
            c.tick(now);
        }
    }
}

struct Emulator {
    cfg: FcConfig,
    sock: Arc<UdpSocket>,
    vehicle: Box<dyn Vehicle>,
    shared: Arc<Shared>,
    signing: Option<SigningData>,
    /// The emulator's clock, s.
    now_s: f64,
    wall_start: Instant,
    /// Shortest vehicle step: 2 ms on the wall clock (the thread wakes more often than the
    /// plant needs), every sub-step on the simulated clock.
    min_step_s: f64,
    seq: u8,
    setpoint_times: VecDeque<f64>,
    /// Setpoints received but not yet seen by the inner loop (`setpoint_latency_s`).
    pending_targets: VecDeque<(f64, SET_ATTITUDE_TARGET_DATA)>,
    last_target: Option<SET_ATTITUDE_TARGET_DATA>,
    /// A setpoint arrived since the external mode was entered (the loss timer runs only then).
    target_since_mode: bool,
    vision: Option<Vision>,
    vel_ned: Vector3<f64>,
    /// Where the landing mode holds horizontally (NED x, y of the vision pose when it was
    /// entered); `None` without a fresh vision pose then: it descends level.
    land_hold_ned: Option<[f64; 2]>,
    intervals: HashMap<u32, (f64, f64)>,
    next_hb_s: f64,
    last_step_s: f64,
    /// ArduPilot: the last HEARTBEAT from its GCS (system MAV_GCS_SYSID); `None` until one
    /// came (ArduPilot's GCS failsafe is off until its GCS has been seen).
    gcs_seen_s: Option<f64>,
    /// ArduPilot's GCS failsafe is on.
    gcs_failsafe: bool,
    /// PX4: since when the land detector has said "landed" in the landing mode (the
    /// auto-disarm waits `COM_DISARM_LAND` after it).
    landed_since_s: Option<f64>,
    /// PX4's `_have_taken_off_since_arming`: its land detector said flying since the arm.
    flown_since_arm: bool,
    /// PX4: the mode its offboard-loss fallback chose (`px4_failsafe`); OFFBOARD again when
    /// the setpoints return, unless a commanded mode change or a disarm came first.
    offboard_fallback: Option<u32>,
    /// ArduPilot: GUID_TIMEOUT passed in GUIDED_NOGPS without a new target: level at the
    /// current heading, hold the altitude (climb rate 0), until the next target.
    guided_timed_out: bool,
    /// The firmware's own flight log (`FcConfig::log_path`).
    own_log: Option<own_log::OwnLog>,
}

impl Emulator {
    fn new(
        cfg: FcConfig,
        sock: Arc<UdpSocket>,
        vehicle: Box<dyn Vehicle>,
        shared: Arc<Shared>,
        clock: ClockKind,
    ) -> Self {
        let signing = cfg.signing.as_ref().map(|s| {
            SigningData::from_config(SigningConfig::new(s.key, 0, s.sign_outgoing, !s.require))
        });
        let own_log = cfg
            .log_path
            .as_deref()
            .and_then(|p| own_log::OwnLog::create(cfg.personality, p));
        Self {
            cfg,
            sock,
            vehicle,
            shared,
            signing,
            now_s: 0.0,
            wall_start: Instant::now(),
            min_step_s: match clock {
                ClockKind::Wall => 0.002,
                ClockKind::Simulated => 0.0,
            },
            seq: 0,
            setpoint_times: VecDeque::new(),
            pending_targets: VecDeque::new(),
            last_target: None,
            target_since_mode: false,
            vision: None,
            vel_ned: Vector3::zeros(),
            land_hold_ned: None,
            intervals: HashMap::new(),
            next_hb_s: 0.0,
            last_step_s: 0.0,
            gcs_seen_s: None,
            gcs_failsafe: false,
            landed_since_s: None,
            flown_since_arm: false,
            offboard_fallback: None,
            guided_timed_out: false,
            own_log,
        }
    }

    /// Write to the firmware's own log; a write that fails stops the log (said once).
    fn own_log(&mut self, f: impl FnOnce(&mut own_log::OwnLog) -> std::io::Result<()>) {
        if let Some(l) = self.own_log.as_mut()
            && let Err(e) = f(l)
        {
            eprintln!(
                "warning: emulated {:?}: its flight log stopped: {e}",
                self.cfg.personality
            );
            self.own_log = None;
        }
    }

    /// The firmware's log at `now`: attitude and outputs at 100 Hz, the status on change.
    fn own_log_tick(&mut self, now: f64) {
        if self.own_log.is_none() {
            return;
        }
        let (mode, armed) = {
            let o = lock(&self.shared.obs);
            (o.mode, o.armed)
        };
        // nav_state as PX4 numbers it (vehicle_status.msg): OFFBOARD 14, AUTO_LAND 18,
        // AUTO_LOITER 4, POSCTL 2, ALTCTL 1, MANUAL 0.
        let px4_nav_state = match mode {
            m if m == PX4_OFFBOARD => 14,
            m if m == self.land_mode() => 18,
            m if (m >> 16) & 0xff == 4 && (m >> 24) == 3 => 4,
            m if (m >> 16) & 0xff == 3 => 2,
            m if (m >> 16) & 0xff == 2 => 1,
            _ => 0,
        };
        let status = own_log::Status {
            custom_mode: mode,
            px4_nav_state,
            armed,
        };
        let vehicle = &self.vehicle;
        let sample = || own_log::VehicleSample {
            q_ned_frd: vehicle.attitude_ned_frd(),
            rotor_rad_s: vehicle.rotor_speeds_rad_s(),
            rotor_max_rad_s: vehicle.rotor_speed_max_rad_s(),
        };
        let r = match self.own_log.as_mut() {
            Some(l) => l.tick(now, status, sample),
            None => Ok(()),
        };
        self.own_log(|_| r);
    }

    fn wall_s(&self) -> f64 {
        self.wall_start.elapsed().as_secs_f64()
    }

    fn time_boot_ms(&self) -> u32 {
        (self.now_s * 1e3).clamp(0.0, f64::from(u32::MAX)) as u32
    }

    /// Handle one datagram from `from`. The sender becomes the peer (where replies and
    /// streams go, like PX4's UDP link) once one of its frames is accepted — so a datagram
    /// refused by signing cannot redirect the link. Returns whether the peer changed.
    fn on_datagram(&mut self, data: &[u8], from: SocketAddr) -> bool {
        lock(&self.shared.obs).datagrams += 1;
        let mut new_peer = false;
        // The crate's signed reader skips refused frames silently: count the frames in the
        // datagram without signing, then subtract the ones the signed reader delivers.
        let framed = if self.signing.is_some() {
            let mut plain = MavlinkReader::new(data);
            let mut n = 0u64;
            loop {
                match plain.read_any_raw_message::<MavMessage>() {
                    Ok(_) => n += 1,
                    Err(::mavlink::error::MessageReadError::Io(_)) => break,
                    Err(_) => {}
                }
            }
            Some(n)
        } else {
            None
        };
        let mut delivered = 0u64;
        let mut reader = MavlinkReader::new(data);
        loop {
            let raw = reader.read_any_raw_message_signed::<MavMessage>(self.signing.as_ref());
            let raw = match raw {
                Ok(r) => r,
                Err(::mavlink::error::MessageReadError::Io(_)) => break,
                Err(_) => {
                    lock(&self.shared.obs).frames_undecodable += 1;
                    continue;
                }
            };
            delivered += 1;
            if delivered == 1 {
                let mut o = lock(&self.shared.obs);
                new_peer = o.peer != Some(from);
                o.peer = Some(from);
            }
            let (version, signed) = match &raw {
                MAVLinkMessageRaw::V1(_) => (MavlinkVersion::V1, false),
                MAVLinkMessageRaw::V2(r) => {
                    (MavlinkVersion::V2, r.incompatibility_flags() & 1 != 0)
                }
            };
            let Ok(msg) = MavMessage::parse(version, raw.message_id(), raw.payload()) else {
                lock(&self.shared.obs).frames_undecodable += 1;
                continue;
            };
            let rec = Received {
                t_s: self.now_s,
                sysid: raw.system_id() as u8,
                compid: raw.component_id(),
                seq: raw.sequence(),
                signed,
                msg: msg.clone(),
            };
            if self.cfg.record {
                lock(&self.shared.obs).received.push(rec);
            }
            self.on_message(raw.system_id() as u8, raw.component_id(), msg);
        }
        if let Some(n) = framed {
            lock(&self.shared.obs).security.signing_rejected += n.saturating_sub(delivered);
        }
        new_peer
    }

    /// Whether a setpoint or vision pose from (sys, comp) may be used; counts it if not.
    fn companion_input_ok(&self, sys: u8, comp: u8) -> bool {
        let ok = self.cfg.companion.is_none_or(|c| c == (sys, comp));
        if !ok {
            lock(&self.shared.obs).security.foreign_inputs += 1;
        }
        ok
    }

    fn mode(&self) -> u32 {
        lock(&self.shared.obs).mode
    }

    fn armed(&self) -> bool {
        lock(&self.shared.obs).armed
    }

    fn external_mode(&self) -> u32 {
        match self.cfg.personality {
            Personality::Px4 => PX4_OFFBOARD,
            Personality::Ardupilot => AC_GUIDED_NOGPS,
        }
    }

    fn land_mode(&self) -> u32 {
        match self.cfg.personality {
            Personality::Px4 => PX4_AUTO_LAND,
            Personality::Ardupilot => AC_LAND,
        }
    }

    fn stream_ok(&self, now: f64) -> bool {
        let recent = self
            .setpoint_times
            .iter()
            .filter(|t| now - **t <= 1.0)
            .count();
        let fresh = self
            .setpoint_times
            .back()
            .is_some_and(|t| now - *t <= STREAM_MAX_AGE_S);
        recent >= STREAM_MIN_COUNT && fresh
    }

    fn vision_ok(&self, now: f64) -> bool {
        self.vision
            .as_ref()
            .is_some_and(|v| now - v.at_s <= VISION_MAX_AGE_S)
    }

    fn for_us(&self, target_system: u8, target_component: u8) -> bool {
        (target_system == 0 || target_system == self.cfg.sysid)
            && (target_component == 0 || target_component == self.cfg.compid)
    }

    // SET_MODE is superseded by DO_SET_MODE, but QGroundControl and MAVProxy still send it,
    // so the emulator accepts both as the firmwares do.
    #[allow(deprecated)]
    fn on_message(&mut self, from_sys: u8, from_comp: u8, msg: MavMessage) {
        let now = self.now_s;
        match msg {
            // ArduPilot's GCS failsafe watches the heartbeat of one system, its GCS (any
            // component of it: the companion's 191 included).
            MavMessage::HEARTBEAT(_)
                if self.cfg.personality == Personality::Ardupilot
                    && self.gcs_sysid() == Some(from_sys) =>
            {
                self.gcs_seen_s = Some(now);
            }
            MavMessage::SET_ATTITUDE_TARGET(d)
                if self.for_us(d.target_system, d.target_component)
                    && self.companion_input_ok(from_sys, from_comp) =>
            {
                if self.setpoint_times.len() >= 16 {
                    self.setpoint_times.pop_front();
                }
                self.setpoint_times.push_back(now);
                let thrust = self.interpret_thrust(d.thrust);
                let q_wxyz = d.q;
                if self.cfg.setpoint_latency_s > 0.0 {
                    self.pending_targets
                        .push_back((now + self.cfg.setpoint_latency_s, d));
                } else {
                    self.last_target = Some(d);
                }
                if self.mode() == self.external_mode() {
                    self.target_since_mode = true;
                }
                self.guided_timed_out = false;
                {
                    let mut o = lock(&self.shared.obs);
                    if self.cfg.record {
                        o.interpreted.push(Interpreted { q_wxyz, thrust });
                    }
                    o.setpoints_rx += 1;
                }
                self.shared.setpoint_cv.notify_all();
            }
            MavMessage::COMMAND_LONG(c)
                if self.for_us(c.target_system, c.target_component)
                    && c.command == MavCmd::MAV_CMD_DO_SET_MODE
                    && self.shared.ignore_land.load(Ordering::Acquire)
                    && self.custom_mode_param(c.param2, c.param3) == self.land_mode() => {}
            MavMessage::SET_MODE(m)
                if m.target_system == self.cfg.sysid
                    && self.shared.ignore_land.load(Ordering::Acquire)
                    && m.custom_mode == self.land_mode() => {}
            MavMessage::COMMAND_LONG(c) if self.for_us(c.target_system, c.target_component) => {
                let result =
                    self.on_command(c.command, [c.param1, c.param2, c.param3], c.param2, now);
                self.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: c.command,
                    result,
                    progress: 0,
                    result_param2: 0,
                    target_system: from_sys,
                    target_component: from_comp,
                }));
            }
            MavMessage::SET_MODE(m) if m.target_system == self.cfg.sysid => {
                let r = self.request_mode(m.custom_mode, now);
                self.send(MavMessage::COMMAND_ACK(COMMAND_ACK_DATA {
                    command: MavCmd::MAV_CMD_DO_SET_MODE,
                    result: r,
                    progress: 0,
                    result_param2: 0,
                    target_system: from_sys,
                    target_component: from_comp,
                }));
            }
            MavMessage::PARAM_REQUEST_READ(r)
                if self.for_us(r.target_system, r.target_component) =>
            {
                let name = cstr(&r.param_id);
                let idx = if r.param_index >= 0 {
                    Some(r.param_index as usize)
                } else {
                    lock(&self.shared.obs).params.index_of(&name)
                };
                // PX4 and ArduPilot answer an unknown name with silence (newer PX4 with
                // PARAM_ERROR); the requester times out.
                if let Some(i) = idx {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_REQUEST_LIST(r)
                if self.for_us(r.target_system, r.target_component) =>
            {
                let n = lock(&self.shared.obs).params.len();
                for i in 0..n {
                    self.send_param(i);
                }
            }
            MavMessage::PARAM_SET(s) if self.for_us(s.target_system, s.target_component) => {
                let name = cstr(&s.param_id);
                let idx = {
                    let mut o = lock(&self.shared.obs);
                    let v = o.params.from_wire(s.param_type, s.param_value);
                    if o.params.set(&name, v) {
                        o.params.index_of(&name)
                    } else {
                        None
                    }
                };
                if let Some(i) = idx {
                    self.send_param(i);
                }
            }
            MavMessage::ODOMETRY(o) if self.companion_input_ok(from_sys, from_comp) => {
                // PX4 fuses ODOMETRY as external vision only for these estimator types; a
                // MOCAP one goes to a topic EKF2 never reads.
                use ::mavlink::dialects::ardupilotmega::MavEstimatorType as E;
                let fused = self.cfg.personality != Personality::Px4
                    || matches!(
                        o.estimator_type,
                        E::MAV_ESTIMATOR_TYPE_UNKNOWN
                            | E::MAV_ESTIMATOR_TYPE_NAIVE
                            | E::MAV_ESTIMATOR_TYPE_VISION
                            | E::MAV_ESTIMATOR_TYPE_VIO
                    );
                if fused {
                    self.on_vision(now, o.time_usec, Vector3::new(o.x, o.y, o.z).cast());
                } else {
                    lock(&self.shared.obs).vision_not_fused += 1;
                }
            }
            MavMessage::VISION_POSITION_ESTIMATE(v)
                if self.companion_input_ok(from_sys, from_comp) =>
            {
                self.on_vision(now, v.usec, Vector3::new(v.x, v.y, v.z).cast());
            }
            // Real ArduPilot without GPS has no EKF origin until one is set, and its LAND
            // without a position then works on location (0, 0, 0) (SITL: a PANIC).
            #[allow(deprecated)] // superseded by a command; ArduPilot 4.5–4.7 take the message
            MavMessage::SET_GPS_GLOBAL_ORIGIN(g)
                if self.companion_input_ok(from_sys, from_comp)
                    && !(g.latitude == 0 && g.longitude == 0) =>
            {
                lock(&self.shared.obs).ekf_origin = Some((g.latitude, g.longitude, g.altitude));
            }
            _ => {}
        }
    }

    /// ArduPilot's angle boost on the companion's thrust (`ATC_ANGLE_BOOST`, default on;
    /// `hw/ardupilot.parm` turns it off).
    fn angle_boost(&self) -> bool {
        self.cfg.personality == Personality::Ardupilot
            && lock(&self.shared.obs)
                .params
                .get("ATC_ANGLE_BOOST")
                .unwrap_or(1.0)
                != 0.0
    }

    fn interpret_thrust(&self, thrust: f32) -> ThrustCommand {
        let t = f64::from(thrust);
        match self.cfg.personality {
            Personality::Px4 => ThrustCommand::Normalised(t),
            Personality::Ardupilot => {
                let opts = lock(&self.shared.obs)
                    .params
                    .get("GUID_OPTIONS")
                    .unwrap_or(0.0) as i64;
                if opts & 8 != 0 {
                    ThrustCommand::Normalised(t)
                } else {
                    ThrustCommand::ClimbRate(t)
                }
            }
        }
    }

    fn on_vision(&mut self, now: f64, usec: u64, pos_ned: Vector3<f64>) {
        if !pos_ned.iter().all(|c| c.is_finite()) {
            return;
        }
        if let Some(prev) = &self.vision
            && usec > prev.usec
        {
            let dt = (usec - prev.usec) as f64 * 1e-6;
            self.vel_ned = (pos_ned - prev.pos_ned) / dt;
        }
        self.vision = Some(Vision {
            at_s: now,
            usec,
            pos_ned,
        });
        self.own_log(|l| l.vision(now, usec, &pos_ned));
    }

    /// The custom mode DO_SET_MODE's param2/param3 ask for.
    fn custom_mode_param(&self, p2: f32, p3: f32) -> u32 {
        match self.cfg.personality {
            Personality::Px4 => ((p2 as u32) << 16) | ((p3 as u32) << 24),
            Personality::Ardupilot => p2 as u32,
        }
    }

    fn on_command(&mut self, cmd: MavCmd, p: [f32; 3], p2: f32, now: f64) -> MavResult {
        match cmd {
            MavCmd::MAV_CMD_DO_SET_MODE => {
                let custom = self.custom_mode_param(p[1], p[2]);
                self.request_mode(custom, now)
            }
            MavCmd::MAV_CMD_COMPONENT_ARM_DISARM => {
                if p[0] >= 0.5 {
                    self.request_arm(now)
                } else {
                    self.request_disarm(p[1])
                }
            }
            MavCmd::MAV_CMD_SET_MESSAGE_INTERVAL => {
                let id = p[0] as u32;
                if !STREAMABLE.contains(&id) {
                    return MavResult::MAV_RESULT_UNSUPPORTED;
                }
                if p2 < 0.0 {
                    self.intervals.remove(&id);
                } else {
                    let us = if p2 == 0.0 { 250_000.0 } else { f64::from(p2) };
                    self.intervals.insert(id, (us * 1e-6, now));
                }
                MavResult::MAV_RESULT_ACCEPTED
            }
            _ => MavResult::MAV_RESULT_UNSUPPORTED,
        }
    }

    /// A disarm command. Both firmwares refuse one while their land detector says the
    /// vehicle is flying, unless forced (param 2 = 21196): PX4 `Commander::disarm` ("Disarming
    /// denied: not landed", TEMPORARILY_REJECTED, measured), ArduPilot
    /// `AP_Arming_Copter::disarm` (no text, FAILED, measured).
    fn request_disarm(&mut self, param2: f32) -> MavResult {
        const FORCE: f32 = 21196.0;
        let forced = (param2 - FORCE).abs() < 0.5;
        if self.armed() && !forced && self.vehicle.flying() {
            return match self.cfg.personality {
                Personality::Px4 => {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_CRITICAL,
                        "Disarming denied: not landed",
                    );
                    MavResult::MAV_RESULT_TEMPORARILY_REJECTED
                }
                Personality::Ardupilot => MavResult::MAV_RESULT_FAILED,
            };
        }
        self.set_armed(false);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn request_mode(&mut self, custom: u32, now: f64) -> MavResult {
        if self.shared.refuse_land.load(Ordering::Acquire)
            && custom == self.land_mode()
            && custom != self.mode()
        {
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Land mode denied");
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.shared.refuse_modes.load(Ordering::Acquire) && custom != self.mode() {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("Mode change to {custom} denied"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        let known = match self.cfg.personality {
            Personality::Px4 => PX4_KNOWN.contains(&custom),
            Personality::Ardupilot => AC_KNOWN.contains(&custom),
        };
        if !known {
            self.statustext(
                MavSeverity::MAV_SEVERITY_WARNING,
                &format!("Unknown mode {custom}"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.cfg.personality == Personality::Px4
            && custom == PX4_OFFBOARD
            && !self.stream_ok(now)
        {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Offboard refused: no setpoint stream (< 2 Hz)",
            );
            return MavResult::MAV_RESULT_TEMPORARILY_REJECTED;
        }
        // A commanded mode is the user's intention now: no return to OFFBOARD by itself.
        self.offboard_fallback = None;
        self.set_mode(custom);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn request_arm(&mut self, now: f64) -> MavResult {
        let prefix = match self.cfg.personality {
            Personality::Px4 => "Arming denied",
            Personality::Ardupilot => "PreArm",
        };
        if self.cfg.require_vision_to_arm && !self.vision_ok(now) {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("{prefix}: no vision position estimate"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.gcs_failsafe {
            self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Arm: GCS failsafe on");
            return MavResult::MAV_RESULT_DENIED;
        }
        // PX4 under mocap alone, without a remote (as PX4 SITL): the manual modes need manual
        // control, Hold / Return / Mission a global position, Land prevents arming
        // (`ModeUtil/mode_requirements.cpp`, `ModeChecks`): of the modes it knows only OFFBOARD
        // can arm. Commander says only this.
        if self.cfg.personality == Personality::Px4 && self.mode() != PX4_OFFBOARD {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                "Arming denied: Resolve system health failures first",
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        if self.mode() == self.external_mode()
            && self.cfg.personality == Personality::Px4
            && !self.stream_ok(now)
        {
            self.statustext(
                MavSeverity::MAV_SEVERITY_CRITICAL,
                &format!("{prefix}: offboard setpoint stream lost"),
            );
            return MavResult::MAV_RESULT_DENIED;
        }
        self.set_armed(true);
        MavResult::MAV_RESULT_ACCEPTED
    }

    fn set_mode(&mut self, custom: u32) {
        let changed = {
            let mut o = lock(&self.shared.obs);
            let c = o.mode != custom;
            o.mode = custom;
            c
        };
        if changed {
            self.target_since_mode = false;
            self.guided_timed_out = false;
            // PX4's AUTO.LAND and ArduPilot's LAND hold the position where they began when
            // the estimator has one (here: a fresh vision pose); without one they descend
            // level and drift.
            self.land_hold_ned = if custom == self.land_mode() && self.vision_ok(self.now_s) {
                self.vision.as_ref().map(|v| [v.pos_ned.x, v.pos_ned.y])
            } else {
                None
            };
            self.send_heartbeat();
        }
    }

    fn set_armed(&mut self, armed: bool) {
        let changed = {
            let mut o = lock(&self.shared.obs);
            let c = o.armed != armed;
            o.armed = armed;
            c
        };
        if changed {
            if armed {
                self.vehicle.on_arm();
            }
            self.send_heartbeat();
        }
    }

    /// ArduPilot's MAV_GCS_SYSID (SYSID_MYGCS before 4.7).
    fn gcs_sysid(&self) -> Option<u8> {
        let o = lock(&self.shared.obs);
        o.params
            .get("MAV_GCS_SYSID")
            .or_else(|| o.params.get("SYSID_MYGCS"))
            .map(|v| v.clamp(0.0, 255.0) as u8)
    }

    /// ArduPilot's `failsafe_gcs_check`: once its GCS has been seen, FS_GCS_TIMEOUT without
    /// that GCS's heartbeat turns the failsafe on ("GCS Failsafe"; airborne, every action
    /// without GPS ends in LAND; on the ground nothing moves but arming is refused), and its
    /// next heartbeat clears it.
    fn check_gcs_failsafe(&mut self, now: f64) {
        if self.cfg.personality != Personality::Ardupilot {
            return;
        }
        let (enable, timeout) = {
            let o = lock(&self.shared.obs);
            (
                o.params.get("FS_GCS_ENABLE").unwrap_or(0.0),
                o.params.get("FS_GCS_TIMEOUT").unwrap_or(5.0),
            )
        };
        let Some(seen) = self.gcs_seen_s else {
            return;
        };
        if enable == 0.0 {
            return;
        }
        let lost = now - seen > timeout;
        if lost && !self.gcs_failsafe {
            self.gcs_failsafe = true;
            let land = self.land_mode();
            let airborne = self.armed() && !self.vehicle.landed();
            let what = if airborne {
                "GCS Failsafe - Landing"
            } else {
                "GCS Failsafe"
            };
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, what);
            if airborne && self.mode() != land {
                lock(&self.shared.obs).failsafes.push(Failsafe {
                    t_s: now,
                    reason: what.to_string(),
                    new_mode: land,
                });
                self.set_mode(land);
            }
        } else if !lost && self.gcs_failsafe {
            self.gcs_failsafe = false;
            self.statustext(MavSeverity::MAV_SEVERITY_WARNING, "GCS Failsafe Cleared");
        }
    }

    /// PX4's offboard-loss fallback (`px4_failsafe`): "Failsafe activated", then the mode of
    /// `COM_OBL_RC_ACT` (default Position), or a disarm for 7.
    fn px4_offboard_lost(&mut self, now: f64) {
        let act = lock(&self.shared.obs)
            .params
            .get("COM_OBL_RC_ACT")
            .unwrap_or(0.0);
        self.statustext(MavSeverity::MAV_SEVERITY_CRITICAL, "Failsafe activated");
        match px4_failsafe::offboard_loss_action(act) {
            px4_failsafe::OffboardLossAction::Mode { custom, name } => {
                lock(&self.shared.obs).failsafes.push(Failsafe {
                    t_s: now,
                    reason: format!("offboard control lost: {name} (COM_OBL_RC_ACT {act})"),
                    new_mode: custom,
                });
                self.set_mode(custom);
                self.offboard_fallback = Some(custom);
            }
            px4_failsafe::OffboardLossAction::Disarm => {
                let mode = self.mode();
                lock(&self.shared.obs).failsafes.push(Failsafe {
                    t_s: now,
                    reason: format!("offboard control lost: Disarm (COM_OBL_RC_ACT {act})"),
                    new_mode: mode,
                });
                self.set_armed(false);
            }
        }
    }

    /// PX4's mode fallback clears with its condition: setpoints fresh again (within
    /// `COM_OF_LOSS_T`) while still in the fallback's mode → OFFBOARD, the mode the user
    /// intended all along (no announcement).
    fn px4_offboard_regained(&mut self, now: f64) {
        let Some(fallback) = self.offboard_fallback else {
            return;
        };
        if !self.armed() || self.mode() != fallback {
            self.offboard_fallback = None;
            return;
        }
        let timeout = lock(&self.shared.obs)
            .params
            .get("COM_OF_LOSS_T")
            .unwrap_or(1.0);
        let fresh = self
            .setpoint_times
            .back()
            .is_some_and(|t| now - *t <= timeout);
        if fresh {
            self.offboard_fallback = None;
            self.set_mode(PX4_OFFBOARD);
            // The setpoint that brought it back counts: the loss timer runs from it.
            self.target_since_mode = true;
        }
    }

    fn tick(&mut self, now: f64) {
        while self
            .pending_targets
            .front()
            .is_some_and(|(due, _)| *due <= now + 1e-12)
        {
            if let Some((_, d)) = self.pending_targets.pop_front() {
                self.own_log(|l| l.setpoint(now, &d));
                self.last_target = Some(d);
            }
        }
        // Failsafe: the external mode with a stale setpoint stream.
        if self.mode() == self.external_mode() && self.target_since_mode {
            let param = match self.cfg.personality {
                Personality::Px4 => "COM_OF_LOSS_T",
                Personality::Ardupilot => "GUID_TIMEOUT",
            };
            let timeout = lock(&self.shared.obs).params.get(param).unwrap_or(1.0);
            let stale = self
                .setpoint_times
                .back()
                .is_none_or(|t| now - *t > timeout);
            if stale {
                match self.cfg.personality {
                    Personality::Px4 => self.px4_offboard_lost(now),
                    // ArduPilot (`ModeGuided::angle_control_run`): no announcement, no mode
                    // change; level at the target's heading and climb rate 0 until the next
                    // target. Recorded here once per timeout.
                    Personality::Ardupilot if !self.guided_timed_out => {
                        self.guided_timed_out = true;
                        let mode = self.mode();
                        lock(&self.shared.obs).failsafes.push(Failsafe {
                            t_s: now,
                            reason: "GUID_TIMEOUT: no attitude target; level, hold altitude"
                                .to_string(),
                            new_mode: mode,
                        });
                    }
                    Personality::Ardupilot => {}
                }
            }
        }
        self.px4_offboard_regained(now);

        self.check_gcs_failsafe(now);

        let dt = now - self.last_step_s;
        if dt > 0.0 && dt >= self.min_step_s {
            self.last_step_s = now;
            let cmd = self.vehicle_command();
            self.vehicle.step(&cmd, dt);
        }
        self.own_log_tick(now);

        // PX4's land detector / ArduPilot's land complete. ArduPilot disarms at once on the
        // ground in LAND (mode_land.cpp). PX4 disarms `COM_DISARM_LAND` (2 s; ≤ 0: never)
        // after its detector said landed, in any mode, once it has taken off since arming
        // (`Commander`, `_auto_disarm_landed`; measured in PX4 SITL: landed 1.4 s after the
        // touchdown, disarmed 2.0 s later).
        if self.armed() && self.vehicle.flying() {
            self.flown_since_arm = true;
        }
        if !self.armed() {
            self.flown_since_arm = false;
        }
        match self.cfg.personality {
            Personality::Ardupilot => {
                if self.armed() && self.mode() == self.land_mode() && self.vehicle.landed() {
                    self.statustext(
                        MavSeverity::MAV_SEVERITY_INFO,
                        "Landing detected, disarming",
                    );
                    self.set_armed(false);
                }
            }
            Personality::Px4 => {
                if !(self.armed() && self.flown_since_arm && self.vehicle.landed()) {
                    self.landed_since_s = None;
                } else {
                    let since = match self.landed_since_s {
                        Some(t) => t,
                        None => {
                            self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Landing detected");
                            self.landed_since_s = Some(now);
                            now
                        }
                    };
                    let delay = lock(&self.shared.obs)
                        .params
                        .get("COM_DISARM_LAND")
                        .unwrap_or(2.0);
                    if delay > 0.0 && now - since >= delay {
                        self.statustext(MavSeverity::MAV_SEVERITY_INFO, "Disarmed by landing");
                        self.landed_since_s = None;
                        self.set_armed(false);
                    }
                }
            }
        }

        if now >= self.next_hb_s {
            self.send_heartbeat();
        }
        let due: Vec<u32> = self
            .intervals
            .iter()
            .filter(|(_, (_, next))| now >= *next)
            .map(|(id, _)| *id)
            .collect();
        for id in due {
            if let Some((period, next)) = self.intervals.get_mut(&id) {
                *next = (*next + *period).max(now);
            }
            self.send_stream(id);
        }
    }

    fn vehicle_command(&self) -> VehicleCommand {
        // Level, keeping the heading (NED yaw of the body).
        let (_, _, yaw) = self.vehicle.attitude_ned_frd().euler_angles();
        let level = UnitQuaternion::from_euler_angles(0.0, 0.0, yaw);
        if !self.armed() {
            return VehicleCommand {
                q_ned_frd: self.vehicle.attitude_ned_frd(),
                thrust: ThrustCommand::Idle,
            };
        }
        if self.mode() == self.external_mode() && self.guided_timed_out {
            return VehicleCommand {
                q_ned_frd: level,
                thrust: ThrustCommand::ClimbRate(0.5),
            };
        }
        if self.mode() == self.external_mode()
            && let Some(t) = &self.last_target
        {
            let [w, x, y, z] = t.q.map(f64::from);
            let q = Quaternion::new(w, x, y, z);
            if q.coords.iter().all(|c| c.is_finite()) && q.norm() > 1e-3 {
                let thrust = match self.interpret_thrust(t.thrust) {
                    ThrustCommand::Normalised(u) if self.angle_boost() => {
                        // Body z against the vertical: cos of the tilt (roll and pitch).
                        let cos_tilt = (self.vehicle.attitude_ned_frd() * Vector3::z()).z;
                        ThrustCommand::Normalised(ardupilot_angle_boost(u, cos_tilt))
                    }
                    other => other,
                };
                return VehicleCommand {
                    q_ned_frd: UnitQuaternion::from_quaternion(q),
                    thrust,
                };
            }
        }
        if self.mode() == self.land_mode() {
            return VehicleCommand {
                q_ned_frd: self.land_attitude(yaw).unwrap_or(level),
                thrust: ThrustCommand::Descend,
            };
        }
        // PX4 in the offboard-loss fallback's Position / Altitude without a remote: the
        // flight task cannot run; the position controller's failsafe setpoint holds zero
        // horizontal velocity (level without a velocity estimate) and descends at the land
        // speed.
        if self.offboard_fallback == Some(self.mode())
            && px4_failsafe::needs_manual_control(self.mode())
        {
            return VehicleCommand {
                q_ned_frd: self.hold_attitude(yaw, None).unwrap_or(level),
                thrust: ThrustCommand::Descend,
            };
        }
        // Any other mode with the sticks centred: level, hold the altitude.
        VehicleCommand {
            q_ned_frd: level,
            thrust: ThrustCommand::ClimbRate(0.5),
        }
    }

    /// The landing mode's horizontal position hold, as the firmwares' position controllers
    /// run it: velocity setpoint `P_pos (hold − p)`, acceleration `P_vel (v_sp − v)`, turned
    /// into a tilt at the current heading and limited to the landing tilt (PX4
    /// `MPC_XY_P`, `MPC_XY_VEL_P_ACC`, `MPC_TILTMAX_LND`; ArduPilot `PSC_POSXY_P`,
    /// `PSC_VELXY_P` and its landing angle limit). `None` (descend level) without a hold
    /// point or once the vision pose is stale: the estimator has no position then.
    fn land_attitude(&self, yaw: f64) -> Option<UnitQuaternion<f64>> {
        let hold = self.land_hold_ned?;
        self.hold_attitude(yaw, Some(hold))
    }

    /// The horizontal hold of [`Self::land_attitude`]: towards `hold` (NED x, y), or, with
    /// `None`, zero velocity alone (PX4's failsafe setpoint; tilt limit `MPC_TILTMAX_AIR`).
    fn hold_attitude(&self, yaw: f64, hold: Option<[f64; 2]>) -> Option<UnitQuaternion<f64>> {
        if !self.vision_ok(self.now_s) {
            return None;
        }
        let v = self.vision.as_ref()?;
        let (kp, kv, tilt_max_deg) = {
            let o = lock(&self.shared.obs);
            match self.cfg.personality {
                Personality::Px4 => (
                    o.params.get("MPC_XY_P").unwrap_or(0.95),
                    o.params.get("MPC_XY_VEL_P_ACC").unwrap_or(1.8),
                    if hold.is_some() {
                        o.params.get("MPC_TILTMAX_LND").unwrap_or(12.0)
                    } else {
                        o.params.get("MPC_TILTMAX_AIR").unwrap_or(45.0)
                    },
                ),
                Personality::Ardupilot => (
                    o.params.get("PSC_POSXY_P").unwrap_or(1.0),
                    o.params.get("PSC_VELXY_P").unwrap_or(2.0),
                    LAND_TILT_MAX_DEG_ARDUPILOT,
                ),
            }
        };
        // Without a hold point the velocity setpoint is zero.
        let e = hold.map_or([0.0, 0.0], |h| [h[0] - v.pos_ned.x, h[1] - v.pos_ned.y]);
        let a = [
            kv * (kp * e[0] - self.vel_ned.x),
            kv * (kp * e[1] - self.vel_ned.y),
        ];
        if !(a[0].is_finite() && a[1].is_finite()) {
            return None;
        }
        // Heading frame: forward, right. Forward acceleration is nose down (negative FRD
        // pitch), rightward acceleration is right wing down (positive roll).
        let (s, c) = yaw.sin_cos();
        let fwd = c * a[0] + s * a[1];
        let right = -s * a[0] + c * a[1];
        let g = 9.80665;
        let lim = tilt_max_deg.to_radians();
        let pitch = (-fwd / g).atan().clamp(-lim, lim);
        let roll = (right / g).atan().clamp(-lim, lim);
        Some(UnitQuaternion::from_euler_angles(roll, pitch, yaw))
    }

    fn send(&mut self, msg: MavMessage) {
        if self.shared.silent.load(Ordering::Acquire) {
            return;
        }
        let header = MavHeader {
            system_id: u32::from(self.cfg.sysid),
            component_id: self.cfg.compid,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut out = Vec::with_capacity(300);
        if ::mavlink::write_v2_msg_signed(&mut out, header, &msg, self.signing.as_ref()).is_err() {
            return;
        }
        let peer = lock(&self.shared.obs).peer;
        if let Some(p) = peer {
            let _ = self.sock.send_to(&out, p);
        }
    }

    fn send_heartbeat(&mut self) {
        self.next_hb_s = self.now_s + self.cfg.heartbeat_period.as_secs_f64();
        if self.shared.heartbeat_silent.load(Ordering::Acquire) {
            return;
        }
        let (mode, armed) = {
            let o = lock(&self.shared.obs);
            (o.mode, o.armed)
        };
        let mut base = MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED;
        if armed {
            base |= MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED;
        }
        let autopilot = match self.cfg.personality {
            Personality::Px4 => MavAutopilot::MAV_AUTOPILOT_PX4,
            Personality::Ardupilot => MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
        };
        self.send(MavMessage::HEARTBEAT(HEARTBEAT_DATA {
            custom_mode: mode,
            mavtype: MavType::MAV_TYPE_QUADROTOR,
            autopilot,
            base_mode: base,
            system_status: if armed {
                MavState::MAV_STATE_ACTIVE
            } else {
                MavState::MAV_STATE_STANDBY
            },
            mavlink_version: 3,
        }));
    }

    fn send_stream(&mut self, id: u32) {
        let ms = self.time_boot_ms();
        let msg = match id {
            31 => {
                let q = self.vehicle.attitude_ned_frd();
                let r = self.vehicle.rates_frd_rad_s();
                MavMessage::ATTITUDE_QUATERNION(ATTITUDE_QUATERNION_DATA {
                    time_boot_ms: ms,
                    q1: q.w as f32,
                    q2: q.i as f32,
                    q3: q.j as f32,
                    q4: q.k as f32,
                    rollspeed: r.x as f32,
                    pitchspeed: r.y as f32,
                    yawspeed: r.z as f32,
                    ..ATTITUDE_QUATERNION_DATA::DEFAULT
                })
            }
            32 => {
                // No vision yet: no position estimate to report.
                let Some(v) = &self.vision else { return };
                MavMessage::LOCAL_POSITION_NED(LOCAL_POSITION_NED_DATA {
                    time_boot_ms: ms,
                    x: v.pos_ned.x as f32,
                    y: v.pos_ned.y as f32,
                    z: v.pos_ned.z as f32,
                    vx: self.vel_ned.x as f32,
                    vy: self.vel_ned.y as f32,
                    vz: self.vel_ned.z as f32,
                })
            }
            1 => MavMessage::SYS_STATUS(SYS_STATUS_DATA {
                voltage_battery: 16_200,
                current_battery: -1,
                battery_remaining: 90,
                ..SYS_STATUS_DATA::DEFAULT
            }),
            147 => {
                let mut voltages = [u16::MAX; 10];
                voltages[..4].copy_from_slice(&[4050; 4]);
                MavMessage::BATTERY_STATUS(BATTERY_STATUS_DATA {
                    voltages,
                    battery_remaining: 90,
                    current_battery: -1,
                    ..BATTERY_STATUS_DATA::DEFAULT
                })
            }
            _ => return,
        };
        self.send(msg);
    }

    fn send_param(&mut self, i: usize) {
        let msg = {
            let o = lock(&self.shared.obs);
            let Some(p) = o.params.by_index(i) else {
                return;
            };
            let mut id = [0u8; 16];
            for (d, s) in id.iter_mut().zip(p.name.bytes()) {
                *d = s;
            }
            MavMessage::PARAM_VALUE(PARAM_VALUE_DATA {
                param_value: o.params.wire_value(p),
                param_count: o.params.len() as u16,
                param_index: i as u16,
                param_id: CharArray::from(id),
                param_type: p.ty,
            })
        };
        self.send(msg);
    }

    fn statustext(&mut self, severity: MavSeverity, text: &str) {
        let mut t = [0u8; 50];
        for (d, s) in t.iter_mut().zip(text.bytes()) {
            *d = s;
        }
        // STATUSTEXT carries at most 50 bytes; record what actually went out.
        let n = text.len().min(t.len());
        lock(&self.shared.obs)
            .statustexts_sent
            .push(String::from_utf8_lossy(&t[..n]).into_owned());
        self.send(MavMessage::STATUSTEXT(STATUSTEXT_DATA {
            severity,
            text: CharArray::from(t),
            id: 0,
            chunk_seq: 0,
        }));
    }
}

fn cstr<const N: usize>(c: &CharArray<N>) -> String {
    let b: &[u8] = &c[..];
    let end = b.iter().position(|&x| x == 0).unwrap_or(b.len());
    String::from_utf8_lossy(b.get(..end).unwrap_or(b)).into_owned()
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

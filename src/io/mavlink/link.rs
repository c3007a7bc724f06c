//! The autopilot link: one service thread that receives, decodes, tracks the autopilot and
//! sends our 1 Hz heartbeat; a send path the control loop calls directly; and the request /
//! acknowledge protocols (commands, parameters) on top.
//!
//! Protocols (<https://mavlink.io/en/services/>):
//! * Heartbeat: we are MAV_TYPE_ONBOARD_CONTROLLER / MAV_AUTOPILOT_INVALID, component 191
//!   (MAV_COMP_ID_ONBOARD_COMPUTER), at 1 Hz. The autopilot's heartbeat gives mode
//!   (custom_mode), armed (base_mode bit 7) and system status; silence for longer than the
//!   heartbeat timeout is reported as [`LinkEvent::HeartbeatLost`].
//! * Command protocol: COMMAND_LONG, answered by COMMAND_ACK; resent with `confirmation`
//!   incremented when no ACK comes within the per-attempt timeout, a bounded number of times;
//!   MAV_RESULT_IN_PROGRESS extends the wait. Mode and arming changes are also confirmed in
//!   the autopilot's heartbeat, because an ACK only says the request was accepted.
//! * Parameter protocol: PARAM_REQUEST_READ by name → PARAM_VALUE. PX4 encodes integer
//!   parameters bytewise in the float field, ArduPilot casts them to float.
//! * Message intervals: MAV_CMD_SET_MESSAGE_INTERVAL (511), param1 = message id, param2 =
//!   interval in µs.
//! * TIMESYNC: the autopilot's requests (tc1 = 0) are answered with our clock, which is the
//!   clock of the vision capture stamps, so PX4 can map them to its own time base.
//!
//! Profiles: `px4` switches to OFFBOARD only while a setpoint stream of ≥ 2 Hz is running
//! (PX4 refuses otherwise, and leaves OFFBOARD when it stops for COM_OF_LOSS_T, which the link
//! reads); `ardupilot` uses GUIDED_NOGPS and refuses to engage or arm unless GUID_OPTIONS has
//! bit 3 (value 8) set, because without it ArduPilot reads SET_ATTITUDE_TARGET.thrust as a
//! climb rate and a hover thrust of 0.5 would be a climb command.
//!
//! This file holds the link's state, opening and the send path; `link/service.rs` is the
//! service thread, `link/protocols.rs` the command and parameter protocols and what is built
//! on them (mode changes, arming, engage).

use std::collections::{HashMap, VecDeque};
use std::net::SocketAddr;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use ::mavlink::dialects::ardupilotmega::{
    COMMAND_LONG_DATA, HEARTBEAT_DATA, MavAutopilot, MavCmd, MavMessage, MavModeFlag, MavParamType,
    MavResult, MavState, MavType, PARAM_REQUEST_READ_DATA, TIMESYNC_DATA,
};
use ::mavlink::types::CharArray;
use nalgebra::{Quaternion, UnitQuaternion, Vector3};

use super::endpoint::{Endpoint, EndpointError};
use super::frame::{FrameEncoder, FrameInfo, FrameParser, MAX_FRAME_LEN, RxCounts, RxSigning};
use super::modes::{self, FlightMode};
use super::router::{GcsOptions, Router, RouterStats};
use super::setpoint::{self, AttitudeSetpoint, SetpointError, VisionPose};
use super::signing::{KeyError, Signer, SigningKey, Verifier};
use super::status::{
    AttitudeReport, AutopilotStatus, EventLog, LinkEvent, LocalPositionReport, Telemetry,
    TimedEvent,
};
use super::transport::{self, Received, RxHalf, TransportError, TxHalf};
use crate::config::{AutopilotConfig, AutopilotProfile};
use crate::time::{Clock, MonotonicClock};

mod protocols;
mod service;
pub use protocols::decode_param;
use service::{forward_to_autopilot, send_locked, service};

/// MAV_COMP_ID_ONBOARD_COMPUTER.
pub const COMPANION_COMPONENT: u8 = 191;
/// PX4's default COM_OF_LOSS_T, used until the parameter has been read.
pub const PX4_DEFAULT_OFFBOARD_LOSS_S: f64 = 1.0;
/// GUID_OPTIONS bit 3: "SetAttitudeTarget interprets Thrust As Thrust".
/// The default EKF origin Osprey gives an autopilot without GPS (latitude °, longitude °,
/// altitude m; config `autopilot.ekf_origin_*`): a fixed, valid point (PX4 SITL's default
/// home) at sea level. The altitude is not
/// only a label: ArduPilot takes the origin's altitude as the barometer's field elevation
/// and scales its motor output for the air density there. Measured on ArduPilot SITL: an
/// origin at 488 m made every unit of thrust about 4.5 % stronger (m̂ 7 % off, a payload
/// step no longer settled); at 0 m it flies as without an origin.
pub const EKF_ORIGIN: (f64, f64, f64) = (47.397742, 8.545594, 0.0);
pub const GUID_OPTIONS_THRUST: i64 = 8;
/// PX4 wants at least this setpoint rate before it accepts OFFBOARD.
pub const MIN_SETPOINT_RATE_HZ: f64 = 2.0;

/// MAVLink 2 signing on the autopilot link.
#[derive(Debug, Clone)]
pub struct SigningOptions {
    pub key: SigningKey,
    pub link_id: u8,
    /// Drop (and count) unsigned frames from the autopilot.
    pub require_signed: bool,
}

/// Everything a link needs; [`LinkOptions::from_config`] fills it from `[autopilot]`.
#[derive(Clone)]
pub struct LinkOptions {
    pub endpoint: Endpoint,
    pub profile: AutopilotProfile,
    /// The autopilot's system id; 0 = the first autopilot whose heartbeat arrives.
    pub target_system: u8,
    pub target_component: u8,
    pub own_system: u8,
    pub own_component: u8,
    pub signing: Option<SigningOptions>,
    pub gcs: Option<GcsOptions>,
    pub heartbeat_period: Duration,
    pub heartbeat_timeout: Duration,
    pub command_timeout: Duration,
    pub command_attempts: u32,
    pub confirm_timeout: Duration,
    /// The clock of setpoint `time_boot_ms`, vision capture stamps and TIMESYNC replies.
    pub clock: Arc<dyn Clock>,
    pub event_capacity: usize,
    /// The EKF origin for ArduPilot (latitude °, longitude °, altitude m); [`EKF_ORIGIN`]
    /// unless the config says otherwise.
    pub ekf_origin: (f64, f64, f64),
}

impl LinkOptions {
    /// Defaults for everything but where to connect and which firmware is there.
    pub fn new(endpoint: Endpoint, profile: AutopilotProfile) -> Self {
        Self {
            endpoint,
            profile,
            target_system: 1,
            target_component: 1,
            own_system: 1,
            own_component: COMPANION_COMPONENT,
            signing: None,
            gcs: None,
            heartbeat_period: Duration::from_secs(1),
            heartbeat_timeout: Duration::from_secs(3),
            command_timeout: Duration::from_millis(500),
            command_attempts: 3,
            confirm_timeout: Duration::from_millis(2500),
            clock: Arc::new(MonotonicClock::new()),
            event_capacity: 4096,
            ekf_origin: EKF_ORIGIN,
        }
    }

    pub fn from_config(cfg: &AutopilotConfig) -> Result<Self, LinkError> {
        let mut o = Self::new(Endpoint::parse(&cfg.connection)?, cfg.profile);
        o.target_system = cfg.target_system;
        o.target_component = cfg.target_component;
        o.own_system = cfg.companion_system;
        o.own_component = cfg.companion_component;
        o.ekf_origin = (
            cfg.ekf_origin_lat_deg,
            cfg.ekf_origin_lon_deg,
            cfg.ekf_origin_alt_m,
        );
        if let Some(path) = &cfg.signing_key_file {
            o.signing = Some(SigningOptions {
                key: SigningKey::load(std::path::Path::new(path))?,
                link_id: 0,
                require_signed: cfg.require_signing,
            });
        }
        if let Some(gcs) = &cfg.gcs {
            o.gcs = Some(GcsOptions {
                endpoint: Endpoint::parse(gcs)?,
                allow_setpoints: cfg.gcs_allow_setpoints,
                allow_commands: cfg.gcs_allow_commands,
                profile: cfg.profile,
            });
        }
        Ok(o)
    }
}

#[derive(Debug, thiserror::Error)]
pub enum LinkError {
    #[error(transparent)]
    Endpoint(#[from] EndpointError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error(transparent)]
    Key(#[from] KeyError),
    #[error("no heartbeat from autopilot (system {sysid}) on {endpoint} within {timeout_s} s")]
    NoHeartbeat {
        endpoint: String,
        sysid: u8,
        timeout_s: f64,
    },
    #[error("send on {endpoint} failed: {source}")]
    Send {
        endpoint: String,
        source: std::io::Error,
    },
    #[error(
        "{endpoint}: nobody to send to yet (udpin learns the autopilot's address from its first packet)"
    )]
    NoPeer { endpoint: String },
    #[error("autopilot refused {what} ({result}){detail}")]
    Refused {
        what: String,
        result: String,
        /// ": " + the STATUSTEXT the autopilot sent with the refusal, if any.
        detail: String,
    },
    #[error("no COMMAND_ACK for {what} after {attempts} attempts of {per_attempt_s} s")]
    NoAck {
        what: String,
        attempts: u32,
        per_attempt_s: f64,
    },
    #[error(
        "autopilot accepted {what} but its heartbeat still shows {current} after {timeout_s} s"
    )]
    NotConfirmed {
        what: String,
        current: String,
        timeout_s: f64,
    },
    #[error(
        "refusing to switch to OFFBOARD: no setpoint stream ({recent} setpoints sent in the last second, newest {newest}); PX4 needs ≥ 2 Hz before the switch"
    )]
    NoSetpointStream { recent: usize, newest: String },
    #[error(
        "ArduPilot GUID_OPTIONS = {value}: bit 3 (value 8) is clear, so GUIDED_NOGPS would read SET_ATTITUDE_TARGET thrust as a climb rate; set GUID_OPTIONS to {suggest} (8, or add 8 to the current value) and try again"
    )]
    GuidOptionsThrust { value: i64, suggest: i64 },
    #[error("parameter {name}: no PARAM_VALUE after {attempts} attempts of {per_attempt_s} s")]
    ParamTimeout {
        name: String,
        attempts: u32,
        per_attempt_s: f64,
    },
    #[error(transparent)]
    Setpoint(#[from] SetpointError),
    #[error("the link's service thread has stopped")]
    Closed,
}

/// Counters of the whole link (the parser's are in `rx`).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LinkStats {
    pub rx: RxCounts,
    pub rx_bytes: u64,
    pub rx_io_errors: u64,
    pub unexpected_sysid: u64,
    /// Frames from the autopilot's system but another component (a camera, a gimbal, or a
    /// spoofer): routed to the GCS, otherwise ignored — acks, parameters and telemetry count
    /// only from `target_component`.
    pub unexpected_component: u64,
    pub tx_frames: u64,
    pub tx_errors: u64,
    pub tx_no_peer: u64,
    pub heartbeats_sent: u64,
    pub setpoints_sent: u64,
    pub vision_sent: u64,
    pub events_dropped: u64,
    pub gcs: Option<RouterStats>,
}

#[derive(Default)]
struct TxCounters {
    frames: AtomicU64,
    errors: AtomicU64,
    no_peer: AtomicU64,
    heartbeats: AtomicU64,
    setpoints: AtomicU64,
    vision: AtomicU64,
}

/// The send side, behind one lock: the socket, the encoder (sequence numbers, signer) and a
/// scratch buffer, so a send allocates nothing.
pub(crate) struct Sender {
    pub(crate) sock: TxHalf,
    enc: FrameEncoder,
    buf: [u8; MAX_FRAME_LEN],
    /// When the last few setpoints went out (PX4's stream-before-switch rule).
    setpoint_times: VecDeque<Instant>,
}

impl Sender {
    pub(crate) fn send_raw(&mut self, bytes: &[u8]) -> std::io::Result<bool> {
        self.sock.send(bytes)
    }
}

struct State {
    status: AutopilotStatus,
    /// Locked once the autopilot is known (target_system 0 = learn it).
    target_system: Option<u8>,
    acks: Vec<(MavCmd, MavResult, Instant)>,
    params: HashMap<String, (f32, MavParamType, Instant)>,
    statustexts: VecDeque<(Instant, String)>,
    telemetry: Telemetry,
    msg_counts: HashMap<u32, u64>,
    events: EventLog,
    rx: RxCounts,
    rx_bytes: u64,
    rx_io_errors: u64,
    unexpected_sysid: u64,
    unexpected_component: u64,
    offboard_loss_s: Option<f64>,
    alive: bool,
}

struct Shared {
    opts: LinkOptions,
    endpoint_name: String,
    tx: Mutex<Sender>,
    state: Mutex<State>,
    cond: Condvar,
    counters: TxCounters,
    stop: AtomicBool,
    router: Option<Arc<Router>>,
    local: Option<SocketAddr>,
}

/// A MAVLink link to one autopilot. Dropping it stops its threads.
pub struct Link {
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    // A panic while holding a lock cannot leave these structures inconsistent (every update
    // is a plain field write), so a poisoned lock is still usable.
    m.lock().unwrap_or_else(|p| p.into_inner())
}

fn char_array_str<const N: usize>(c: &CharArray<N>) -> String {
    let bytes: &[u8] = &c[..];
    let end = bytes.iter().position(|&b| b == 0).unwrap_or(bytes.len());
    String::from_utf8_lossy(bytes.get(..end).unwrap_or(bytes)).into_owned()
}

impl Link {
    /// Open the transport and start the service thread (and the GCS router, if configured).
    /// Returns at once; use [`Link::wait_for_autopilot`] to wait for the first heartbeat.
    pub fn open(opts: LinkOptions) -> Result<Self, LinkError> {
        let (rx, tx) = transport::open(&opts.endpoint)?;
        let signer = opts
            .signing
            .as_ref()
            .map(|s| Signer::new(s.key.clone(), s.link_id));
        let rx_signing = opts.signing.as_ref().map(|s| RxSigning {
            verifier: Verifier::new(s.key.clone()),
            require: s.require_signed,
        });
        let router = match &opts.gcs {
            Some(g) => Some(Arc::new(Router::open(g.clone())?)),
            None => None,
        };
        let target = (opts.target_system != 0).then_some(opts.target_system);
        let shared = Arc::new(Shared {
            endpoint_name: opts.endpoint.to_string(),
            tx: Mutex::new(Sender {
                sock: tx,
                enc: FrameEncoder::new(opts.own_system, opts.own_component, signer),
                buf: [0; MAX_FRAME_LEN],
                setpoint_times: VecDeque::with_capacity(8),
            }),
            state: Mutex::new(State {
                status: AutopilotStatus::new(opts.target_system, opts.target_component),
                target_system: target,
                acks: Vec::new(),
                params: HashMap::new(),
                statustexts: VecDeque::new(),
                telemetry: Telemetry::default(),
                msg_counts: HashMap::new(),
                events: EventLog::new(opts.event_capacity),
                rx: RxCounts::default(),
                rx_bytes: 0,
                rx_io_errors: 0,
                unexpected_sysid: 0,
                unexpected_component: 0,
                offboard_loss_s: None,
                alive: true,
            }),
            cond: Condvar::new(),
            counters: TxCounters::default(),
            stop: AtomicBool::new(false),
            router: router.clone(),
            local: rx.local_addr(),
            opts,
        });
        let mut threads = Vec::new();
        let s = shared.clone();
        let parser = FrameParser::new(rx_signing);
        threads.push(
            std::thread::Builder::new()
                .name("mavlink-link".into())
                .spawn(move || service(s, rx, parser))
                .map_err(|source| TransportError::Open {
                    endpoint: "mavlink service thread".into(),
                    source,
                })?,
        );
        if let Some(r) = router {
            let s = shared.clone();
            threads.push(
                std::thread::Builder::new()
                    .name("mavlink-gcs".into())
                    .spawn(move || {
                        let stop = &s.stop;
                        r.run(stop, &mut |bytes| forward_to_autopilot(&s, bytes));
                    })
                    .map_err(|source| TransportError::Open {
                        endpoint: "GCS router thread".into(),
                        source,
                    })?,
            );
        }
        Ok(Link { shared, threads })
    }

    pub fn options(&self) -> &LinkOptions {
        &self.shared.opts
    }

    pub fn profile(&self) -> AutopilotProfile {
        self.shared.opts.profile
    }

    /// Wait for the autopilot's first heartbeat.
    pub fn wait_for_autopilot(&self, timeout: Duration) -> Result<AutopilotStatus, LinkError> {
        self.wait_state(timeout, |st| st.status.heartbeats > 0)
            .map(|st| st.status.clone())
            .ok_or_else(|| LinkError::NoHeartbeat {
                endpoint: self.shared.endpoint_name.clone(),
                sysid: self.shared.opts.target_system,
                timeout_s: timeout.as_secs_f64(),
            })
    }

    pub fn status(&self) -> AutopilotStatus {
        lock(&self.shared.state).status.clone()
    }

    pub fn telemetry(&self) -> Telemetry {
        lock(&self.shared.state).telemetry.clone()
    }

    /// How many frames of message `id` arrived from the autopilot.
    pub fn message_count(&self, id: u32) -> u64 {
        lock(&self.shared.state)
            .msg_counts
            .get(&id)
            .copied()
            .unwrap_or(0)
    }

    pub fn stats(&self) -> LinkStats {
        let st = lock(&self.shared.state);
        let c = &self.shared.counters;
        LinkStats {
            rx: st.rx,
            rx_bytes: st.rx_bytes,
            rx_io_errors: st.rx_io_errors,
            unexpected_sysid: st.unexpected_sysid,
            unexpected_component: st.unexpected_component,
            tx_frames: c.frames.load(Ordering::Relaxed),
            tx_errors: c.errors.load(Ordering::Relaxed),
            tx_no_peer: c.no_peer.load(Ordering::Relaxed),
            heartbeats_sent: c.heartbeats.load(Ordering::Relaxed),
            setpoints_sent: c.setpoints.load(Ordering::Relaxed),
            vision_sent: c.vision.load(Ordering::Relaxed),
            events_dropped: st.events.dropped,
            gcs: self.shared.router.as_ref().map(|r| r.stats()),
        }
    }

    /// The sequence number the next event will carry; pass it to [`Link::events_since`].
    pub fn event_cursor(&self) -> u64 {
        lock(&self.shared.state).events.cursor()
    }

    pub fn events_since(&self, seq: u64) -> Vec<TimedEvent> {
        lock(&self.shared.state)
            .events
            .since(seq)
            .cloned()
            .collect()
    }

    /// Wait for an event at or after `seq` that satisfies `pred`.
    pub fn wait_event(
        &self,
        seq: u64,
        timeout: Duration,
        pred: impl Fn(&LinkEvent) -> bool,
    ) -> Option<TimedEvent> {
        let st = self.wait_state(timeout, |st| st.events.since(seq).any(|e| pred(&e.event)))?;
        st.events.since(seq).find(|e| pred(&e.event)).cloned()
    }

    /// The offboard-loss timeout PX4 applies (COM_OF_LOSS_T), once read by
    /// [`Link::engage`]; the runtime's guard must keep setpoints coming faster than this.
    pub fn offboard_loss_timeout_s(&self) -> Option<f64> {
        lock(&self.shared.state).offboard_loss_s
    }

    /// The link's own socket address (UDP, TCP): the port a `udpin:ADDR:0` link was given.
    pub fn local_addr(&self) -> Option<SocketAddr> {
        self.shared.local
    }

    /// Where UDP frames go (fixed for udpout, learnt for udpin).
    pub fn peer(&self) -> Option<SocketAddr> {
        lock(&self.shared.tx).sock.peer()
    }

    // ------------------------------------------------------------------ sending

    /// Encode and send one message to the autopilot.
    pub fn send(&self, msg: &MavMessage) -> Result<(), LinkError> {
        let mut tx = lock(&self.shared.tx);
        send_locked(&self.shared, &mut tx, msg)
    }

    /// Send one attitude setpoint (SET_ATTITUDE_TARGET). Call it at the control rate; for PX4
    /// every accepted setpoint is also the offboard keep-alive.
    pub fn send_attitude_target(&self, sp: &AttitudeSetpoint) -> Result<(), LinkError> {
        let (sys, comp) = self.target();
        let ms = (self.shared.opts.clock.now().ns / 1_000_000) as u32;
        let msg = MavMessage::SET_ATTITUDE_TARGET(setpoint::attitude_target(sp, sys, comp, ms)?);
        let mut tx = lock(&self.shared.tx);
        send_locked(&self.shared, &mut tx, &msg)?;
        let now = Instant::now();
        if tx.setpoint_times.len() >= 8 {
            tx.setpoint_times.pop_front();
        }
        tx.setpoint_times.push_back(now);
        self.shared
            .counters
            .setpoints
            .fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    /// Forward one mocap pose to the autopilot's EKF: ODOMETRY for PX4, VISION_POSITION_ESTIMATE
    /// for ArduPilot. Rate limiting is the caller's ([`setpoint::VisionDecimator`]).
    pub fn send_vision(&self, pose: &VisionPose) -> Result<(), LinkError> {
        let msg = match self.shared.opts.profile {
            AutopilotProfile::Px4 => MavMessage::ODOMETRY(setpoint::odometry(pose)?),
            AutopilotProfile::Ardupilot => {
                MavMessage::VISION_POSITION_ESTIMATE(setpoint::vision_position_estimate(pose)?)
            }
        };
        self.send(&msg)?;
        self.shared.counters.vision.fetch_add(1, Ordering::Relaxed);
        Ok(())
    }

    // ------------------------------------------------------------------ internals

    fn target(&self) -> (u8, u8) {
        let st = lock(&self.shared.state);
        (
            st.target_system.unwrap_or(self.shared.opts.target_system),
            self.shared.opts.target_component,
        )
    }

    fn push_event(&self, e: LinkEvent) {
        lock(&self.shared.state).events.push(Instant::now(), e);
        self.shared.cond.notify_all();
    }

    fn wait_state(
        &self,
        timeout: Duration,
        pred: impl Fn(&State) -> bool,
    ) -> Option<MutexGuard<'_, State>> {
        let deadline = Instant::now() + timeout;
        let mut st = lock(&self.shared.state);
        loop {
            if pred(&st) {
                return Some(st);
            }
            let now = Instant::now();
            if now >= deadline || !st.alive {
                return None;
            }
            st = match self.shared.cond.wait_timeout(st, deadline - now) {
                Ok((g, _)) => g,
                Err(p) => p.into_inner().0,
            };
        }
    }
}

impl Drop for Link {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

//! The simulated world of wire-mode SITL: the hardware around the companion, on loopback,
//! driven by one simulated clock.
//!
//! ```text
//!                 ┌──────────────────────────── SimWorld ─────────────────────────────┐
//!  companion ◀─UDP NatNet (unicast)── emulated Motive ◀── the plant's pose at frame time │
//!  (osprey)  ──UDP MAVLink──────────▶ emulated autopilot ─▶ inner loop ─▶ plant          │
//!            ──Protocol 2.0 on a pty▶ emulated XH430 bus ─▶ joint torques ─▶ plant       │
//!                 └─────────── one clock: advanced only by step_mocap_period ───────────┘
//! ```
//!
//! # Using it (the whole API)
//!
//! ```no_run
//! use std::time::Duration;
//! use osprey_sitl::fast::Scenario;
//! use osprey_sitl::world::{Answer, SimWorld, WorldConfig};
//!
//! let cfg = WorldConfig::new(Scenario::load("paper-lemniscate")?);
//! let mut world = SimWorld::spawn(cfg)?;
//! let ep = world.endpoints();
//! // Point the companion at the world: autopilot.connection = ep.mavlink ("udpout:…"),
//! // the mocap section = ep.mocap (unicast to ep.natnet_command), arm.port = ep.servo_port.
//! // Connect the companion (NatNet handshake, MAVLink heartbeat, servo bring-up) — the world
//! // answers on its own threads while the clock stands still. Then, per mocap period:
//! loop {
//!     let frame = world.step_mocap_period()?; // plant advances 1/120 s, frame published
//!     if frame.sent {                         // (a frame the scenario "lost" has no answer)
//!         match world.wait_for_answer(Duration::from_secs(1)) {
//!             Answer::Setpoint => {}          // the companion answered this frame
//!             Answer::TimedOut => {}          // counted in world.stats().timeouts
//!         }
//!     }
//!     let truth = world.truth();              // for the scorecard
//!     if frame.t_s > 70.0 || truth.crashed { break; }
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! * [`SimWorld::spawn`] builds everything from a [`WorldConfig`] (a [`Scenario`] plus the
//!   autopilot personality, the Motive stream's up axis and version, the servo mounts) and
//!   binds only ephemeral ports. [`SimWorld::endpoints`] says where the companion connects.
//! * [`SimWorld::step_mocap_period`] advances the plant from one frame's publication to the
//!   next (the autopilot's inner loop at 400 Hz inside, the plant at the scenario's
//!   `plant_rate_hz`, the servos at 2 kHz), then publishes the NatNet frame due at that
//!   instant. Frame k is the plant's pose at `k / rate_hz` (its camera mid-exposure, in the
//!   frame's ticks) and is published `mocap.latency_s` later, with that latency in its
//!   transmit stamp — what a companion measures on the real system.
//! * [`SimWorld::wait_for_answer`] (lockstep) blocks until the autopilot has received a
//!   SET_ATTITUDE_TARGET since the frame was published, or the bound expires (counted in
//!   [`WorldStats::timeouts`]). A late answer then counts for the next frame; keep the bound
//!   generous. The autopilot applies a setpoint `autopilot.setpoint_latency_s` after it
//!   arrives (simulated time).
//! * [`Pacing::Realtime`]: `step_mocap_period` sleeps until the wall clock reaches the
//!   frame's publication time (simulated time = wall time since the first step), and counts
//!   frames it could not publish on time ([`WorldStats::late_frames`]); don't call
//!   `wait_for_answer` then.
//! * Scenario payload events (pick / drop at the end effector) and wind are applied by the
//!   world at their simulated times; [`SimWorld::truth`] gives the plant's state, true total
//!   mass, contact, the autopilot's mode and arming for the scorecard.
//! * [`WorldConfig::faults`]: a [`faults::FaultSchedule`] the emulators apply at frame
//!   boundaries (mocap dropout, loss, latency, occlusion; MAVLink silent; mode changes
//!   refused; servo silent or overloaded; gust, thrust loss, payload);
//!   [`SimWorld::fault_state`] says what is active.
//!
//! # Simulated time on the wire
//! The autopilot's rules run on simulated time: its 1 Hz heartbeat, the message intervals
//! the companion asks for, COM_OF_LOSS_T / GUID_TIMEOUT, PX4's ≥ 2 Hz stream rule and the
//! vision freshness check. In lockstep faster than real time the companion therefore sees
//! heartbeats and streams faster than their nominal wall rates (and slower when the world
//! runs slower than real time); its own wall-clock timeouts (command ACKs, NatNet replies)
//! are answered at once by the world's receive threads whether or not the clock moves. The
//! clock only moves in `step_mocap_period`, so a companion that connects (NatNet handshake,
//! MAVLink heartbeat — the autopilot greets a new peer at once —, servo bring-up) before the
//! first step finds the world at t = 0.
//!
//! # Determinism
//! Same scenario, seed and companion behaviour → the same trajectory, bit for bit: every
//! random draw (Motive noise and loss, gyro noise, gusts) comes from the seed and is drawn
//! at fixed simulated times, and a message is handled at the simulated time at which it
//! arrives — within a lockstep wait, that is the frame's publication time, whatever the wall
//! clock did. What breaks it: anything the companion does *between* answers, at a wall time
//! the world does not control — a mode change or arming request sent after the setpoint of
//! a frame (it lands in whichever period the world is stepping), a servo goal written after
//! the setpoint (the servos see it one period early or late), a bound that expires. A
//! companion that does its commands and servo writes for a frame before it sends that
//! frame's SET_ATTITUDE_TARGET is deterministic (`sitl/tests/it/world_lockstep.rs` checks this,
//! and finds two runs bit-identical).
//!
//! # Where it lives
//!
//! This file holds the API's types and the world's state; `spawn.rs` builds the world,
//! `step.rs` advances it one mocap period at a time, `autopilot.rs` puts the emulated
//! autopilot and real firmware behind one interface, and `faults.rs` is the fault schedule.

mod autopilot;
pub mod faults;
mod spawn;
mod step;

use std::collections::VecDeque;
use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use osprey::config::{ArmConfig, MocapConfig, UpAxis};
use osprey::io::natnet::NatNetVersion;

use crate::coupling::{CouplingError, lock};
use crate::fast::Scenario;
use crate::fc::plant_vehicle::{PlantVehicle, PlantVehicleError};
use crate::fc::{AdvanceError, Failsafe, FlightController, Personality};
use crate::motive::{MotiveServer, MotiveStats, PlantBodies, SourcePose};
use crate::plant::{Contact, PayloadParams, Plant, PlantState};
use crate::servo::{EmulatedBus, JointMount, PtyError};
use autopilot::Autopilot;
use faults::{FaultSchedule, FaultState};

/// How steps are paced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Pacing {
    /// As fast as the companion answers ([`SimWorld::wait_for_answer`]).
    #[default]
    Lockstep,
    /// On the wall clock.
    Realtime,
}

/// Everything [`SimWorld::spawn`] needs.
#[derive(Debug, Clone)]
pub struct WorldConfig {
    /// Vehicle, plant rate, mocap (rate, latency, noise, loss), autopilot (attitude path,
    /// setpoint latency, gyro noise), payload events, wind, seed.
    pub scenario: Scenario,
    /// Overrides the scenario's seed.
    pub seed: Option<u64>,
    pub personality: Personality,
    /// Autopilot parameters over the firmware defaults. ArduPilot gets GUID_OPTIONS = 8
    /// (thrust, not climb rate) unless this list sets it.
    pub fc_params: Vec<(String, f64)>,
    pub natnet_version: NatNetVersion,
    pub up_axis: UpAxis,
    /// Motive rigid-body names (the companion's `mocap.vehicle_body` / `mocap.target_body`).
    pub vehicle_body: String,
    /// Also stream an object body: at rest at the end effector's starting point, carried
    /// while the plant holds a payload.
    pub object_body: Option<String>,
    /// How the servos are bolted on (joint 1, joint 2); see [`WorldConfig::mounts_from`].
    pub servo_mounts: [JointMount; 2],
    /// Pace servo replies as on a line at this rate (`None`: as fast as the pty allows).
    pub servo_baud: Option<u32>,
    pub pacing: Pacing,
    /// Faults the emulators apply on the simulated clock ([`faults`]); empty: none.
    pub faults: FaultSchedule,
    /// The autopilot keeps every message it received (see `FcConfig::record`).
    pub record_traffic: bool,
    /// The emulated autopilot writes its own flight log here (`FcConfig::log_path`: PX4
    /// ULog, ArduPilot DataFlash).
    pub autopilot_log_path: Option<std::path::PathBuf>,
    /// MAVLink 2 signing on the autopilot's side (the companion's key and policy).
    pub fc_signing: Option<crate::fc::FcSigning>,
    /// Deliver every NatNet datagram twice (what a multicast client of Motive sees, which
    /// also unicasts to it; the world streams unicast, so both copies come on one socket).
    pub mocap_duplicates: bool,
    /// Realtime: set this clock to each frame's publication time the moment the frame goes
    /// out (after the wall-clock wait), so a companion reading it between frames sees the
    /// world's time within one mocap period, however late it reads.
    pub publish_clock: Option<osprey::time::SimClock>,
    /// Fly real firmware instead of the emulator (`personality`, `fc_params` and
    /// `fc_signing` then do not apply; the firmware's own parameters do).
    pub firmware: Option<FirmwareWorld>,
    /// The vehicle's frame mass instead of the vehicle file's, kg (`osprey tune` flies the
    /// mass it identified); the firmware's hover thrust follows it.
    pub quad_mass_kg: Option<f64>,
}

/// Real firmware as the world's autopilot.
#[derive(Debug, Clone)]
pub struct FirmwareWorld {
    pub spec: crate::firmware::FirmwareSpec,
    /// The firmware's working directory and console log.
    pub run_dir: PathBuf,
    /// Firmware parameters over Osprey's.
    pub params: Vec<(String, f64)>,
}

impl WorldConfig {
    /// PX4, NatNet 4.1 Y-up, body "osprey", servos mounted as the companion's default
    /// `[arm]` calibration says, lockstep.
    pub fn new(scenario: Scenario) -> Self {
        Self {
            scenario,
            seed: None,
            personality: Personality::Px4,
            fc_params: Vec::new(),
            natnet_version: NatNetVersion::V4_1,
            up_axis: UpAxis::Y,
            vehicle_body: "osprey".into(),
            object_body: None,
            servo_mounts: Self::mounts_from(&ArmConfig::default()),
            servo_baud: None,
            pacing: Pacing::Lockstep,
            faults: FaultSchedule::default(),
            record_traffic: true,
            autopilot_log_path: None,
            fc_signing: None,
            mocap_duplicates: false,
            publish_clock: None,
            quad_mass_kg: None,
            firmware: None,
        }
    }

    /// Servo mounts equal to a companion's `[arm]` calibration (so its driver reads the
    /// plant's η to within half a tick).
    pub fn mounts_from(arm: &ArmConfig) -> [JointMount; 2] {
        let m = |j: &osprey::config::JointConfig| JointMount {
            servo_id: j.servo_id,
            zero_ticks: j.zero_ticks,
            zero_angle_rad: j.zero_angle_rad,
            direction: f64::from(j.direction.signum()),
        };
        [m(&arm.joint1), m(&arm.joint2)]
    }
}

/// Why the world could not be built or stepped.
#[derive(Debug, thiserror::Error)]
pub enum WorldError {
    #[error(transparent)]
    Scenario(#[from] crate::fast::ScenarioError),
    #[error("plant: {0}")]
    Plant(#[from] crate::plant::PlantError),
    #[error(transparent)]
    Vehicle(#[from] PlantVehicleError),
    #[error("servo bus: {0}")]
    Servo(#[from] PtyError),
    #[error("servo coupling: {0}")]
    Coupling(#[from] CouplingError),
    #[error("{what}: {source}")]
    Io {
        what: &'static str,
        #[source]
        source: std::io::Error,
    },
    #[error("autopilot clock: {0}")]
    Advance(#[from] AdvanceError),
    #[error("payload event at {t_s} s: {message}")]
    Payload { t_s: f64, message: String },
    #[error(transparent)]
    Firmware(crate::firmware::FirmwareError),
    #[error("world setup: {0}")]
    Setup(String),
}

fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> WorldError {
    move |source| WorldError::Io { what, source }
}

/// Where the companion connects.
#[derive(Debug, Clone, PartialEq)]
pub struct Endpoints {
    /// The autopilot, as an `[autopilot] connection` string: `udpout:127.0.0.1:PORT`.
    pub mavlink: String,
    pub mavlink_addr: SocketAddr,
    /// Motive's command address (unicast: frames come back to the client's command socket).
    pub natnet_command: SocketAddr,
    /// A `[mocap]` section for this server (unicast, its port, up axis, body names).
    pub mocap: MocapConfig,
    /// The servo bus, as `[arm] port`.
    pub servo_port: PathBuf,
}

/// What a step published.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// NatNet frame number (= index since the start).
    pub number: u64,
    /// Simulated time now = the frame's publication, s.
    pub t_s: f64,
    /// The frame's camera mid-exposure, s (`t_s − mocap.latency_s`).
    pub exposure_t_s: f64,
    /// Whether a datagram went out (not lost by the scenario's `drop_prob`).
    pub sent: bool,
    /// Realtime: how late it went out against its wall-clock due time, s (0 on time, and
    /// always 0 in lockstep). While the world is late its clock lags the wall.
    pub late_s: f64,
}

/// [`SimWorld::wait_for_answer`]'s outcome.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Answer {
    Setpoint,
    TimedOut,
}

/// Realtime: a publication later than this against its wall-clock due time re-anchors the
/// world's clock instead of catching up, s. Shorter lateness (a descheduled thread, tens of
/// milliseconds) is caught up frame by frame; a host pause (a virtual machine whose vCPUs
/// its hypervisor stopped for a second or more) or a host that cannot keep up makes the
/// simulation fall behind the wall, as a simulator's real-time factor falls below one, and
/// the time is counted ([`WorldStats::dropped_s`]).
pub const FALL_BEHIND_S: f64 = 0.1;

/// Counters.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct WorldStats {
    pub frames: u64,
    pub answered: u64,
    pub timeouts: u64,
    /// Frames for which more than one setpoint had arrived by the next publication.
    pub extra_setpoints: u64,
    /// Realtime: frames published more than one period late.
    pub late_frames: u64,
    /// Realtime: the worst lateness of a publication against its wall-clock due time, s.
    pub late_max_s: f64,
    /// Realtime: times the world fell more than [`FALL_BEHIND_S`] behind the wall clock
    /// (the host paused it, or could not keep up) and dropped that time.
    pub fell_behind: u64,
    /// Realtime: the wall time so dropped, s (the simulation ran that much behind the wall).
    pub dropped_s: f64,
    /// Wall time spent in `wait_for_answer`, s.
    pub wait_wall_s: f64,
}

/// The plant's truth and the autopilot's state, for the scorecard.
#[derive(Debug, Clone, PartialEq)]
pub struct Truth {
    pub t_s: f64,
    pub state: PlantState,
    pub contact: Contact,
    /// Vehicle + arm + held payload, kg.
    pub total_mass_kg: f64,
    pub payload_held: bool,
    pub end_effector_w_m: Vector3<f64>,
    pub wind_w_m_s: Vector3<f64>,
    pub motor_cmd_rad_s: [f64; 4],
    pub armed: bool,
    pub custom_mode: u32,
    /// Tilt beyond 90° or a plant error.
    pub crashed: bool,
}

/// The world; dropping it stops every thread and closes the sockets and the pty.
pub struct SimWorld {
    fc: Autopilot,
    motive: Arc<Mutex<MotiveServer>>,
    motive_stop: Arc<AtomicBool>,
    motive_thread: Option<JoinHandle<()>>,
    servo: EmulatedBus,
    endpoints: Endpoints,
    slot: Arc<Mutex<Vec<SourcePose>>>,
    bodies: PlantBodies,
    scenario: Scenario,
    pacing: Pacing,
    rate_hz: f64,
    latency_s: f64,
    substep_s: f64,
    next_frame: u64,
    /// Poses recorded at frame exposure times, not yet published.
    history: VecDeque<(u64, Vec<SourcePose>)>,
    next_exposure: u64,
    next_event: usize,
    setpoints_at_publish: u64,
    wall_start: Option<Instant>,
    stats: WorldStats,
    faults: FaultSchedule,
    /// What the emulators are doing now (the schedule's state last applied).
    fault_state: FaultState,
    /// Published poses of the last frames (kept only with a fault schedule: latency faults
    /// publish older ones).
    recent: VecDeque<(u64, Vec<SourcePose>)>,
    base_packet_loss: f64,
    vehicle_body: String,
    publish_clock: Option<osprey::time::SimClock>,
}

impl std::fmt::Debug for SimWorld {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SimWorld")
            .field("endpoints", &self.endpoints)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl SimWorld {
    pub fn endpoints(&self) -> &Endpoints {
        &self.endpoints
    }

    pub fn stats(&self) -> &WorldStats {
        &self.stats
    }

    pub fn scenario(&self) -> &Scenario {
        &self.scenario
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.fc.time_s()
    }

    /// What the fault schedule has the emulators doing now.
    pub fn fault_state(&self) -> &FaultState {
        &self.fault_state
    }

    /// Lockstep: wait (at most `bound`, wall time) until the autopilot has received a
    /// SET_ATTITUDE_TARGET since the last frame was published. Don't wait after a frame
    /// that was not sent ([`Frame::sent`], the scenario's `drop_prob`): nothing will answer.
    pub fn wait_for_answer(&mut self, bound: Duration) -> Answer {
        let started = Instant::now();
        // A firmware that failed during the wait (its link closed) counts as no answer here;
        // the next step's exchange meets the same closed link and returns the error.
        let got = self
            .fc
            .wait_for_setpoint(self.setpoints_at_publish, bound)
            .unwrap_or(false);
        self.stats.wait_wall_s += started.elapsed().as_secs_f64();
        if got {
            self.stats.answered += 1;
            Answer::Setpoint
        } else {
            self.stats.timeouts += 1;
            Answer::TimedOut
        }
    }

    /// Attach a payload at the end effector now (beyond the scenario's events).
    pub fn attach_payload(&mut self, payload: &PayloadParams) -> Result<(), WorldError> {
        let t_s = self.time_s();
        match self.fc.with_vehicle_mut(|v: &mut PlantVehicle| {
            v.plant_mut()
                .attach_payload(payload, &Vector3::zeros(), &Vector3::zeros())
        }) {
            Some(Err(e)) => Err(WorldError::Payload {
                t_s,
                message: e.to_string(),
            }),
            _ => Ok(()),
        }
    }

    /// Let the payload go now; whether one was held.
    pub fn release_payload(&mut self) -> bool {
        self.fc
            .with_vehicle_mut(|v: &mut PlantVehicle| v.plant_mut().release_payload().is_some())
            .unwrap_or(false)
    }

    /// The plant's truth and the autopilot's state now.
    pub fn truth(&self) -> Truth {
        let armed = self.fc.armed();
        let custom_mode = self.fc.custom_mode();
        let t_s = self.fc.time_s();
        self.fc
            .with_vehicle(|v: &PlantVehicle| {
                let p = v.plant();
                let state = *p.state();
                Truth {
                    t_s,
                    state,
                    contact: p.contact(),
                    total_mass_kg: p.total_mass_kg(),
                    payload_held: p.payload().is_some(),
                    end_effector_w_m: p.end_effector_w(),
                    wind_w_m_s: p.wind_w_m_s(),
                    motor_cmd_rad_s: v.motor_cmd_rad_s(),
                    armed,
                    custom_mode,
                    crashed: v.stats().plant_errors > 0
                        || osprey::frames::tilt_rad(&state.att_bw) > std::f64::consts::FRAC_PI_2,
                }
            })
            .unwrap_or_else(|| unreachable_truth(t_s))
    }

    /// Run `f` on the plant (read-only truth beyond [`Truth`]).
    pub fn with_plant<R>(&self, f: impl FnOnce(&Plant) -> R) -> Option<R> {
        self.fc.with_vehicle(|v: &PlantVehicle| f(v.plant()))
    }

    /// The autopilot's failsafes so far.
    pub fn failsafes(&self) -> Vec<Failsafe> {
        self.fc.failsafes()
    }

    /// The emulated autopilot (what it received, its mode, parameters); `None` when the
    /// world flies real firmware.
    pub fn flight_controller(&self) -> Option<&FlightController> {
        self.fc.emulated()
    }

    /// The real firmware's run directory (its console log, its own flight log), if any.
    pub fn firmware_run_dir(&self) -> Option<&std::path::Path> {
        match &self.fc {
            Autopilot::Emulated(_) => None,
            Autopilot::Firmware(p) => Some(p.run_dir()),
        }
    }

    /// The emulated servo bus (fault injection, its statistics).
    pub fn servo_bus(&self) -> &EmulatedBus {
        &self.servo
    }

    pub fn motive_stats(&self) -> MotiveStats {
        lock(&self.motive).stats().clone()
    }
}

/// The world always flies a `PlantVehicle`; this is what `truth` would say otherwise.
fn unreachable_truth(t_s: f64) -> Truth {
    Truth {
        t_s,
        state: PlantState::at_rest(Vector3::zeros()),
        contact: Contact::Grounded,
        total_mass_kg: 0.0,
        payload_held: false,
        end_effector_w_m: Vector3::zeros(),
        wind_w_m_s: Vector3::zeros(),
        motor_cmd_rad_s: [0.0; 4],
        armed: false,
        custom_mode: 0,
        crashed: true,
    }
}

impl Drop for SimWorld {
    fn drop(&mut self) {
        self.motive_stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.motive_thread.take() {
            let _ = t.join();
        }
    }
}

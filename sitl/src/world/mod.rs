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

mod autopilot;
pub mod faults;

use std::collections::VecDeque;
use std::net::{Ipv4Addr, SocketAddr};
use std::os::fd::AsRawFd;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use osprey::config::{ArmConfig, MocapConfig, MocapTransport, UpAxis};
use osprey::io::natnet::NatNetVersion;

use crate::coupling::{CouplingError, ServoJoints, lock};
use crate::fast::Scenario;
use crate::fast::scenario::PayloadAction;
use crate::fc::plant_vehicle::{PlantVehicle, PlantVehicleConfig, PlantVehicleError};
use crate::fc::{AdvanceError, Failsafe, FcConfig, FlightController, Personality};
use crate::motive::{Body, MotiveConfig, MotiveServer, ObjectBody, PlantBodies, SourcePose};
use crate::motive::{MotiveStats, Transport};
use crate::plant::{Contact, EnvironmentParams, PayloadParams, Plant, PlantState};
use crate::servo::{EmulatedBus, EmulatorConfig, JointMount, Physics, PtyError};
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
    pub fn spawn(cfg: WorldConfig) -> Result<Self, WorldError> {
        let sc = cfg.scenario;
        let fault_schedule = cfg.faults;
        let vehicle_body = cfg.vehicle_body.clone();
        let seed = cfg.seed.unwrap_or(sc.seed);
        // The seed's draws of the scenario's [randomize] table: the world flown (the
        // companion is built from the nominal scenario and is told none of it).
        let (drawn, _) = sc.for_seed(seed)?;
        let sc = &drawn;
        let mut params = sc.plant_params()?;
        if let Some(m) = cfg.quad_mass_kg {
            params.quad.mass_kg = m;
            params
                .validate()
                .map_err(|e| WorldError::Setup(format!("quad_mass_kg = {m}: {e}")))?;
        }
        let env = EnvironmentParams {
            wind: sc.wind.clone(),
            ..EnvironmentParams::default()
        };
        let mut plant = Plant::new(params, env)?;
        let eta0 = plant.state().eta_rad;

        // The servo bus on a pty, driving the plant's joints.
        let servo = EmulatedBus::spawn(EmulatorConfig {
            mounts: cfg.servo_mounts.to_vec(),
            initial_joint_rad: vec![eta0[0], eta0[1]],
            physics: Physics::External,
            baud: cfg.servo_baud,
        })?;
        let joints = ServoJoints::new(servo.shared())?;

        // The autopilot flying the plant on the simulated clock.
        let mut vcfg = PlantVehicleConfig::for_plant(&plant);
        // After the mixer's config is taken: the autopilot is not told of a thrust loss.
        plant.set_rotor_thrust_loss(sc.plant.thrust_loss);
        vcfg.inner.path = sc.autopilot.attitude;
        // The firmware's own cascade is the personality's: ArduPilot's attitude controller
        // for the ArduPilot personality (`inner::ardupilot_att`).
        if cfg.personality == Personality::Ardupilot
            && vcfg.inner.path == crate::inner::AttitudePath::Px4
        {
            vcfg.inner.path = crate::inner::AttitudePath::Ardupilot;
        }
        vcfg.step_s = 1.0 / sc.plant_rate_hz;
        vcfg.gyro_sigma_rad_s = sc.autopilot.gyro_sigma_rad_s;
        vcfg.seed = seed;
        // Each firmware's landing as flown in its SITL on this plant (sitl/firmware/README.md,
        // "land detection"): PX4's AUTO.LAND descends at MPC_LAND_SPEED 0.7 m/s and its land
        // detector says landed 1.4 s after the touchdown; ArduPilot descends at LAND_SPEED
        // 0.5 m/s and is land-complete (and disarms) 2.35 s after it — the throttle winding
        // down to its floor, then LAND_DETECTOR_TRIGGER_SEC.
        match cfg.personality {
            Personality::Px4 => {
                vcfg.land_speed_m_s = 0.7;
                vcfg.land_detect_s = 1.4;
            }
            Personality::Ardupilot => {
                vcfg.land_speed_m_s = 0.5;
                vcfg.land_detect_s = 2.35;
            }
        }
        let end_effector0 = plant.end_effector_w();
        let vehicle = PlantVehicle::new(plant, vcfg, Some(joints))?;
        let mut fcfg = FcConfig::new(cfg.personality, SocketAddr::from((Ipv4Addr::LOCALHOST, 0)));
        fcfg.setpoint_latency_s = sc.autopilot.setpoint_latency_s;
        fcfg.record = cfg.record_traffic;
        fcfg.log_path = cfg.autopilot_log_path.clone();
        fcfg.signing = cfg.fc_signing.clone();
        if cfg.personality == Personality::Ardupilot
            && !cfg.fc_params.iter().any(|(n, _)| n == "GUID_OPTIONS")
        {
            fcfg = fcfg.with_param("GUID_OPTIONS", 8.0);
        }
        // The emulated ArduPilot watches the companion's heartbeat as the vehicle file sets
        // real ArduPilot up to (FS_GCS_ENABLE 5 with the companion as its GCS), and reads
        // the thrust without angle boost as the file says.
        if cfg.personality == Personality::Ardupilot {
            for name in [
                "FS_GCS_ENABLE",
                "FS_GCS_TIMEOUT",
                "MAV_GCS_SYSID",
                "ATC_ANGLE_BOOST",
            ] {
                if let Some(v) = crate::firmware::ardupilot::vehicle_file_param(name) {
                    fcfg = fcfg.with_param(name, v);
                }
            }
        }
        for (n, v) in &cfg.fc_params {
            fcfg = fcfg.with_param(n, *v);
        }
        let fc = match &cfg.firmware {
            None => Autopilot::Emulated(
                FlightController::spawn_simulated(fcfg, Box::new(vehicle))
                    .map_err(io("start the emulated autopilot"))?,
            ),
            Some(fw) => match &fw.spec {
                crate::firmware::FirmwareSpec::Px4Sitl(bin) => {
                    let mut o =
                        crate::firmware::px4::Px4Options::new(bin.clone(), fw.run_dir.clone());
                    o.params = fw.params.clone();
                    o.seed = seed;
                    Autopilot::Firmware(Box::new(crate::firmware::px4::Px4Sitl::launch(
                        &o, vehicle,
                    )?))
                }
                crate::firmware::FirmwareSpec::ArdupilotSitl(bin) => {
                    let mut o = crate::firmware::ardupilot::ArdupilotOptions::new(
                        bin.clone(),
                        fw.run_dir.clone(),
                    );
                    o.params = fw.params.clone();
                    o.seed = seed;
                    Autopilot::Firmware(Box::new(
                        crate::firmware::ardupilot::ArdupilotSitl::launch(&o, vehicle)?,
                    ))
                }
            },
        };

        // Motive, unicast on an ephemeral command port; frames are sent by the stepper.
        let m = &sc.mocap;
        let base_packet_loss = m.drop_prob;
        let mut bodies_cfg = vec![Body {
            name: cfg.vehicle_body.clone(),
            id: 1,
        }];
        let mut bodies = PlantBodies::vehicle(cfg.vehicle_body.clone());
        if let Some(name) = &cfg.object_body {
            bodies_cfg.push(Body {
                name: name.clone(),
                id: 2,
            });
            bodies = bodies.with_object(
                name.clone(),
                ObjectBody::Payload {
                    resting_pos_w_m: end_effector0,
                    resting_q_w_flu: nalgebra::UnitQuaternion::identity(),
                },
            );
        }
        let mcfg = MotiveConfig {
            addr: Ipv4Addr::LOCALHOST,
            command_port: 0,
            transport: Transport::Unicast,
            version: cfg.natnet_version,
            up_axis: cfg.up_axis,
            rate_hz: m.rate_hz,
            system_latency_s: m.latency_s,
            software_latency_s: m.latency_s.min(0.001),
            pos_noise_m: m.pos_sigma_m,
            rot_noise_rad: m.att_sigma_rad,
            packet_loss: m.drop_prob,
            clock_steps: fault_schedule.clock_steps(),
            duplicate_sends: u32::from(cfg.mocap_duplicates),
            seed: seed ^ 0x6d6f_7469_7665,
            bodies: bodies_cfg,
            ..MotiveConfig::default()
        };
        let slot: Arc<Mutex<Vec<SourcePose>>> = Arc::new(Mutex::new(Vec::new()));
        let src = Arc::clone(&slot);
        let server = MotiveServer::bind(mcfg, move |_t: f64, out: &mut Vec<SourcePose>| {
            out.extend(lock(&src).iter().cloned());
        })
        .map_err(io("bind the emulated Motive"))?;
        let natnet_command = server
            .command_addr()
            .map_err(io("emulated Motive address"))?;
        let cmd_sock = server
            .command_socket()
            .map_err(io("emulated Motive command socket"))?;
        let motive = Arc::new(Mutex::new(server));
        let motive_stop = Arc::new(AtomicBool::new(false));
        let motive_thread = {
            let (m, stop) = (Arc::clone(&motive), Arc::clone(&motive_stop));
            std::thread::Builder::new()
                .name("motive-commands".into())
                .spawn(move || serve_motive_commands(&cmd_sock, &m, &stop))
                .map_err(io("start the Motive command thread"))?
        };

        let mavlink_addr = match &fc {
            Autopilot::Emulated(e) => e.local_addr(),
            Autopilot::Firmware(p) => p.companion_addr(),
        };
        let mocap = MocapConfig {
            server_addr: Ipv4Addr::LOCALHOST,
            local_addr: Ipv4Addr::LOCALHOST,
            transport: MocapTransport::Unicast,
            command_port: natnet_command.port(),
            up_axis: cfg.up_axis,
            vehicle_body: cfg.vehicle_body.clone(),
            target_body: cfg.object_body.clone(),
            expected_rate_hz: m.rate_hz,
            ..MocapConfig::default()
        };
        let endpoints = Endpoints {
            mavlink: format!("udpout:{mavlink_addr}"),
            mavlink_addr,
            natnet_command,
            mocap,
            servo_port: servo.path().to_path_buf(),
        };
        Ok(Self {
            fc,
            motive,
            motive_stop,
            motive_thread: Some(motive_thread),
            servo,
            endpoints,
            slot,
            bodies,
            rate_hz: m.rate_hz,
            latency_s: m.latency_s,
            substep_s: 1.0 / sc.plant_rate_hz,
            scenario: sc.clone(),
            pacing: cfg.pacing,
            next_frame: 0,
            history: VecDeque::new(),
            next_exposure: 0,
            next_event: 0,
            setpoints_at_publish: 0,
            wall_start: None,
            stats: WorldStats::default(),
            faults: fault_schedule,
            fault_state: FaultState::default(),
            recent: VecDeque::new(),
            base_packet_loss,
            vehicle_body,
            publish_clock: cfg.publish_clock,
        })
    }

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

    /// Publication time of frame k, s.
    fn publish_t(&self, k: u64) -> f64 {
        k as f64 / self.rate_hz + self.latency_s
    }

    /// Advance to the next frame's publication time and publish it.
    pub fn step_mocap_period(&mut self) -> Result<Frame, WorldError> {
        let k = self.next_frame;
        let t_pub = self.publish_t(k);
        if self.next_frame > 0 && self.fc.setpoints_received() > self.setpoints_at_publish + 1 {
            self.stats.extra_setpoints += 1;
        }
        if !self.faults.is_empty() {
            self.apply_faults(t_pub)?;
        }
        let mut now = self.fc.time_s();
        loop {
            // Boundaries: the next exposure to record, the next payload event, publication.
            let exposure = self.next_exposure as f64 / self.rate_hz;
            let event = self
                .scenario
                .payload
                .get(self.next_event)
                .map_or(f64::INFINITY, |e| e.t_s);
            if exposure <= now + 1e-12 {
                self.record_exposure();
                continue;
            }
            if event <= now + 1e-12 {
                self.apply_payload_event()?;
                continue;
            }
            let target = t_pub.min(event).min(exposure);
            if target <= now + 1e-12 {
                break;
            }
            self.fc.advance_to(target, self.substep_s)?;
            now = target;
        }

        let mut late_s = 0.0;
        if self.pacing == Pacing::Realtime {
            let start = *self.wall_start.get_or_insert_with(Instant::now);
            let due = start + Duration::from_secs_f64(t_pub);
            let now_wall = Instant::now();
            if now_wall < due {
                std::thread::sleep(due - now_wall);
            } else {
                let late = now_wall.duration_since(due).as_secs_f64();
                late_s = late;
                self.stats.late_max_s = self.stats.late_max_s.max(late);
                if late > 1.0 / self.rate_hz {
                    self.stats.late_frames += 1;
                }
                if late > FALL_BEHIND_S {
                    // Racing to catch up would fly the vehicle through that time with the
                    // companion given no chance to answer (its autopilot would see a
                    // setpoint gap the companion never left). Drop the time instead.
                    if let Some(s) = self.wall_start.as_mut() {
                        *s += Duration::from_secs_f64(late);
                    }
                    self.stats.fell_behind += 1;
                    self.stats.dropped_s += late;
                }
            }
        }

        let poses = match self.history.front() {
            Some((n, _)) if *n == k => self.history.pop_front().map(|(_, p)| p),
            _ => None,
        }
        .unwrap_or_default();
        let poses = if self.faults.is_empty() {
            poses
        } else {
            self.delayed(k, poses)
        };
        *lock(&self.slot) = poses;
        if let Some(c) = &self.publish_clock {
            c.set(osprey::time::Stamp::from_secs_f64(t_pub));
        }
        // Count before sending: an answer may arrive before send_next_frame returns.
        self.setpoints_at_publish = self.fc.setpoints_received();
        let sent = lock(&self.motive)
            .send_next_frame()
            .map_err(io("send a NatNet frame"))?;
        self.next_frame += 1;
        self.stats.frames += 1;
        Ok(Frame {
            number: k,
            t_s: t_pub,
            exposure_t_s: k as f64 / self.rate_hz,
            sent,
            late_s,
        })
    }

    /// The schedule's state at `t_s` applied to the emulators (only what changed).
    fn apply_faults(&mut self, t_s: f64) -> Result<(), WorldError> {
        let st = self.faults.state_at(t_s);
        if st == self.fault_state {
            return Ok(());
        }
        let old = std::mem::replace(&mut self.fault_state, st.clone());
        {
            let mut m = lock(&self.motive);
            let c = m.config_mut();
            c.packet_loss = self.base_packet_loss.max(st.mocap_loss);
            c.dropouts = if st.mocap_dropout {
                vec![(f64::NEG_INFINITY, f64::INFINITY)]
            } else {
                Vec::new()
            };
            c.occlusions = if st.occluded {
                vec![(self.vehicle_body.clone(), f64::NEG_INFINITY, f64::INFINITY)]
            } else {
                Vec::new()
            };
            c.system_latency_s = self.latency_s + self.delay_frames() as f64 / self.rate_hz;
        }
        self.fc.apply_faults(&st)?;
        {
            let mut bus = self.servo.bus();
            for id in st.servos_silent.union(&old.servos_silent) {
                if let Some(s) = bus.servo_mut(*id) {
                    s.faults.silent = st.servos_silent.contains(id);
                }
            }
            for id in st.servos_overloaded.difference(&old.servos_overloaded) {
                if let Some(s) = bus.servo_mut(*id) {
                    s.inject_overload();
                }
            }
        }
        let wind = Vector3::from(st.wind_w_m_s);
        let scale = st.thrust_scale;
        self.fc.with_vehicle_mut(|v: &mut PlantVehicle| {
            v.plant_mut().set_wind_extra_w_m_s(wind);
            v.plant_mut().set_rotor_thrust_scale(scale);
        });
        if st.payload_kg != old.payload_kg {
            if old.payload_kg > 0.0 {
                self.release_payload();
            }
            if st.payload_kg > 0.0 {
                let side = 0.05f64;
                self.attach_payload(&PayloadParams {
                    mass_kg: st.payload_kg,
                    inertia_kg_m2: [st.payload_kg * side * side / 6.0; 3],
                })?;
            }
        }
        Ok(())
    }

    /// The active latency fault in whole mocap periods.
    fn delay_frames(&self) -> u64 {
        (self.fault_state.mocap_extra_latency_s * self.rate_hz).round() as u64
    }

    /// Frame k's poses, or (under a latency fault) those of the frame exposed that much
    /// earlier; the server stamps the longer latency.
    fn delayed(&mut self, k: u64, poses: Vec<SourcePose>) -> Vec<SourcePose> {
        self.recent.push_back((k, poses.clone()));
        while self.recent.len() > 128 {
            self.recent.pop_front();
        }
        let d = self.delay_frames();
        if d == 0 {
            return poses;
        }
        let want = k.saturating_sub(d);
        self.recent
            .iter()
            .find(|(n, _)| *n == want)
            .map(|(_, p)| p.clone())
            .unwrap_or(poses)
    }

    /// What the fault schedule has the emulators doing now.
    pub fn fault_state(&self) -> &FaultState {
        &self.fault_state
    }

    fn record_exposure(&mut self) {
        let mut out = Vec::new();
        let bodies = &self.bodies;
        self.fc
            .with_vehicle(|v: &PlantVehicle| bodies.poses(v.plant(), &mut out));
        self.history.push_back((self.next_exposure, out));
        self.next_exposure += 1;
    }

    fn apply_payload_event(&mut self) -> Result<(), WorldError> {
        let Some(ev) = self.scenario.payload.get(self.next_event).cloned() else {
            return Ok(());
        };
        self.next_event += 1;
        let r = self
            .fc
            .with_vehicle_mut(|v: &mut PlantVehicle| match ev.action {
                PayloadAction::Pick => {
                    let side = 0.05f64;
                    let p = PayloadParams {
                        mass_kg: ev.mass_kg,
                        inertia_kg_m2: ev
                            .inertia_kg_m2
                            .unwrap_or([ev.mass_kg * side * side / 6.0; 3]),
                    };
                    v.plant_mut()
                        .attach_payload(&p, &Vector3::zeros(), &Vector3::zeros())
                        .map_err(|e| e.to_string())
                }
                PayloadAction::Drop => {
                    v.plant_mut().release_payload();
                    Ok(())
                }
            });
        match r {
            Some(Err(message)) => Err(WorldError::Payload {
                t_s: ev.t_s,
                message,
            }),
            _ => Ok(()),
        }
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

/// Answer Motive commands as they arrive (the stepper sends the frames).
fn serve_motive_commands(
    sock: &std::net::UdpSocket,
    server: &Mutex<MotiveServer>,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        let mut pfd = libc::pollfd {
            fd: sock.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd for a socket this thread holds open.
        let ready = unsafe { libc::poll(&mut pfd, 1, 50) };
        if ready > 0 && lock(server).serve_commands(Duration::ZERO).is_err() {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

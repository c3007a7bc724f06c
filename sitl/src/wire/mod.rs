//! Wire-mode SITL (`osprey sitl`, the default): the companion runtime — exactly
//! `osprey::runtime::run::fly`, the `osprey fly` code path — against the [`SimWorld`]
//! (emulated autopilot on loopback UDP MAVLink, emulated Motive on loopback UDP NatNet,
//! emulated XH430 bus on a pty, one simulated clock). Only the addresses in the config differ
//! from a real flight, and the clock: the companion reads the world's simulated time (a
//! [`SimClock`] the world sets to each frame's publication time), so its estimator and
//! guards see the same time base as on the vehicle whatever the wall clock does.
//!
//! * **Lockstep** (default): the world publishes a frame, then waits (bounded) until the
//!   companion has ticked on it and, if it sent one, until the autopilot has its
//!   SET_ATTITUDE_TARGET. Deterministic up to the companion's command and servo threads.
//! * **Realtime**: the world paces itself on the wall clock.
//!
//! The scenario becomes a mission: take-off to the scenario's height, its figure as one
//! leg, the arm reference as `joints` tasks at 20 Hz. The mission starts its clock at
//! take-off (after engage and arm), so scenario times are mission times here; the world's
//! payload events happen at the same mission times (they are shifted by the engage time).
//!
//! The scorecard uses the plant's truth at each frame's publication against the reference
//! the companion flew in that tick; latency is NatNet hand-over → SET_ATTITUDE_TARGET sent,
//! on the wall clock.
//!
//! # Where it lives
//!
//! This file sets the flight up ([`run`]: the world's config, the companion pointed at it)
//! and collects the result; `mission.rs` turns the scenario into the mission, `stepper.rs`
//! runs the companion's thread and steps the world against it, `score.rs` scores the flight
//! and adds the simulator's side to its log.

mod mission;
mod score;
mod stepper;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;
use std::sync::mpsc;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use osprey::config::{AutopilotProfile, Config};
use osprey::runtime::mission::ArmTask;
use osprey::runtime::run::{RunError, RunReport};
use osprey::scorecard::Scorecard;
use osprey::time::{SimClock, Stamp};

use crate::fast::{GainSet, Scenario, companion_config};
use crate::fc::Personality;
use crate::world::faults::FaultSchedule;
use crate::world::{Endpoints, Pacing, SimWorld, WorldConfig, WorldError};
pub use mission::mission_for;
pub use score::{score_counts, score_inputs, score_setup};
use stepper::CompanionLink;

#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error(transparent)]
    Fast(#[from] crate::fast::FastError),
    #[error("world: {0}")]
    World(#[from] WorldError),
    #[error("companion: {0}")]
    Companion(#[from] RunError),
    #[error("{0}")]
    Other(String),
}

/// What may change from the scenario.
#[derive(Debug, Clone)]
pub struct WireOptions {
    pub seed: Option<u64>,
    pub gains: GainSet,
    pub controller: String,
    pub pacing: Pacing,
    pub log_dir: PathBuf,
    /// Per-frame bound of the lockstep wait.
    pub answer_bound: Duration,
    /// The operator's stop (Ctrl-C / SIGTERM in `osprey sitl`): the companion lands.
    pub stop: Arc<AtomicBool>,
    /// The mission's arm tasks instead of the scenario's arm reference (as `joints` tasks
    /// at 20 Hz): e.g. a `reach` for the arm policy.
    pub arm_tasks: Option<Vec<ArmTask>>,
    /// Also stream this Motive rigid body (the object; see `WorldConfig::object_body`),
    /// which the companion then tracks as its `mocap.target_body`.
    pub object_body: Option<String>,
    /// Faults the world injects, on its simulated clock (see [`crate::world::faults`]).
    pub faults: FaultSchedule,
    /// Keep per-tick and per-frame records (the companion's trace, the plant's truth, the
    /// autopilot's message record) for the scorecard. Off for a soak: memory then measures
    /// the flight code, and the scorecard's tracking figures are empty (`truth` holds the
    /// last frame only).
    pub keep_trace: bool,
    /// The emulated Motive's frame rate instead of the scenario's (Motive streams at 120,
    /// 240 or 360 Hz; the companion still ticks at `runtime.control_rate_hz`).
    pub mocap_rate_hz: Option<f64>,
    /// Deliver every NatNet datagram twice.
    pub mocap_duplicates: bool,
    /// Realtime: the companion holds this long after connecting before its first tick,
    /// while Motive streams (a slow preflight leaving a backlog on its socket).
    pub start_delay: Duration,
    /// Realtime: starve the companion's threads of CPU ([`crate::starve`]).
    pub starve: Option<crate::starve::Starve>,
    /// Which firmware the emulated autopilot is (`osprey sitl --autopilot px4|ardupilot`);
    /// the companion's `autopilot.profile` follows it. `None`: the config's profile.
    pub personality: Option<Personality>,
    /// Real firmware instead of the emulator (`osprey sitl --autopilot px4-sitl:PATH`);
    /// its run directory goes beside the flight log.
    pub firmware: Option<crate::firmware::FirmwareSpec>,
    /// Firmware parameters over Osprey's (`NAME`, value), e.g. a failsafe's action.
    pub firmware_params: Vec<(String, f64)>,
    /// The plant's frame mass instead of the vehicle file's, kg (`osprey tune`).
    pub quad_mass_kg: Option<f64>,
    /// Serve the companion's log live (`osprey sitl --live`).
    pub live: Option<osprey::log::live::LiveOptions>,
}

impl Default for WireOptions {
    fn default() -> Self {
        Self {
            seed: None,
            gains: GainSet::Default,
            controller: osprey::control::registry::PRIMARY.into(),
            pacing: Pacing::Lockstep,
            log_dir: PathBuf::from("flights"),
            answer_bound: Duration::from_secs(2),
            stop: Arc::new(AtomicBool::new(false)),
            arm_tasks: None,
            object_body: None,
            faults: FaultSchedule::default(),
            keep_trace: true,
            mocap_rate_hz: None,
            mocap_duplicates: false,
            start_delay: Duration::ZERO,
            starve: None,
            personality: None,
            firmware: None,
            firmware_params: Vec::new(),
            quad_mass_kg: None,
            live: None,
        }
    }
}

/// The emulated autopilot's own log while the flight runs: removed if the flight ends
/// before it is moved beside the companion's log.
struct AutopilotLogTemp {
    path: Option<PathBuf>,
    /// `ulg` (PX4 ULog) or `bin` (ArduPilot DataFlash).
    ext: &'static str,
}

impl AutopilotLogTemp {
    /// The emulated autopilot writes its own log, as the firmware does: into the temporary
    /// directory (the log directory is the companion's to create, or to refuse), moved beside
    /// the companion's log (same name, `.ulg` or `.bin`) once the flight is over, removed if
    /// it is not. Real firmware keeps its own in its run directory: no path.
    fn new(opts: &WireOptions, personality: Personality) -> Self {
        let ext = match personality {
            Personality::Px4 => "ulg",
            Personality::Ardupilot => "bin",
        };
        let path = opts.firmware.is_none().then(|| {
            std::env::temp_dir().join(format!(
                "osprey-autopilot-{}-{}.{ext}",
                std::process::id(),
                osprey::log::writer::unix_now_ns()
            ))
        });
        Self { path, ext }
    }

    /// Move the log beside the companion's `log_path`; where it went.
    fn keep_beside(&mut self, log_path: &Path) -> Option<PathBuf> {
        self.path.take().and_then(|tmp| {
            let to = log_path.with_extension(self.ext);
            let moved = std::fs::rename(&tmp, &to)
                .or_else(|_| std::fs::copy(&tmp, &to).map(drop))
                .is_ok();
            let _ = std::fs::remove_file(&tmp);
            moved.then_some(to)
        })
    }
}

impl Drop for AutopilotLogTemp {
    fn drop(&mut self) {
        if let Some(p) = self.path.take() {
            let _ = std::fs::remove_file(p);
        }
    }
}

/// One truth sample per frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TruthRow {
    pub t_s: f64,
    pub pos_w_m: Vector3<f64>,
    pub att_w_flu: nalgebra::UnitQuaternion<f64>,
    pub end_effector_w_m: Vector3<f64>,
    pub total_mass_kg: f64,
    pub crashed: bool,
    /// The frame went out (not withheld by the scenario's loss or a fault).
    pub frame_sent: bool,
    /// Realtime: how late the world published it against the wall clock, s.
    pub late_s: f64,
    /// Its NatNet frame number.
    pub frame: u64,
}

/// A finished wire flight.
#[derive(Debug)]
pub struct WireFlight {
    pub card: Scorecard,
    /// The emulated autopilot's own flight log beside the companion's (PX4 ULog `.ulg`,
    /// ArduPilot DataFlash `.bin`; `None` for real firmware).
    pub autopilot_log: Option<PathBuf>,
    pub report: RunReport,
    pub truth: Vec<TruthRow>,
    pub world_timeouts: u64,
    pub world_frames: u64,
    /// NatNet frames the world published (not withheld by loss or a dropout).
    pub frames_sent: u64,
    /// The emulated autopilot's own failsafes (e.g. its setpoint-loss LAND), by reason.
    pub autopilot_failsafes: Vec<String>,
    /// The EKF origin the companion gave the emulated autopilot (lat, lon 1e-7 °, alt mm).
    pub autopilot_ekf_origin: Option<(i32, i32, i32)>,
    /// Realtime: frames the world published more than one period late.
    pub world_late_frames: u64,
    /// Realtime: the latest a frame went out against its due time, s.
    pub world_late_max_s: f64,
    /// Realtime: times the world fell behind the wall clock (host paused or overloaded) and
    /// dropped the time, and the time dropped, s ([`crate::world::FALL_BEHIND_S`]).
    pub world_fell_behind: u64,
    pub world_dropped_s: f64,
    /// The plant's touchdowns (a landing that settles with a hop counts two).
    pub touchdowns: u64,
    /// The hardest of them (speed and tilt just before the impact): the landing.
    pub touchdown: Option<crate::plant::Touchdown>,
}

/// Fly `scenario` in wire mode.
pub fn run(
    scenario: &Scenario,
    base: &Config,
    opts: &WireOptions,
) -> Result<WireFlight, WireError> {
    let wall = Instant::now();
    let scenario = &flight_scenario(scenario, opts)?;
    let mut cfg = companion_config(scenario, base, opts.gains)?;
    let personality = personality_for(&cfg, opts);
    let mut ap_log_tmp = AutopilotLogTemp::new(opts, personality);
    let clock = SimClock::new();
    clock.set(Stamp::ZERO);
    let wc = world_config(scenario, &cfg, opts, personality, &clock, &ap_log_tmp)?;
    let mut world = SimWorld::spawn(wc)?;
    point_at_world(
        &mut cfg,
        world.endpoints(),
        personality,
        scenario.mocap.rate_hz,
    );

    let start = world.truth().state.pos_w_m;
    let mut mission = mission_for(scenario, &start);
    if let Some(tasks) = &opts.arm_tasks {
        mission.arm = tasks.clone();
    }
    let (tick_tx, tick_rx) = mpsc::channel::<(bool, bool)>();
    let link = CompanionLink {
        ticks: tick_rx,
        done: Arc::new(AtomicBool::new(false)),
        stop: opts.stop.clone(),
    };
    let companion =
        stepper::spawn_companion(&cfg, scenario, opts, mission, &clock, tick_tx, &link.done)?;
    let (truth, frames_sent) = stepper::fly_frames(&mut world, &link, &clock, scenario, opts)?;
    if opts.pacing != Pacing::Realtime {
        stepper::run_on_wall_clock(&clock, &companion);
    }
    let report = match companion.join() {
        Ok(r) => r?,
        Err(_) => return Err(WireError::Other("the companion thread panicked".into())),
    };
    let stats = world.stats().clone();
    let autopilot_failsafes = world.failsafes().into_iter().map(|f| f.reason).collect();
    let autopilot_ekf_origin = world.flight_controller().and_then(|fc| fc.ekf_origin());
    let ee_b = score::desired_ee_b(&world, scenario, &report);
    let (touchdown, touchdowns) = world
        .with_plant(|p| (p.hardest_touchdown(), p.touchdown_count()))
        .unwrap_or((None, 0));
    drop(world);
    let autopilot_log = ap_log_tmp.keep_beside(&report.log_path);
    let wall_s = wall.elapsed().as_secs_f64();
    let (card, report) =
        score::score_and_log(scenario, opts, personality, report, &truth, &ee_b, wall_s);
    Ok(WireFlight {
        card,
        autopilot_log,
        report,
        truth,
        world_timeouts: stats.timeouts,
        world_late_frames: stats.late_frames,
        world_late_max_s: stats.late_max_s,
        world_fell_behind: stats.fell_behind,
        world_dropped_s: stats.dropped_s,
        world_frames: stats.frames,
        frames_sent,
        autopilot_failsafes,
        autopilot_ekf_origin,
        touchdowns,
        touchdown,
    })
}

/// The scenario as flown (the mocap rate `opts` asks for), checked against the pacing: a
/// starved companion and a start-up backlog only exist in real time.
fn flight_scenario(scenario: &Scenario, opts: &WireOptions) -> Result<Scenario, WireError> {
    let mut scenario = scenario.clone();
    if let Some(r) = opts.mocap_rate_hz {
        if !(r.is_finite() && r > 0.0 && r <= 1000.0) {
            return Err(WireError::Other(format!(
                "mocap rate {r} Hz: not in (0, 1000] Hz"
            )));
        }
        scenario.mocap.rate_hz = r;
    }
    let realtime = opts.pacing == Pacing::Realtime;
    if !realtime && (opts.starve.is_some() || !opts.start_delay.is_zero()) {
        return Err(WireError::Other(
            "a starved companion and a start-up backlog are real-time faults: use --realtime"
                .into(),
        ));
    }
    Ok(scenario)
}

/// The autopilot flown: the firmware's, else the one asked for, else the config's profile.
fn personality_for(cfg: &Config, opts: &WireOptions) -> Personality {
    let personality = opts.personality.unwrap_or(match cfg.autopilot.profile {
        AutopilotProfile::Px4 => Personality::Px4,
        AutopilotProfile::Ardupilot => Personality::Ardupilot,
    });
    match &opts.firmware {
        Some(crate::firmware::FirmwareSpec::Px4Sitl(_)) => Personality::Px4,
        Some(crate::firmware::FirmwareSpec::ArdupilotSitl(_)) => Personality::Ardupilot,
        None => personality,
    }
}

/// The world for this flight: the scenario, the autopilot (emulated or firmware, sharing
/// the companion's signing key), the servos mounted as the companion's `[arm]` says, the
/// faults, and the clock the world moves in real time.
fn world_config(
    scenario: &Scenario,
    cfg: &Config,
    opts: &WireOptions,
    personality: Personality,
    clock: &SimClock,
    ap_log: &AutopilotLogTemp,
) -> Result<WorldConfig, WireError> {
    let mut wc = WorldConfig::new(scenario.clone());
    wc.personality = personality;
    if let Some(spec) = &opts.firmware {
        let stamp = osprey::log::writer::unix_now_ns();
        wc.firmware = Some(crate::world::FirmwareWorld {
            spec: spec.clone(),
            run_dir: opts
                .log_dir
                .join(format!("{}-{}-{stamp}", spec.name(), scenario.name)),
            params: opts.firmware_params.clone(),
        });
    }
    wc.seed = opts.seed;
    wc.quad_mass_kg = opts.quad_mass_kg;
    wc.pacing = opts.pacing;
    wc.servo_mounts = WorldConfig::mounts_from(&cfg.arm);
    wc.vehicle_body = cfg.mocap.vehicle_body.clone();
    wc.object_body = opts.object_body.clone();
    wc.faults = opts.faults.clone();
    wc.record_traffic = opts.keep_trace;
    wc.mocap_duplicates = opts.mocap_duplicates;
    wc.autopilot_log_path = ap_log.path.clone();
    // In real time the world moves the clock as each frame goes out; in lockstep the
    // stepper (`stepper::fly_frames`) moves it before each step.
    if opts.pacing == Pacing::Realtime {
        wc.publish_clock = Some(clock.clone());
    }
    // A companion that signs: the emulated autopilot shares its key and policy (sign what it
    // sends; refuse unsigned frames when the companion does), as a real pairing would.
    if let Some(path) = &cfg.autopilot.signing_key_file {
        let key = osprey::io::mavlink::SigningKey::load(std::path::Path::new(path))
            .map_err(|e| WireError::Other(format!("signing key: {e}")))?;
        wc.fc_signing = Some(crate::fc::FcSigning {
            key: *key.bytes(),
            require: cfg.autopilot.require_signing,
            sign_outgoing: true,
        });
    }
    Ok(wc)
}

/// Point the companion at the world: only the addresses change, and the profile follows
/// the firmware flown.
fn point_at_world(cfg: &mut Config, ep: &Endpoints, personality: Personality, mocap_rate_hz: f64) {
    cfg.autopilot.profile = match personality {
        Personality::Px4 => AutopilotProfile::Px4,
        Personality::Ardupilot => AutopilotProfile::Ardupilot,
    };
    cfg.autopilot.connection = ep.mavlink.clone();
    cfg.autopilot.gcs = None;
    cfg.mocap = osprey::config::MocapConfig {
        expected_rate_hz: mocap_rate_hz,
        ..ep.mocap.clone()
    };
    cfg.arm.port = ep.servo_port.display().to_string();
    // The pty shares a loaded machine with the world's threads: a generous exchange bound
    // (a real U2D2 answers within 1 ms; `arm.timeout_ms` = 20 ms on the vehicle).
    cfg.arm.timeout_ms = cfg.arm.timeout_ms.max(250);
}

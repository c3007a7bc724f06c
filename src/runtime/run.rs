//! The companion's shell: devices, threads, the control loop. `osprey fly` runs it against
//! the vehicle; the wire-mode SITL runs the same function against the emulators, with only
//! the addresses in the config changed.
//!
//! ```text
//!  NatNet sockets ─▶ control thread: drain → newest frame → pacer → mission.step → Companion::tick ──▶ Link (SET_ATTITUDE_TARGET,
//!  (both, drained    (watchdog: a tick after two control   │        │                                vision pose; its own rx/
//!   every tick)       periods without a frame to tick on)  │        └─▶ log sender ──▶ writer thread (MCAP)
//!                                                          ├─▶ arm thread (Dynamixel, blocking, 100 Hz)
//!                                                          └─▶ command thread (engage, arm, LAND, disarm:
//!                                                              exchanges that wait for ACKs)
//! ```
//!
//! **Threads, not tokio tasks.** The I/O layers landed as blocking sockets/ports with their
//! own threads (`io::mavlink::Link` runs its receive and heartbeat threads, the NatNet client
//! and the Dynamixel link are blocking by design). The delay that matters — the newest
//! frame → SET_ATTITUDE_TARGET sent — is shortest with the control tick on the thread that
//! reads the NatNet sockets: no hand-off to an executor between the two. Everything that can
//! block for longer than a tick (COMMAND_LONG with ACK and retries, the servo bus) runs on
//! its own thread and talks to the control thread through channels and a mutex that is held
//! for a copy.
//!
//! **Never on old data.** Each pass reads every queued datagram and keeps only the newest
//! frame (`NatNetClient::poll_newest`); the [`TickPacer`] ticks on it at
//! `runtime.control_rate_hz` whatever the stream's rate (frames between feed the estimator);
//! the queue left by the start-up is flushed before the first tick. Ages are measured from
//! camera mid-exposure (derived from the kernel's arrival stamp), never from the read.
//!
//! Timing, per tick, on `/timing` and in the [`RunReport`]: compute time (read → outputs
//! ready), latency (NatNet datagram read → SET_ATTITUDE_TARGET written), mocap age
//! (mid-exposure of the newest vehicle frame → setpoint written) and queue delay (kernel
//! arrival → read).

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::config::{AutopilotProfile, Config};
use crate::control::registry;
use crate::estimate::MocapSample as EstSample;
use crate::io::dynamixel::arm::Arm;
use crate::io::mavlink::modes::external_mode_name;
use crate::io::mavlink::{AttitudeSetpoint, FlightMode, Link, LinkOptions};
use crate::io::natnet::{ArrivalSource, ClientOptions, NatNetClient, Received};
use crate::log::record::{AutopilotState, BodyPose};
use crate::log::{
    ClockEpoch, Event, FlightLog, Level, LogMetadata, LogOptions, LogSender, LogSummary,
};
use crate::runtime::guards::servo::ServoSample;
use crate::runtime::mission::{
    ArmSense, Mission, MissionAction, MissionContext, MissionFile, Phase, StopOutcome,
};
use crate::runtime::pacer::{TickPacer, Watchdog};
use crate::runtime::tick::{
    ArmInput, AutopilotInput, Companion, FlightCommand, MissionInput, TickInputs, failsafe_name,
};
use crate::runtime::timing::Decimator;
use crate::runtime::vision::{VisionCounts, VisionForwarder, VisionSample};
use crate::time::{Clock, Stamp};

/// How a run is set up beyond the config.
pub struct RunOptions {
    pub mission: MissionFile,
    /// Name in the log file and metadata (mission or scenario name).
    pub scenario: String,
    /// `real` or `wire`.
    pub mode: &'static str,
    pub log_dir: PathBuf,
    pub clock: Arc<dyn Clock>,
    /// Set by Ctrl-C / SIGTERM (or a test): land, then end.
    pub stop: Arc<AtomicBool>,
    /// Fly with the arm (open the servo bus).
    pub use_arm: bool,
    /// Hard limit on the run, wall seconds (a safety net for SITL and tests).
    pub max_duration_s: Option<f64>,
    pub natnet: ClientOptions,
    pub controller: String,
    /// Measure the mocap→setpoint latency on the wall clock, from the moment the NatNet
    /// client hands over the decoded frame, instead of on `clock` from the packet's receipt
    /// stamp: for a simulated `clock`, on which no time passes within a tick.
    pub wall_latency: bool,
    /// Told after every tick: (the tick had a NatNet frame, it sent a setpoint). The
    /// lockstep SITL uses it to know the companion is done with a frame.
    pub on_tick: Option<Sender<(bool, bool)>>,
    /// Longest wait for the previous tick's servo cycle before a tick (see
    /// [`ARM_CYCLE_WAIT`], the flight value).
    pub arm_cycle_wait: Duration,
    /// Keep a [`TraceRow`] and the arm goal of every tick in the report (SITL scorecards and
    /// comparisons). Off for `osprey fly`: on a long flight they are what grows (≈ 150 B a
    /// tick, 65 MB an hour at 120 Hz); the flight log has it all anyway.
    pub keep_trace: bool,
    /// Hold this long between bringing the devices up and the first tick (SITL fault
    /// injection: a slow preflight that leaves seconds of frames queued on the socket, which
    /// the loop must throw away rather than work through). Zero in flight.
    pub start_delay: Duration,
    /// Serve the log's channels live over the Foxglove WebSocket protocol (`--live`).
    pub live: Option<crate::log::live::LiveOptions>,
}

/// One tick, for scorecards and comparisons.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceRow {
    pub t_s: f64,
    pub est_pos_w_m: [f64; 3],
    pub ref_pos_w_m: [f64; 3],
    pub mass_est_kg: Option<f64>,
    pub thrust_norm: Option<f64>,
    /// The mission was in its flying phase (take-off and legs).
    pub flying: bool,
    /// The attitude setpoint sent this tick, body FLU → world.
    pub att_sp_w_flu: Option<nalgebra::UnitQuaternion<f64>>,
}

/// What a run measured.
#[derive(Debug, Clone, Default)]
pub struct RunReport {
    pub log_path: PathBuf,
    pub log: Option<LogSummary>,
    pub ticks: u64,
    pub frames_rx: u64,
    pub frames_dropped: u64,
    pub setpoints_tx: u64,
    /// NatNet datagram read → SET_ATTITUDE_TARGET written, µs, one per setpoint sent on a
    /// tick with a frame: the companion's own share of the delay.
    pub latency_us: Vec<f64>,
    /// Camera mid-exposure of the newest vehicle frame → SET_ATTITUDE_TARGET written, ms,
    /// one per setpoint: the age of the data each command was computed from.
    pub mocap_age_ms: Vec<f64>,
    /// The longest any NatNet datagram waited in the socket queue (kernel arrival → read)
    /// since the tick before, µs, one per tick with a frame: how far behind its stream the
    /// loop was.
    pub queue_delay_us: Vec<f64>,
    /// Wall-clock read time of every frame ticked on, s since the run started (the loop's
    /// jitter: [`super::timing::jitter`]).
    pub rx_wall_s: Vec<f64>,
    /// Read → outputs ready, µs, one per tick.
    pub compute_us: Vec<f64>,
    /// What the NatNet client read and threw away (see [`MocapIngest`]).
    pub mocap: MocapIngest,
    /// Setpoints not sent because the data they came from was older than
    /// `guards.mocap_stale_ms` when they were ready to go and no mocap guard had fired
    /// yet (the host stalled between the tick and the send); the next tick's guard fires.
    pub setpoints_withheld_stale: u64,
    /// Mocap poses forwarded to the autopilot's EKF, and those that were not.
    pub vision: VisionCounts,
    /// Ticks more than `guards.loop_stall_ms` after the one before (`guards::stall`).
    pub loop_stalls: u64,
    /// After Ctrl-C / SIGTERM: how the flight ended (`None`: no stop was asked for).
    pub stop: Option<StopOutcome>,
    pub failsafes: Vec<String>,
    pub final_phase: Option<Phase>,
    pub pilot_override: bool,
    pub land_commanded: bool,
    /// Errors the shell met and carried on with (send failures, command refusals).
    pub errors: Vec<String>,
    pub wall_s: f64,
    /// One row per tick (fast vs wire comparisons, the wire scorecard).
    pub trace: Vec<TraceRow>,
    /// When the mission's take-off started, on the run's clock, s.
    pub flying_from_s: Option<f64>,
    /// Ticks on which the arm policy ran, and on how many the shield held the pose.
    pub policy_ticks: u64,
    pub policy_fallbacks: u64,
    /// Every arm goal handed to the servo thread (rad), in order.
    pub arm_goals_sent: Vec<[f64; 2]>,
    /// NatNet frames whose ticks gave no plausible latency (Motive's clock stepped): stamped
    /// with the last plausible one (`PacketCounters::latency_implausible`).
    pub mocap_latency_implausible: u64,
    /// NatNet datagrams whose kernel arrival stamp was not believed (the wall clock stepped
    /// between arrival and read): stamped at their read (`PacketCounters::arrival_implausible`).
    pub mocap_arrival_implausible: u64,
}

/// The NatNet client's side of the run: what it read, and what it did not act on.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize)]
pub struct MocapIngest {
    /// Datagrams found queued when the loop started, thrown away unread (frames that
    /// arrived while the preflight and the devices came up).
    pub flushed: u64,
    /// Datagrams read in flight, of every kind.
    pub datagrams: u64,
    /// Frames read in the same drain as a newer one: never decoded.
    pub superseded: u64,
    /// Second copies of frames already seen (Motive's multicast + unicast, a duplicating
    /// network), dropped.
    pub duplicates: u64,
    /// Frames older than one already seen, dropped.
    pub out_of_order: u64,
    /// Frames between ticks (a stream faster than `runtime.control_rate_hz`): fed to the
    /// estimator, not ticked on.
    pub between_ticks: u64,
    /// Reads that found a datagram which had queued for longer than one mocap period.
    pub queue_delay_over_period: u64,
    /// Most bytes found queued on the client's sockets before a read (`ss -m`'s `r`).
    pub queued_bytes_max: u64,
    /// Datagrams the kernel dropped on a full socket queue (`None` where it is not counted).
    pub kernel_drops: Option<u64>,
    /// Where arrival times came from (`kernel` or, without kernel stamps, `read_time`).
    pub arrival_source: Option<ArrivalSource>,
}

#[derive(Debug, thiserror::Error)]
pub enum RunError {
    #[error("autopilot link: {0}")]
    Link(#[from] crate::io::mavlink::LinkError),
    #[error("no autopilot heartbeat: {0}")]
    NoAutopilot(crate::io::mavlink::LinkError),
    #[error("mocap: {0}")]
    Mocap(#[from] crate::io::natnet::ClientError),
    #[error("arm: {0}")]
    Arm(#[from] crate::io::dynamixel::error::DxlError),
    #[error("controller: {0}")]
    Controller(#[from] registry::RegistryError),
    #[error("companion: {0}")]
    Tick(#[from] crate::runtime::tick::TickError),
    #[error("flight log: {0}")]
    Log(#[from] crate::log::LogError),
    #[error("{0}")]
    Policy(#[from] crate::runtime::policy_goals::PolicyGoalsError),
    #[error("{0}")]
    Thread(String),
}

/// Shell-side commands that wait for ACKs.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Cmd {
    EngageAndArm,
    Land,
    Disarm,
}

/// What the command thread reports: the log line, the command and whether it succeeded.
type CmdOutcome = (Level, String, Cmd, bool);

/// LAND requests (the first and its retries, each with the link's own ACK retries) the
/// autopilot may deny or leave unanswered before the companion flies the descent itself.
pub const LAND_ATTEMPTS: u32 = 2;

/// The arm thread's view, shared with the control thread.
#[derive(Debug, Default)]
struct ArmShared {
    goal: Option<[f64; 2]>,
    state: Option<ArmInput>,
    /// Bus cycles completed.
    cycles: u64,
}

/// Longest wait for the previous tick's bus cycle before a tick uses the arm state. A
/// goal write and a sync read take ~1 ms at 1 Mbaud, well inside a 120 Hz period, so on the
/// vehicle this never waits; on a simulated clock that runs faster than the wall clock it
/// keeps the servo reads one per tick.
pub const ARM_CYCLE_WAIT: Duration = Duration::from_millis(3);

fn mode_name(profile: crate::config::AutopilotProfile, m: FlightMode) -> &'static str {
    match m {
        FlightMode::External => external_mode_name(profile),
        FlightMode::Land => "LAND",
        FlightMode::ReturnToLaunch => "RTL",
        FlightMode::Hold => "HOLD",
        FlightMode::Other(_) => "OTHER",
    }
}

fn percentile(v: &[f64], p: f64) -> Option<f64> {
    crate::scorecard::percentile(v, p)
}

impl RunReport {
    /// The NatNet side of the run in a line, for the operator (`osprey fly`, `osprey sitl`):
    /// the age of the data behind the setpoints, the reader's backlog, what was read and
    /// thrown away, and the time guards' counts.
    pub fn mocap_summary(&self) -> String {
        let p = |v: &[f64], q: f64| percentile(v, q).unwrap_or(f64::NAN);
        let m = &self.mocap;
        format!(
            "mocap: age at setpoint p50 {:.1} ms p99 {:.1} ms max {:.1} ms; queue delay p99 \
             {:.0} µs ({} reads found a datagram older than a period); {} datagrams read: {} \
             superseded, {} duplicates, {} out of order, {} between ticks, {} flushed at \
             start; kernel drops {}; arrival stamps {}; setpoints withheld stale {}; loop \
             stalls {}; vision sent {} (too old {})",
            p(&self.mocap_age_ms, 50.0),
            p(&self.mocap_age_ms, 99.0),
            self.mocap_age_ms.iter().copied().fold(f64::NAN, f64::max),
            p(&self.queue_delay_us, 99.0),
            m.queue_delay_over_period,
            m.datagrams,
            m.superseded,
            m.duplicates,
            m.out_of_order,
            m.between_ticks,
            m.flushed,
            m.kernel_drops
                .map_or_else(|| "not counted".to_string(), |d| d.to_string()),
            match m.arrival_source {
                Some(ArrivalSource::Kernel) => "kernel",
                Some(ArrivalSource::ReadTime) => "read time (no kernel stamps)",
                None => "-",
            },
            self.setpoints_withheld_stale,
            self.loop_stalls,
            self.vision.sent,
            self.vision.too_old
        )
    }

    pub fn latency_p(&self, p: f64) -> Option<f64> {
        percentile(&self.latency_us, p)
    }
    pub fn compute_p(&self, p: f64) -> Option<f64> {
        percentile(&self.compute_us, p)
    }
}

/// Open the devices, fly the mission, land, disarm, close the log.
pub fn fly(cfg: &Config, opts: RunOptions) -> Result<RunReport, RunError> {
    let wall = Instant::now();
    let clock = opts.clock.clone();

    // The arm policy before any device: a model that does not match its spec is refused
    // before anything moves.
    let policy = crate::runtime::policy_goals::load(cfg)?;
    // …and a log directory that cannot take the log (full, read-only, not a directory).
    crate::log::check_room(&opts.log_dir, crate::log::ROOM_PROBE_BYTES)?;

    // Devices. The link first: nothing else matters without an autopilot.
    let mut lo = LinkOptions::from_config(&cfg.autopilot)?;
    lo.clock = clock.clone();
    let link = Arc::new(Link::open(lo)?);
    link.wait_for_autopilot(Duration::from_secs(5))
        .map_err(RunError::NoAutopilot)?;
    if let Err(e) = link.request_streams() {
        // Telemetry rates are a nicety; flying does not depend on them.
        eprintln!("warning: stream request: {e}");
    }
    let mut natnet = NatNetClient::connect(&cfg.mocap, opts.natnet.clone(), clock.clone())?;

    let stop_arm = Arc::new(AtomicBool::new(false));
    let arm_shared = Arc::new(Mutex::new(ArmShared::default()));
    let (arm_go, arm_go_rx) = mpsc::channel::<()>();
    let arm_thread = if opts.use_arm {
        let mut arm = Arm::open(&cfg.arm, None, None)?;
        arm.configure()?;
        arm.set_profile(cfg.arm.profile_velocity_rad_s, cfg.arm.profile_accel_rad_s2)?;
        arm.set_torque(true)?;
        Some(spawn_arm(
            arm,
            arm_shared.clone(),
            stop_arm.clone(),
            clock.clone(),
            arm_go_rx,
        )?)
    } else {
        None
    };

    // Log.
    let meta = LogMetadata::new(&opts.scenario, opts.mode, cfg, None)?;
    let log = FlightLog::create_in(
        &opts.log_dir,
        &meta,
        ClockEpoch::now(clock.as_ref()),
        &LogOptions {
            live: opts.live.clone(),
            ..LogOptions::default()
        },
    )?;
    if let Some(addr) = log.live_addr() {
        eprintln!("live: Foxglove WebSocket on ws://{addr}");
        if let Some(w) = opts.live.as_ref().and_then(|l| l.wait_for_client) {
            eprintln!(
                "live: waiting up to {:.0} s for a Foxglove client before the flight starts",
                w.as_secs_f64()
            );
            let _ = log.wait_for_live_client(w);
        }
    }
    let log_path = log.path().to_path_buf();
    let sender = log.sender();

    // Command thread.
    let (cmd_tx, cmd_rx) = mpsc::channel::<Cmd>();
    let (ev_tx, ev_rx) = mpsc::channel::<CmdOutcome>();
    let cmd_thread = spawn_commands(link.clone(), cmd_rx, ev_tx)?;

    // (Before the companion's clock starts: its guards time a missing source from `start`.)
    if !opts.start_delay.is_zero() {
        std::thread::sleep(opts.start_delay);
    }
    let controller = registry::build(&opts.controller, cfg)?;
    let start = clock.now();
    let mut companion = Companion::new(cfg, controller, start)?;
    let goals = policy.map(|p| Box::new(p) as Box<dyn crate::runtime::mission::ArmGoalSource>);
    let mut mission = Mission::new(opts.mission.clone(), cfg, goals);

    let mut report = RunReport {
        log_path,
        ..RunReport::default()
    };
    let result = control_loop(
        cfg,
        &opts,
        &link,
        &mut natnet,
        &arm_shared,
        &arm_go,
        &sender,
        &cmd_tx,
        &ev_rx,
        &mut companion,
        &mut mission,
        &mut report,
        wall,
    );

    // Shut down in order: commands, arm, log.
    drop(cmd_tx);
    stop_arm.store(true, Ordering::Release);
    let mut join = |h: JoinHandle<()>, what: &str| {
        if h.join().is_err() {
            report.errors.push(format!("{what} thread panicked"));
        }
    };
    join(cmd_thread, "command");
    if let Some(h) = arm_thread {
        join(h, "arm");
    }
    // Outcomes of commands still in flight when the loop ended (a disarm the heartbeat
    // confirmed before its ACK was waited out): logged, not lost with the loop.
    let end = clock.now();
    for (level, text, _, _) in ev_rx.try_iter() {
        if level >= Level::Error {
            report.errors.push(text.clone());
        }
        let _ = sender.event(Event {
            stamp: end,
            level,
            source: "command",
            message: text.into(),
        });
    }

    // The run's counters go into the log's closing record, so `osprey review` can score a
    // real flight with them.
    report.wall_s = wall.elapsed().as_secs_f64();
    let run: std::collections::BTreeMap<String, String> = [
        ("run.controller", opts.controller.clone()),
        ("run.ticks", report.ticks.to_string()),
        ("run.frames_rx", report.frames_rx.to_string()),
        ("run.frames_dropped", report.frames_dropped.to_string()),
        ("run.setpoints_tx", report.setpoints_tx.to_string()),
        (
            "run.failsafes",
            serde_json::to_string(&report.failsafes).unwrap_or_default(),
        ),
        ("run.wall_s", report.wall_s.to_string()),
        (
            "run.flying_from_s",
            report
                .flying_from_s
                .map(|x| x.to_string())
                .unwrap_or_default(),
        ),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect();
    let summary = log.finish_with(run)?;
    if let Some(l) = &summary.live {
        eprintln!("{}", live_report(l));
    }
    report.log = Some(summary);
    report.final_phase = Some(mission.phase());
    report.pilot_override = companion.pilot_override();
    result.map(|()| report)
}

#[allow(clippy::too_many_arguments)]
fn control_loop(
    cfg: &Config,
    opts: &RunOptions,
    link: &Link,
    natnet: &mut NatNetClient,
    arm_shared: &Mutex<ArmShared>,
    arm_go: &Sender<()>,
    log: &LogSender,
    cmd_tx: &Sender<Cmd>,
    ev_rx: &Receiver<CmdOutcome>,
    companion: &mut Companion,
    mission: &mut Mission,
    report: &mut RunReport,
    wall: Instant,
) -> Result<(), RunError> {
    let clock = opts.clock.as_ref();
    let profile = cfg.autopilot.profile;
    let control_period = Duration::from_secs_f64(1.0 / cfg.runtime.control_rate_hz.max(1.0));
    let stream_period_s = 1.0 / cfg.mocap.expected_rate_hz.max(1.0);
    let stale_s = cfg.guards.mocap_stale_ms * 1e-3;
    let heartbeat_timeout_s = cfg.guards.heartbeat_timeout_ms * 1e-3;
    // The watchdog: without a frame to tick on for two control periods, tick anyway so the
    // guards see the gap.
    let watchdog_window = control_period * 2;
    let mut pacer = TickPacer::new(cfg.runtime.control_rate_hz, cfg.mocap.expected_rate_hz);
    let mut vision = VisionForwarder::new(
        cfg.autopilot.vision_rate_hz,
        cfg.autopilot.vision_max_age_ms,
        profile == AutopilotProfile::Px4,
    );
    let counters_at_start = natnet.counters().clone();
    let mut untracked = 0u64;
    let mut newest_frame: Option<i32> = None;
    let mut land_sent = false;
    let mut land_refusals = 0u32;
    let mut disarm_accepted = false;
    let mut heartbeats_seen = 0u64;
    // The arm thread reads once on its own before the first tick.
    let mut arm_requested = u64::from(opts.use_arm);
    let mut heartbeat_last: Option<Stamp> = None;
    let mut holes_seen = 0u64;
    let mut quiet_limited = false;
    let mut link_events = link.event_cursor();
    let mut log_failed = false;
    let mut compute_kept = Decimator::default();
    let mut latency_kept = Decimator::default();
    let mut age_kept = Decimator::default();
    let mut queue_kept = Decimator::default();
    let mut engage_failed = false;
    let flag = |f: &mut Vec<String>, what: &str| {
        if !f.iter().any(|x| x == what) {
            f.push(what.to_string());
        }
    };
    let log_event = |level: Level, source: &'static str, message: String, now: Stamp| {
        let _ = log.event(Event {
            stamp: now,
            level,
            source,
            message: message.into(),
        });
    };

    // Whatever queued while the preflight and the devices came up is old news: read it
    // all and throw it away, so the first tick acts on a frame that arrives from now on.
    let flushed = natnet.flush()?;
    report.mocap.flushed = u64::from(flushed.datagrams);
    report.mocap.arrival_source = Some(natnet.arrival_source());
    if flushed.datagrams > 0 {
        log_event(
            Level::Info,
            "mocap",
            format!(
                "start: {} datagrams ({} frames) queued before the first tick, thrown away",
                flushed.datagrams, flushed.new_frames
            ),
            clock.now(),
        );
    }
    let mut last_tick = Instant::now();
    let mut watchdog = Watchdog::new(watchdog_window, last_tick);
    let mut queue_warned: Option<(Instant, u64)> = None;
    // The longest wait in the queue of any datagram read since the last tick, s.
    let mut backlog_s = 0.0f64;

    loop {
        if let Some(max) = opts.max_duration_s {
            if wall.elapsed().as_secs_f64() > max {
                report
                    .errors
                    .push(format!("run stopped at its {max} s limit"));
                break;
            }
        }
        // Everything queued is read; only the newest frame comes back (io::natnet::client).
        // The watchdog counts silence the loop heard, not its own stalls (runtime::pacer).
        let received = natnet.poll_newest(watchdog.wait(Instant::now()))?;
        if received.is_none() {
            watchdog.heard_nothing(Instant::now());
        }
        let drained = natnet.last_drain();
        report.mocap.datagrams += u64::from(drained.datagrams);
        report.mocap.superseded += u64::from(drained.superseded);
        report.mocap.duplicates += u64::from(drained.duplicates);
        report.mocap.out_of_order += u64::from(drained.out_of_order);
        if let Some(b) = drained.queued_bytes {
            report.mocap.queued_bytes_max = report.mocap.queued_bytes_max.max(b);
        }
        // The reader's backlog: the longest any datagram waited before this read (the
        // frame handed over is the newest and may have just arrived; the oldest says how
        // far behind the stream the loop was).
        backlog_s = backlog_s.max(drained.max_queue_delay_s);
        if drained.max_queue_delay_s > stream_period_s {
            report.mocap.queue_delay_over_period += 1;
            warn_queue_delay(
                drained.max_queue_delay_s,
                stream_period_s,
                report,
                &mut queue_warned,
                |m| log_event(Level::Warning, "mocap", m, clock.now()),
            );
        }
        if let Some(r) = &received {
            report.frames_rx += 1;
            if !pacer.admit(r.frame.frame_number) {
                // A frame between ticks: the estimator takes it, the loop does not tick.
                match vehicle_sample(natnet, r).0 {
                    Some(s) => {
                        companion.observe(&s);
                        if companion.mocap_last() == Some(s.stamp) {
                            newest_frame = Some(r.frame.frame_number);
                        }
                    }
                    None => untracked += 1,
                }
                report.mocap.between_ticks += 1;
                if let Some(tx) = &opts.on_tick {
                    let _ = tx.send((true, false));
                }
                continue;
            }
        } else if !watchdog.due(Instant::now()) {
            continue;
        }
        last_tick = Instant::now();
        watchdog.ticked(last_tick);
        // The latency starts when the datagram was read (before its decode).
        let wall_rx = received.as_ref().map_or_else(Instant::now, |r| r.rx_wall);
        if received.is_some() {
            report
                .rx_wall_s
                .push(wall_rx.saturating_duration_since(wall).as_secs_f64());
        }
        let now = clock.now();
        let mut sample = None;
        let mut target = None;
        let mut rx = None;
        let mut vision_in = None;
        let mut queue_delay_us = None;
        if let Some(r) = &received {
            let s = natnet.sample(r);
            let implausible = natnet.counters().latency_implausible;
            if implausible > report.mocap_latency_implausible {
                report.mocap_latency_implausible = implausible;
                log_event(
                    Level::Warning,
                    "mocap",
                    format!(
                        "frame {}: implausible system latency (Motive's clock stepped?); \
                         stamped with the last plausible one ({implausible} so far)",
                        s.frame_number
                    ),
                    now,
                );
            }
            let stamps_off = natnet.counters().arrival_implausible;
            if stamps_off > report.mocap_arrival_implausible {
                // The first, then every 1000th: a stepped wall clock, not a per-frame event.
                let was = report.mocap_arrival_implausible;
                if was == 0 || stamps_off / 1000 > was / 1000 {
                    log_event(
                        Level::Warning,
                        "mocap",
                        format!(
                            "kernel arrival stamps disagree with the wall clock (stepped?): \
                             frames stamped at their read instead ({stamps_off} so far)"
                        ),
                        now,
                    );
                }
                report.mocap_arrival_implausible = stamps_off;
            }
            rx = Some(s.rx);
            queue_delay_us = Some(backlog_s.max(r.queue_delay_s) * 1e6);
            let (est, vis) = vehicle_sample(natnet, r);
            sample = est;
            vision_in = vis;
            if sample.is_none() {
                untracked += 1;
            }
            // Without Motive's clock rate the arrival is the best stamp there is.
            let capture = s.capture.unwrap_or(s.arrival);
            if let Some(Ok(t)) = &s.target {
                target = Some(BodyPose {
                    stamp: capture,
                    pos_w_m: t.pos_w_m,
                    att_w_b: t.q_w_flu,
                    tracked: t.tracking_valid,
                });
            }
        }

        // The autopilot as its link sees it.
        // Heartbeats are timed on the run's clock (a new one seen = heard now) and on the
        // wall clock (the link's receipt instant), and the fresher counts. On the vehicle the
        // two are one clock. On a simulated clock running faster than the wall (lockstep), the
        // link's receive thread may be descheduled for a few simulated seconds: the wall age
        // stays small. Running slower, heartbeats (1 Hz simulated) come less than 1 Hz wall:
        // the simulated age stays small. A real loss grows both.
        let st = link.status();
        if st.heartbeats != heartbeats_seen {
            heartbeats_seen = st.heartbeats;
            heartbeat_last = Some(now);
        }
        let hb_wall = st.last_heartbeat.map(|at| {
            Stamp::from_secs_f64((now.as_secs_f64() - at.elapsed().as_secs_f64()).max(0.0))
        });
        let heartbeat_seen_at = heartbeat_last.max(hb_wall);
        // A hole in the autopilot's attitude stream, on its own clock (time_boot_ms): neither
        // clock here can tell a silent link from a receive thread that was descheduled.
        let stream_hole_s = (st.stream_holes != holes_seen).then_some(st.stream_hole_last_s);
        holes_seen = st.stream_holes;
        // PX4's COM_OF_LOSS_T, once the link has read it, bounds the link-quiet window.
        if !quiet_limited && let Some(loss) = link.offboard_loss_timeout_s() {
            quiet_limited = true;
            companion.limit_link_quiet_s(loss);
        }
        let kind = st.mode.map(|m| m.kind());
        let att = link
            .telemetry()
            .attitude
            .map(|a| crate::frames::world_flu_quat_from_ned_frd(&a.q_ned_frd));
        let ap_state = st.mode.map(|m| AutopilotState {
            att_w_flu: att.unwrap_or_else(nalgebra::UnitQuaternion::identity),
            custom_mode: m.custom_mode,
            base_mode: if st.armed { 0x80 } else { 0 },
            armed: st.armed,
            mode: mode_name(profile, m.kind()),
        });
        let in_mode = kind == Some(FlightMode::External)
            || (kind == Some(FlightMode::Land) && (land_sent || companion.landing()));

        // Mission.
        let est = companion.estimate_at(now);
        let arm = arm_shared
            .lock()
            .map(|a| a.state)
            .unwrap_or_else(|p| p.into_inner().state);
        let arm_sense = match (&est, &arm) {
            (Some(e), Some(a)) => Some(ArmSense {
                pitch_rad: crate::frames::EulerZxy::from_quaternion(&e.state.att_w_flu).pitch_rad,
                pitch_rate_rad_s: e.state.rate_b_rad_s.y,
                present_rad: a.present_rad,
                present_vel_rad_s: a.present_vel_rad_s,
            }),
            _ => None,
        };
        let mctx = MissionContext {
            pos_w_m: est.map(|e| e.state.pos_w_m),
            att_w_flu: est.map(|e| e.state.att_w_flu),
            target,
            engaged: kind == Some(FlightMode::External),
            armed: st.armed && !disarm_accepted,
            stop_requested: opts.stop.load(Ordering::Acquire),
            guard_landing: companion.landing(),
            arm: arm_sense,
            companion_descent: companion.companion_descent(),
            pos_age_s: est.map_or(f64::INFINITY, |e| e.age_s),
            autopilot_silent: heartbeat_seen_at
                .is_none_or(|h| now.secs_since(h) > heartbeat_timeout_s),
        };
        let m = mission.step(now, &mctx);
        for (level, text) in &m.events {
            log_event(*level, "mission", text.clone(), now);
        }
        if mission.engage_failed() && !engage_failed {
            engage_failed = true;
            flag(&mut report.failsafes, "engage_refused");
        }
        match m.action {
            MissionAction::EngageAndArm => send_cmd(cmd_tx, Cmd::EngageAndArm, report),
            MissionAction::Land => companion.request_land(),
            MissionAction::Disarm => send_cmd(cmd_tx, Cmd::Disarm, report),
            MissionAction::None => {}
        }
        // Stop commanding once Done (disarmed or never armed).
        if m.phase == Phase::Done {
            break;
        }

        let inputs = TickInputs {
            mocap: sample,
            target,
            autopilot: AutopilotInput {
                heartbeat_last: heartbeat_seen_at,
                stream_hole_s,
                state: ap_state,
                in_companion_mode: in_mode,
            },
            arm,
            mission: MissionInput {
                reference: m.reference,
                arm_goal_rad: m.arm_goal_rad,
                engaged: m.engaged,
                payload_held: m.payload_held,
            },
            policy: m.policy.as_ref().map(|p| p.outcome),
            policy_obs: m.policy.as_ref().and_then(|p| p.obs),
        };
        backlog_s = 0.0;
        let mut out = companion.tick(now, &inputs);
        if let (Some(s), Some(r)) = (&sample, &received) {
            if companion.mocap_last() == Some(s.stamp) {
                newest_frame = Some(r.frame.frame_number);
            }
        }
        out.record.timing.frame = newest_frame;
        if let Some(run) = &m.policy {
            report.policy_ticks += 1;
            if run.fallback.is_some() {
                report.policy_fallbacks += 1;
            }
        }
        // The policy guard latched: the mission stops asking the policy.
        if m.policy.is_some() && companion.policy_latched() {
            mission.bench_goal_source();
        }
        let ready = clock.now();
        report.ticks += 1;
        let t0 = rx.unwrap_or(now);
        let compute_us = if opts.wall_latency {
            wall_rx.elapsed().as_secs_f64() * 1e6
        } else {
            ready.secs_since(t0) * 1e6
        };
        compute_kept.push(&mut report.compute_us, compute_us, opts.keep_trace);

        out.record.timing.queue_delay_us = queue_delay_us;
        if let Some(q) = queue_delay_us {
            queue_kept.push(&mut report.queue_delay_us, q, opts.keep_trace);
        }
        // The last look before the command goes out: a host that stalled between the tick
        // and here (CPU starved, a page fault) may hold data the guard saw as fresh and is
        // now stale. Such a setpoint is withheld; the next tick's guard answers for the gap.
        // One instant for the check and for the age recorded: the setpoint is written now.
        let t_send = clock.now();
        let data_age_s = companion.mocap_last().map(|c| t_send.secs_since(c));
        let withhold = matches!(out.command, FlightCommand::Attitude(_))
            && data_age_s.is_some_and(|a| a > stale_s)
            && !companion.mocap_guard_fired();
        if withhold {
            report.setpoints_withheld_stale += 1;
            out.record.setpoint = None;
            let age_ms = data_age_s.unwrap_or(0.0) * 1e3;
            log_event(
                Level::Warning,
                "mocap",
                format!(
                    "setpoint withheld: its mocap was {age_ms:.0} ms old when it was ready to \
                     go (the host stalled after the tick)"
                ),
                now,
            );
        }
        match out.command {
            FlightCommand::Attitude(_) if withhold => {}
            FlightCommand::Attitude(c) => {
                let sp = AttitudeSetpoint {
                    q_w_flu: c.att_w_flu,
                    thrust_norm: c.thrust_norm,
                };
                match link.send_attitude_target(&sp) {
                    Ok(()) => {
                        report.setpoints_tx += 1;
                        let sent = clock.now();
                        if let Some(age) = data_age_s {
                            let ms = age * 1e3;
                            age_kept.push(&mut report.mocap_age_ms, ms, opts.keep_trace);
                            out.record.timing.mocap_age_ms = Some(ms);
                        }
                        if let Some(rx) = rx {
                            let us = if opts.wall_latency {
                                wall_rx.elapsed().as_secs_f64() * 1e6
                            } else {
                                sent.secs_since(rx) * 1e6
                            };
                            latency_kept.push(&mut report.latency_us, us, opts.keep_trace);
                            out.record.timing.mocap_to_setpoint_us = Some(us);
                        }
                        if let Some(s) = out.record.setpoint.as_mut() {
                            s.sent = sent;
                        }
                    }
                    Err(e) => {
                        out.record.setpoint = None;
                        report.errors.push(format!("setpoint: {e}"));
                    }
                }
            }
            FlightCommand::Land => {
                if !land_sent {
                    land_sent = true;
                    report.land_commanded = true;
                    send_cmd(cmd_tx, Cmd::Land, report);
                }
            }
            FlightCommand::Idle => {}
        }
        // Vision to the autopilot's EKF: decimated, never stale (runtime::vision).
        if let Some(v) = &vision_in {
            if let Some(pose) = vision.offer(clock.now(), v) {
                if let Err(e) = link.send_vision(&pose) {
                    report.errors.push(format!("vision: {e}"));
                }
            }
        }
        if let Ok(mut a) = arm_shared.lock() {
            if out.arm_goal_rad.is_some() {
                a.goal = out.arm_goal_rad;
            }
        }
        if let Some(g) = out.arm_goal_rad.filter(|_| opts.keep_trace) {
            report.arm_goals_sent.push(g);
        }
        // One bus cycle per tick (goal write, state read), on the arm's own thread.
        if opts.use_arm && arm_go.send(()).is_ok() {
            arm_requested += 1;
        }
        // Let this tick's bus cycle finish before waiting for the next frame (outside the
        // frame → setpoint path; on the vehicle it is long done by then).
        let waited = Instant::now();
        while opts.use_arm && waited.elapsed() < opts.arm_cycle_wait {
            let done = arm_shared
                .lock()
                .map(|a| a.cycles >= arm_requested)
                .unwrap_or(true);
            if done {
                break;
            }
            std::thread::sleep(Duration::from_micros(50));
        }

        out.record.timing.compute_us = compute_us;
        // The disk filled or went away in flight: say so everywhere that may still work, and
        // fly on (the flight matters more than its log).
        if log.writer_failed() && !log_failed {
            log_failed = true;
            flag(&mut report.failsafes, "log_write_failed");
            let why = "flight log: a write failed (disk full or gone); the log is incomplete, \
                       flying on";
            eprintln!("error: {why}");
            report.errors.push(why.to_string());
            log_event(Level::Error, "log", why.to_string(), now);
        }
        let _ = log.tick(&out.record);
        for e in out.events.drain(..) {
            let _ = log.event(e);
        }
        for e in &out.guard_events {
            if let Some(n) = failsafe_name(e) {
                flag(&mut report.failsafes, n);
            }
        }
        if companion.pilot_override() {
            flag(&mut report.failsafes, "pilot_takeover");
        }
        let sent_thrust = out.record.setpoint.map(|s| s.thrust_norm);
        if opts.keep_trace {
            report.trace.push(TraceRow {
                t_s: now.as_secs_f64(),
                est_pos_w_m: out.record.estimate.pos_w_m.into(),
                ref_pos_w_m: m.reference.pos_w_m.into(),
                mass_est_kg: companion.controller().mass_estimate_kg(),
                thrust_norm: sent_thrust,
                flying: m.phase == Phase::Flying,
                att_sp_w_flu: out.record.setpoint.map(|s| s.att_w_flu),
            });
        }
        if report.flying_from_s.is_none() && m.phase == Phase::Flying {
            report.flying_from_s = mission.elapsed_s(now).map(|e| now.as_secs_f64() - e);
        }
        if let Some(tx) = &opts.on_tick {
            // "Had a frame": a NatNet frame was received, tracked or not (an occluded
            // vehicle's frames still pace the lockstep world).
            let _ = tx.send((received.is_some(), sent_thrust.is_some()));
        }
        for (level, text, cmd, ok) in ev_rx.try_iter() {
            if level >= Level::Error {
                report.errors.push(text.clone());
            }
            log_event(level, "command", text, now);
            // LAND denied or unanswered: ask again, then land without the autopilot's help
            // rather than go quiet (silence would leave the vehicle to the autopilot's
            // setpoint-loss failsafe, whatever that is configured to do).
            if cmd == Cmd::Disarm && ok {
                // The autopilot ACKed the disarm: disarmed, even if no heartbeat says so.
                disarm_accepted = true;
            }
            // (Unless the heartbeat already shows the autopilot landing: its own failsafe
            // may have got there first while our request went unanswered.)
            if cmd == Cmd::Land
                && !ok
                && !companion.companion_descent()
                && link.status().mode.map(|m| m.kind()) != Some(FlightMode::Land)
            {
                land_refusals += 1;
                if land_refusals < LAND_ATTEMPTS {
                    log_event(
                        Level::Warning,
                        "guard.land",
                        format!("LAND refused ({land_refusals} of {LAND_ATTEMPTS}): retrying"),
                        now,
                    );
                    send_cmd(cmd_tx, Cmd::Land, report);
                } else {
                    companion.land_refused();
                    flag(&mut report.failsafes, "land_refused");
                    log_event(
                        Level::Error,
                        "guard.land",
                        format!(
                            "LAND refused {land_refusals} times: the companion flies the \
                             descent (level, ≤ {:.2} m/s) and disarms on the ground",
                            cfg.guards.stale_descent_m_s
                        ),
                        now,
                    );
                }
            }
        }
        for e in link.events_since(link_events) {
            link_events = e.seq + 1;
            log_event(e.event.log_level(), "autopilot", e.event.to_string(), now);
        }
        // The pilot has the vehicle: stop commanding and end once it is disarmed.
        if companion.pilot_override() && !st.armed {
            break;
        }
    }
    // Frames never seen (gaps in Motive's numbering: the network or Motive lost them) and
    // frames without a tracked vehicle. Superseded and duplicate frames were seen: not lost.
    let c = natnet.counters();
    report.frames_dropped = untracked + (c.frames_dropped - counters_at_start.frames_dropped);
    report.mocap.kernel_drops = natnet.kernel_drops();
    report.vision = vision.counts();
    report.loop_stalls = companion.loop_stalls();
    report.stop = mission.stop_outcome().cloned();
    Ok(())
}

/// The vehicle in a received frame: for the estimator (tracked poses only, stamped at
/// mid-exposure) and for the EKF (tracked or not, with Motive's marker error).
fn vehicle_sample(
    natnet: &NatNetClient,
    r: &Received,
) -> (Option<EstSample>, Option<VisionSample>) {
    let s = natnet.sample(r);
    // Without Motive's clock rate the arrival is the best stamp there is.
    let capture = s.capture.unwrap_or(s.arrival);
    match &s.vehicle {
        Ok(p) => (
            p.tracking_valid.then_some(EstSample {
                stamp: capture,
                pos_w_m: p.pos_w_m,
                att_w_flu: p.q_w_flu,
            }),
            Some(VisionSample {
                capture,
                pos_w_m: p.pos_w_m,
                q_w_flu: p.q_w_flu,
                tracking_valid: p.tracking_valid,
                mean_error_m: p.mean_error_m,
            }),
        ),
        Err(_) => (None, None),
    }
}

/// Datagrams that queued for longer than one mocap period: the first such read is a warning
/// event at once, later ones at most one event a second (with the count since the last), so a
/// backlog is visible in the log without filling it.
fn warn_queue_delay(
    waited_s: f64,
    period_s: f64,
    report: &RunReport,
    warned: &mut Option<(Instant, u64)>,
    mut event: impl FnMut(String),
) {
    let n = report.mocap.queue_delay_over_period;
    let due = warned.is_none_or(|(at, _)| at.elapsed() >= Duration::from_secs(1));
    if due {
        let since = warned.map_or(n, |(_, seen)| n - seen);
        event(format!(
            "datagrams queued {:.1} ms before they were read (more than one {:.1} ms period; \
             {since} such read(s) since the last warning, {n} in all): the companion is \
             falling behind the stream",
            waited_s * 1e3,
            period_s * 1e3
        ));
        *warned = Some((Instant::now(), n));
    }
}

fn send_cmd(tx: &Sender<Cmd>, c: Cmd, report: &mut RunReport) {
    if tx.send(c).is_err() {
        report
            .errors
            .push(format!("command thread gone; {c:?} not sent"));
    }
}

fn spawn_commands(
    link: Arc<Link>,
    rx: Receiver<Cmd>,
    ev: Sender<CmdOutcome>,
) -> Result<JoinHandle<()>, RunError> {
    std::thread::Builder::new()
        .name("osprey-commands".into())
        .spawn(move || {
            for c in rx {
                let r = match c {
                    // The mission asks only after streaming setpoints for a while (PX4
                    // refuses OFFBOARD without the stream).
                    Cmd::EngageAndArm => link.engage().and_then(|()| link.arm()),
                    Cmd::Land => link.set_mode(FlightMode::Land),
                    Cmd::Disarm => link.disarm(),
                };
                // Accepted = ACKed ACCEPTED, whether or not a heartbeat has confirmed it yet
                // (a link whose heartbeats stopped still carries ACKs).
                let msg = match &r {
                    Ok(()) => (Level::Info, format!("{c:?}: done"), c, true),
                    Err(e @ crate::io::mavlink::LinkError::NotConfirmed { .. }) => (
                        Level::Error,
                        format!("{c:?}: accepted, not confirmed: {e}"),
                        c,
                        true,
                    ),
                    Err(e) => (Level::Error, format!("{c:?}: {e}"), c, false),
                };
                if ev.send(msg).is_err() {
                    break;
                }
            }
        })
        .map_err(|e| RunError::Thread(format!("command thread: {e}")))
}

fn spawn_arm(
    mut arm: Arm,
    shared: Arc<Mutex<ArmShared>>,
    stop: Arc<AtomicBool>,
    clock: Arc<dyn Clock>,
    go: Receiver<()>,
) -> Result<JoinHandle<()>, RunError> {
    std::thread::Builder::new()
        .name("osprey-arm".into())
        .spawn(move || {
            let mut last_goal = None;
            let mut first = true;
            while !stop.load(Ordering::Acquire) {
                // A cycle per control tick; without ticks (a stalled loop) still one every
                // 50 ms so the servo guard keeps its picture.
                let mut cycles_now = 0u64;
                if first {
                    first = false;
                    cycles_now = 1;
                } else {
                    match go.recv_timeout(Duration::from_millis(50)) {
                        Ok(()) => {
                            cycles_now = 1;
                            while go.try_recv().is_ok() {
                                cycles_now += 1;
                            }
                        }
                        Err(mpsc::RecvTimeoutError::Timeout) => {}
                        Err(mpsc::RecvTimeoutError::Disconnected) => break,
                    }
                }
                let goal = shared.lock().map(|a| a.goal).unwrap_or(None);
                if goal != last_goal {
                    if let Some(g) = goal {
                        if arm.write_goals(g).is_ok() {
                            last_goal = goal;
                        }
                    }
                }
                let now = clock.now();
                let state = match arm.read_state() {
                    Ok(s) => {
                        let mut servo = ServoSample::healthy(now);
                        for (i, j) in s.joints.iter().enumerate() {
                            if let Some(h) = servo.hardware_errors.get_mut(i) {
                                *h = j.hardware_errors;
                            }
                        }
                        Some(ArmInput {
                            present_rad: s.angles_rad(),
                            present_vel_rad_s: [s.joints[0].vel_rad_s, s.joints[1].vel_rad_s],
                            servo,
                        })
                    }
                    Err(_) => shared.lock().ok().and_then(|a| a.state).map(|mut a| {
                        a.servo.stamp = now;
                        a.servo.read_ok = false;
                        a
                    }),
                };
                if let Ok(mut a) = shared.lock() {
                    a.state = state;
                    a.cycles += cycles_now;
                }
            }
            // Torque stays on: the servos hold their last goal (`osprey arm` turns it off).
            drop(arm);
        })
        .map_err(|e| RunError::Thread(format!("arm thread: {e}")))
}

/// The end-of-flight line of `--live`.
pub fn live_report(l: &crate::log::live::LiveSummary) -> String {
    let waited = match l.waited_for_client {
        Some(true) => ", a client subscribed before the start",
        Some(false) => ", no client subscribed before the start (flew anyway)",
        None => "",
    };
    format!(
        "live: {} messages published on ws://{}, {} dropped by Osprey's queue (server fell \
         behind), {} client(s) at most, {} subscriptions{waited}",
        l.published, l.addr, l.dropped, l.clients_peak, l.subscriptions
    )
}

//! The companion's shell: devices, threads, the control loop. `osprey fly` runs it against
//! the vehicle; the wire-mode SITL runs the same function against the emulators, with only
//! the addresses in the config changed.
//!
//! ```text
//!  NatNet sockets ─▶ control thread (control.rs): drain → newest frame → pacer (mocap.rs)
//!  (both, drained      → supervisor (whether, and how the flight ends) → mission.step (what)
//!   every tick)        → Companion::tick (the law and the guards) ──▶ Link (SET_ATTITUDE_TARGET,
//!                      (watchdog: a tick after two control periods     vision pose; its own rx/
//!                       without a frame to tick on)                     heartbeat threads)
//!                        ├─▶ log sender ──▶ writer thread (MCAP)
//!                        ├─▶ arm thread (threads.rs: Dynamixel, blocking, one cycle a tick)
//!                        └─▶ command thread (threads.rs: the supervisor's engage+arm, LAND,
//!                            disarm — exchanges that wait for ACKs; answers go back to it)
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
//! **Never on old data**: see `mocap.rs`.
//!
//! Timing, per tick, on `/timing` and in the [`RunReport`]: compute time (read → outputs
//! ready), latency (NatNet datagram read → SET_ATTITUDE_TARGET written), mocap age
//! (mid-exposure of the newest vehicle frame → setpoint written) and queue delay (kernel
//! arrival → read).

mod control;
mod mocap;
mod threads;

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::config::Config;
use crate::control::registry;
use crate::io::dynamixel::arm::Arm;
use crate::io::mavlink::modes::external_mode_name;
use crate::io::mavlink::{FlightMode, Link, LinkOptions};
use crate::io::natnet::{ArrivalSource, ClientOptions, NatNetClient};
use crate::log::{ClockEpoch, Event, FlightLog, Level, LogMetadata, LogOptions, LogSummary};
use crate::runtime::mission::{Mission, MissionFile, Phase, StopOutcome};
use crate::runtime::supervisor::{Command, Supervisor};
use crate::runtime::tick::Companion;
use crate::runtime::vision::VisionCounts;
use crate::time::Clock;
use threads::{ArmShared, CmdOutcome};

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

/// LAND requests the autopilot may refuse before the companion flies the descent itself.
pub use crate::runtime::supervisor::LAND_ATTEMPTS;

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
        Some(threads::spawn_arm(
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
    let (cmd_tx, cmd_rx) = mpsc::channel::<Command>();
    let (ev_tx, ev_rx) = mpsc::channel::<CmdOutcome>();
    let cmd_thread = threads::spawn_commands(link.clone(), cmd_rx, ev_tx)?;

    // (Before the companion's clock starts: its guards time a missing source from `start`.)
    if !opts.start_delay.is_zero() {
        std::thread::sleep(opts.start_delay);
    }
    let controller = registry::build(&opts.controller, cfg)?;
    let start = clock.now();
    let mut companion = Companion::new(cfg, controller, start)?;
    let goals = policy.map(|p| Box::new(p) as Box<dyn crate::runtime::mission::ArmGoalSource>);
    let mut mission = Mission::new(opts.mission.clone(), cfg, goals);
    let mut supervisor = Supervisor::new(cfg);

    let mut report = RunReport {
        log_path,
        ..RunReport::default()
    };
    let result = control::control_loop(&mut control::Shell {
        cfg,
        opts: &opts,
        link: &link,
        natnet: &mut natnet,
        arm_shared: &arm_shared,
        arm_go: &arm_go,
        log: &sender,
        cmd_tx: &cmd_tx,
        ev_rx: &ev_rx,
        companion: &mut companion,
        mission: &mut mission,
        supervisor: &mut supervisor,
        report: &mut report,
        wall,
    });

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
    report.final_phase = Some(supervisor.phase());
    report.pilot_override = companion.pilot_override();
    result.map(|()| report)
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

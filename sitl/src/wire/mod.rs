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

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use nalgebra::Vector3;
use osprey::config::{AutopilotProfile, Config};
use osprey::log::sitl as sitl_log;
use osprey::runtime::mission::{
    ArmTask, LegSpec, MissionFile, PreflightSpec, TakeoffSpec, TaskKind,
};
use osprey::runtime::run::{RunError, RunOptions, RunReport, fly};
use osprey::scorecard::{self, FlightCounts, FlightSetup, Mode, ScoreTick, Scorecard, TruthSample};
use osprey::time::{Clock as _, SimClock, Stamp};

use crate::fast::scenario::FigureSpec;
use crate::fast::{GainSet, Scenario, companion_config};
use crate::fc::Personality;
use crate::world::faults::FaultSchedule;
use crate::world::{Pacing, SimWorld, WorldConfig, WorldError};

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
struct AutopilotLogTemp(Option<PathBuf>);

impl Drop for AutopilotLogTemp {
    fn drop(&mut self) {
        if let Some(p) = self.0.take() {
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

/// The scenario as a mission starting at `start` (the vehicle on the ground).
pub fn mission_for(scenario: &Scenario, start: &Vector3<f64>) -> MissionFile {
    let up = scenario.takeoff.duration_s;
    // The figure, then a hover at rest until the scenario's end (`Scenario::end_hold_s`).
    let figure_s = scenario.figure_s().max(0.1);
    let leg = match &scenario.figure {
        FigureSpec::Hover => LegSpec::Hover {
            duration_s: figure_s,
        },
        FigureSpec::Lemniscate {
            half_x_m,
            half_y_m,
            period_s,
            ramp_s,
        } => LegSpec::Lemniscate {
            half_x_m: *half_x_m,
            half_y_m: *half_y_m,
            period_s: *period_s,
            ramp_s: *ramp_s,
            duration_s: figure_s,
        },
        FigureSpec::Minsnap { segment_s, .. } => LegSpec::Minsnap {
            waypoints: scenario
                .waypoints()
                .iter()
                .map(|w| [w.x, w.y, w.z])
                .collect(),
            segment_s: segment_s.clone(),
        },
    };
    // Then hover at rest (at least `end_hold_s`; a minimum-snap figure that ends before
    // the scenario does holds until its end) before the mission lands.
    let leg_s = match &leg {
        LegSpec::Hover { duration_s } | LegSpec::Lemniscate { duration_s, .. } => *duration_s,
        LegSpec::Minsnap { segment_s, .. } => segment_s.iter().sum(),
    };
    let hold_s = scenario.end_hold_s.max(scenario.duration_s - up - leg_s);
    let mut trajectory = vec![leg];
    if hold_s > 1e-9 {
        trajectory.push(LegSpec::Hover { duration_s: hold_s });
    }
    let n = (scenario.duration_s * 20.0).ceil() as usize;
    let arm = (0..=n)
        .map(|i| {
            let t = i as f64 / 20.0;
            ArmTask {
                t_s: t,
                task: TaskKind::Joints,
                goal_rad: Some(scenario.arm.reference(t).0),
                offset_m: [0.0; 3],
            }
        })
        .collect::<Vec<_>>();
    // The scenario's payload events as the mission's pick and drop (they keep the arm's
    // pose; the companion's log then shows the payload in its 3-D scene while it is held).
    let mut arm = arm;
    for ev in &scenario.payload {
        arm.push(ArmTask {
            t_s: ev.t_s,
            task: match ev.action {
                crate::fast::scenario::PayloadAction::Pick => TaskKind::Pick,
                crate::fast::scenario::PayloadAction::Drop => TaskKind::Drop,
            },
            goal_rad: None,
            offset_m: [0.0; 3],
        });
    }
    arm.sort_by(|a, b| a.t_s.total_cmp(&b.t_s));
    MissionFile {
        name: scenario.name.clone(),
        description: scenario.description.clone(),
        preflight: PreflightSpec::default(),
        takeoff: TakeoffSpec {
            height_m: scenario.takeoff.height_m - start.z,
            duration_s: up,
            yaw_rad: 0.0,
        },
        trajectory,
        arm,
    }
}

/// Fly `scenario` in wire mode.
pub fn run(
    scenario: &Scenario,
    base: &Config,
    opts: &WireOptions,
) -> Result<WireFlight, WireError> {
    let wall = Instant::now();
    let mut scenario = scenario.clone();
    if let Some(r) = opts.mocap_rate_hz {
        if !(r.is_finite() && r > 0.0 && r <= 1000.0) {
            return Err(WireError::Other(format!(
                "mocap rate {r} Hz: not in (0, 1000] Hz"
            )));
        }
        scenario.mocap.rate_hz = r;
    }
    let scenario = &scenario;
    let realtime = opts.pacing == Pacing::Realtime;
    if !realtime && (opts.starve.is_some() || !opts.start_delay.is_zero()) {
        return Err(WireError::Other(
            "a starved companion and a start-up backlog are real-time faults: use --realtime"
                .into(),
        ));
    }
    let mut cfg = companion_config(scenario, base, opts.gains)?;
    let personality = opts.personality.unwrap_or(match cfg.autopilot.profile {
        AutopilotProfile::Px4 => Personality::Px4,
        AutopilotProfile::Ardupilot => Personality::Ardupilot,
    });
    let personality = match &opts.firmware {
        Some(crate::firmware::FirmwareSpec::Px4Sitl(_)) => Personality::Px4,
        Some(crate::firmware::FirmwareSpec::ArdupilotSitl(_)) => Personality::Ardupilot,
        None => personality,
    };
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
    // The emulated autopilot writes its own log, as the firmware does: into the temporary
    // directory (the log directory is the companion's to create, or to refuse), moved beside
    // the companion's log (same name, `.ulg` or `.bin`) once the flight is over, removed if
    // it is not.
    let ap_ext = match personality {
        Personality::Px4 => "ulg",
        Personality::Ardupilot => "bin",
    };
    let mut ap_log_tmp = AutopilotLogTemp(opts.firmware.is_none().then(|| {
        std::env::temp_dir().join(format!(
            "osprey-autopilot-{}-{}.{ap_ext}",
            std::process::id(),
            osprey::log::writer::unix_now_ns()
        ))
    }));
    wc.autopilot_log_path = ap_log_tmp.0.clone();
    let clock = SimClock::new();
    clock.set(Stamp::ZERO);
    // In real time the world moves the clock as each frame goes out; in lockstep the
    // stepper below moves it before each step.
    if realtime {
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
    let mut world = SimWorld::spawn(wc)?;
    let ep = world.endpoints().clone();
    // Only the addresses change, and the profile follows the firmware flown.
    cfg.autopilot.profile = match personality {
        Personality::Px4 => AutopilotProfile::Px4,
        Personality::Ardupilot => AutopilotProfile::Ardupilot,
    };
    cfg.autopilot.connection = ep.mavlink.clone();
    cfg.autopilot.gcs = None;
    cfg.mocap = osprey::config::MocapConfig {
        expected_rate_hz: scenario.mocap.rate_hz,
        ..ep.mocap.clone()
    };
    cfg.arm.port = ep.servo_port.display().to_string();
    // The pty shares a loaded machine with the world's threads: a generous exchange bound
    // (a real U2D2 answers within 1 ms; `arm.timeout_ms` = 20 ms on the vehicle).
    cfg.arm.timeout_ms = cfg.arm.timeout_ms.max(250);

    let start = world.truth().state.pos_w_m;
    let mut mission = mission_for(scenario, &start);
    if let Some(tasks) = &opts.arm_tasks {
        mission.arm = tasks.clone();
    }
    let stop = opts.stop.clone();
    let (tick_tx, tick_rx) = mpsc::channel::<(bool, bool)>();
    let done = Arc::new(AtomicBool::new(false));
    let companion = {
        let cfg = cfg.clone();
        let run_opts = RunOptions {
            mission,
            scenario: scenario.name.clone(),
            mode: "wire",
            log_dir: opts.log_dir.clone(),
            clock: Arc::new(clock.clone()),
            stop: stop.clone(),
            use_arm: true,
            // A safety net well past the mission (real time runs it at wall speed).
            max_duration_s: Some(600.0f64.max(2.0 * scenario.duration_s + 120.0)),
            // Lockstep: the world is frozen while a frame waits to be read, so the wait is
            // no simulated time (and the estimator's stamps stay deterministic).
            natnet: osprey::io::natnet::ClientOptions {
                queue_delay_ages: realtime,
                ..Default::default()
            },
            controller: opts.controller.clone(),
            wall_latency: true,
            on_tick: Some(tick_tx),
            // Lockstep on a loaded machine: the world waits for the companion, and the
            // companion for its servo cycle, so simulated time never outruns the bus. In
            // real time the flight value, as `osprey fly` runs: waiting up to the answer
            // bound there held the control loop while a slow pty cycle finished (its kernel
            // workers run at normal priority), and frames queued behind it — the 120 Hz
            // loop's period error reached 100+ ms on a loaded machine (BENCHMARKS.md).
            arm_cycle_wait: match opts.pacing {
                Pacing::Lockstep => opts.answer_bound,
                Pacing::Realtime => osprey::runtime::run::ARM_CYCLE_WAIT,
            },
            keep_trace: opts.keep_trace,
            start_delay: opts.start_delay,
            live: opts.live.clone(),
        };
        let done = done.clone();
        let starve = opts.starve;
        std::thread::Builder::new()
            .name("osprey-companion".into())
            .spawn(move || {
                // Before fly(): every thread the companion starts inherits the limit.
                let guard = match starve.map(crate::starve::starve_current_thread) {
                    Some(Err(e)) => {
                        done.store(true, Ordering::Release);
                        return Err(WireError::Other(format!("starving the companion: {e}")));
                    }
                    Some(Ok(g)) => Some(g),
                    None => None,
                };
                let r = fly(&cfg, run_opts).map_err(WireError::from);
                drop(guard);
                done.store(true, Ordering::Release);
                r
            })
            .map_err(|e| WireError::Other(format!("companion thread: {e}")))?
    };

    // Lockstep: wait for the companion's control loop (it ticks on its watchdog before any
    // frame), so the clock does not move while it connects. Real time: stream as soon as
    // its NatNet client has connected, as Motive would, whatever the companion does next.
    let ready = if realtime {
        wait_connected(&world, &done, Duration::from_secs(60))
    } else {
        wait_tick(&tick_rx, &done, Duration::from_secs(60), false)
    };
    let rate = scenario.mocap.rate_hz;
    let latency = scenario.mocap.latency_s;
    let mut truth = Vec::new();
    // Land at the scenario's end at the latest (the mission lands itself when its legs end);
    // give up two minutes of simulated time later.
    let limit_s = scenario.duration_s + 120.0;
    // Consecutive frames not sent (a fault schedule's dropouts and losses).
    let mut unsent = 0u64;
    let mut frames_sent = 0u64;
    let pace_gaps = !opts.faults.is_empty();
    if ready {
        loop {
            if done.load(Ordering::Acquire) {
                break;
            }
            let k = world.stats().frames;
            let t_pub = k as f64 / rate + latency;
            if t_pub > limit_s {
                stop.store(true, Ordering::Release);
                break;
            }
            if !realtime {
                clock.set(Stamp::from_secs_f64(t_pub));
            }
            let frame = world.step_mocap_period()?;
            let tr = world.truth();
            if !opts.keep_trace {
                truth.clear();
            }
            truth.push(TruthRow {
                t_s: frame.t_s,
                pos_w_m: tr.state.pos_w_m,
                att_w_flu: tr.state.att_bw,
                end_effector_w_m: tr.end_effector_w_m,
                total_mass_kg: tr.total_mass_kg,
                crashed: tr.crashed,
                frame_sent: frame.sent,
                late_s: frame.late_s,
                frame: frame.number,
            });
            if tr.crashed {
                stop.store(true, Ordering::Release);
                break;
            }
            // A dead link: the autopilot will not hear the answer.
            let silent = world.fault_state().link_silent;
            unsent = if frame.sent { 0 } else { unsent + 1 };
            frames_sent += u64::from(frame.sent);
            if opts.pacing == Pacing::Lockstep && frame.sent {
                if wait_tick(&tick_rx, &done, opts.answer_bound, true) && !silent {
                    world.wait_for_answer(opts.answer_bound);
                }
            } else if opts.pacing == Pacing::Lockstep && pace_gaps && unsent % 2 == 0 {
                // A gap in the stream: the companion's watchdog ticks every two periods
                // (wall time) without frames. Wait for one such tick per two periods so the
                // simulated clock does not race ahead of the guards watching the gap.
                while tick_rx.try_recv().is_ok() {}
                let bound = opts.answer_bound.min(Duration::from_millis(500));
                if wait_any_tick(&tick_rx, &done, bound) == Some(true) && !silent {
                    world.wait_for_answer(opts.answer_bound);
                }
            } else {
                // Realtime, or a frame the scenario lost: nothing to wait for.
                while tick_rx.try_recv().is_ok() {}
            }
        }
    } else {
        stop.store(true, Ordering::Release);
    }
    // The world has stopped (the mission's end, its time limit, a crash): the companion may
    // still be finishing — waiting out a bounded landing or disarm. Its clock is the world's;
    // frozen, those bounds would never pass. Let it run on at the wall clock's pace.
    if !realtime {
        let wall = std::time::Instant::now();
        let t0 = clock.now();
        while !companion.is_finished() {
            std::thread::sleep(Duration::from_millis(5));
            clock.set(Stamp::from_secs_f64(
                t0.as_secs_f64() + wall.elapsed().as_secs_f64(),
            ));
        }
    }
    let report = match companion.join() {
        Ok(r) => r?,
        Err(_) => return Err(WireError::Other("the companion thread panicked".into())),
    };
    let stats = world.stats().clone();
    let autopilot_failsafes = world.failsafes().into_iter().map(|f| f.reason).collect();
    let autopilot_ekf_origin = world.flight_controller().and_then(|fc| fc.ekf_origin());
    // The arm's desired end effector in the body frame, by the plant's own kinematics (as
    // the fast SITL's scorecard computes it).
    let t0 = report.flying_from_s.unwrap_or(0.0);
    let ee_b: Vec<Vector3<f64>> = report
        .trace
        .iter()
        .map(|r| {
            let eta = nalgebra::Vector2::from(scenario.arm.reference(r.t_s - t0).0);
            world
                .with_plant(|p| p.model().end_effector_b(&eta))
                .unwrap_or_else(Vector3::zeros)
        })
        .collect();
    let (touchdown, touchdowns) = world
        .with_plant(|p| (p.hardest_touchdown(), p.touchdown_count()))
        .unwrap_or((None, 0));
    drop(world);
    let autopilot_log = ap_log_tmp.0.take().and_then(|tmp| {
        let to = report.log_path.with_extension(ap_ext);
        let moved = std::fs::rename(&tmp, &to)
            .or_else(|_| std::fs::copy(&tmp, &to).map(drop))
            .is_ok();
        let _ = std::fs::remove_file(&tmp);
        moved.then_some(to)
    });
    let setup = score_setup(scenario, opts, personality);
    let counts = score_counts(&report, wall.elapsed().as_secs_f64());
    let (ticks, truth_samples) = score_inputs(&report, &truth, &ee_b);
    let card = scorecard::score_flight(&setup, &counts, &ticks, &truth_samples);
    // The simulator's side of the flight (truth, setup, scorecard) goes into the log, so
    // `osprey review` recomputes this scorecard from the file alone.
    let mut report = report;
    if let Err(e) = sitl_log::append(
        &report.log_path,
        &sitl_log::SitlRecord {
            setup: &setup,
            counts: &counts,
            ticks: &ticks,
            truth: &truth_samples,
            card: &card,
        },
    ) {
        report.errors.push(format!(
            "flight log: the simulator's truth was not added: {e}"
        ));
    }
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

/// Wait until the companion's NatNet client has connected to the emulated Motive (asked
/// for the model definitions); false on timeout or when the companion ended first.
fn wait_connected(world: &SimWorld, done: &AtomicBool, bound: Duration) -> bool {
    let until = Instant::now() + bound;
    while Instant::now() < until && !done.load(Ordering::Acquire) {
        if world.motive_stats().model_def_requests > 0 {
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    false
}

/// Wait for the companion's next tick; with `need_frame`, for one that had a frame. Returns
/// whether that tick sent a setpoint (false on timeout or when the companion ended).
fn wait_tick(
    rx: &mpsc::Receiver<(bool, bool)>,
    done: &AtomicBool,
    bound: Duration,
    need_frame: bool,
) -> bool {
    let until = Instant::now() + bound;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() || done.load(Ordering::Acquire) {
            return false;
        }
        match rx.recv_timeout(left.min(Duration::from_millis(50))) {
            Ok((had_frame, sent)) => {
                if !need_frame {
                    return true;
                }
                if had_frame {
                    return sent;
                }
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => return false,
        }
    }
}

/// Wait for the companion's next tick of any kind; whether it sent a setpoint (`None`: no
/// tick within `bound`, or the companion ended).
fn wait_any_tick(
    rx: &mpsc::Receiver<(bool, bool)>,
    done: &AtomicBool,
    bound: Duration,
) -> Option<bool> {
    let until = Instant::now() + bound;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() || done.load(Ordering::Acquire) {
            return None;
        }
        match rx.recv_timeout(left.min(Duration::from_millis(50))) {
            Ok((_, sent)) => return Some(sent),
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => return None,
        }
    }
}

/// The scorecard's view of the flight: the companion's ticks (with the arm's desired end
/// effector in the body frame) and the truth at every frame.
pub fn score_inputs(
    report: &RunReport,
    truth: &[TruthRow],
    ee_b: &[Vector3<f64>],
) -> (Vec<ScoreTick>, Vec<TruthSample>) {
    let ticks = report
        .trace
        .iter()
        .enumerate()
        .map(|(i, r)| ScoreTick {
            t_s: r.t_s,
            flying: r.flying,
            ref_pos_w_m: Vector3::from(r.ref_pos_w_m),
            att_sp_w_flu: r.att_sp_w_flu,
            mass_est_kg: r.mass_est_kg,
            ee_ref_b_m: ee_b.get(i).copied(),
        })
        .collect();
    let truth = truth
        .iter()
        .map(|t| TruthSample {
            t_s: t.t_s,
            pos_w_m: t.pos_w_m,
            att_w_flu: t.att_w_flu,
            end_effector_w_m: t.end_effector_w_m,
            total_mass_kg: t.total_mass_kg,
            crashed: t.crashed,
        })
        .collect();
    (ticks, truth)
}

/// What the scorecard needs to know about the flight beyond its samples.
pub fn score_setup(scenario: &Scenario, opts: &WireOptions, autopilot: Personality) -> FlightSetup {
    let name = opts.controller.clone();
    let gains = if name == osprey::control::registry::PRIMARY {
        opts.gains.name().to_string()
    } else {
        name.clone()
    };
    FlightSetup {
        scenario: scenario.name.clone(),
        controller: name,
        gains,
        attitude: scenario.autopilot.attitude.name().to_string(),
        autopilot: match (&opts.firmware, autopilot) {
            (Some(f), _) => f.name(),
            (None, Personality::Px4) => "emulated-px4",
            (None, Personality::Ardupilot) => "emulated-ardupilot",
        }
        .into(),
        mode: Mode::Wire,
        seed: opts.seed.unwrap_or(scenario.seed),
        score_from_s: scenario.score_from_s(),
        duration_s: scenario.duration_s,
        pickdrop_window_s: scenario.score.pickdrop_window_s,
    }
}

/// The run's counters for the scorecard.
pub fn score_counts(report: &RunReport, wall_s: f64) -> FlightCounts {
    FlightCounts {
        flying_from_s: report.flying_from_s,
        latency_us: report.latency_us.clone(),
        mocap_age_ms: report.mocap_age_ms.clone(),
        queue_delay_us: report.queue_delay_us.clone(),
        frames_rx: report.frames_rx,
        frames_dropped: report.frames_dropped,
        setpoints_tx: report.setpoints_tx,
        failsafes: report.failsafes.clone(),
        wall_s,
    }
}

//! The control thread's loop: I/O glue around the pure parts. Each pass drains the NatNet
//! sockets; on a tick it asks the supervisor ([`crate::runtime::supervisor`]) whether and how
//! the flight goes on, the mission what to fly, [`Companion::tick`] what to send, and sends
//! it. Every decision is in those three; what is here moves data and measures time.

use std::sync::Mutex;
use std::sync::atomic::Ordering;
use std::sync::mpsc::{Receiver, Sender};
use std::time::{Duration, Instant};

use super::mocap::{FrameIn, MocapIntake};
use super::threads::{ArmShared, CmdOutcome};
use super::{RunError, RunOptions, RunReport, TraceRow, mode_name};
use crate::config::{AutopilotProfile, Config};
use crate::io::mavlink::{AttitudeSetpoint, Link};
use crate::io::natnet::NatNetClient;
use crate::log::record::AutopilotState;
use crate::log::{Event, Level, LogSender};
use crate::runtime::mission::{ArmSense, Mission, MissionContext, MissionOutput, Phase};
use crate::runtime::supervisor::{
    AutopilotView, Command, Input, Orders, Progress, Supervisor, TickReport,
};
use crate::runtime::tick::{
    AutopilotInput, Companion, FlightCommand, MissionInput, TickInputs, TickOutputs, failsafe_name,
};
use crate::runtime::timing::Decimator;
use crate::runtime::vision::VisionForwarder;
use crate::time::Stamp;

/// The devices and channels the loop talks to, and the run's parts.
pub(super) struct Shell<'a> {
    pub(super) cfg: &'a Config,
    pub(super) opts: &'a RunOptions,
    pub(super) link: &'a Link,
    pub(super) natnet: &'a mut NatNetClient,
    pub(super) arm_shared: &'a Mutex<ArmShared>,
    pub(super) arm_go: &'a Sender<()>,
    pub(super) log: &'a LogSender,
    pub(super) cmd_tx: &'a Sender<Command>,
    pub(super) ev_rx: &'a Receiver<CmdOutcome>,
    pub(super) companion: &'a mut Companion,
    pub(super) mission: &'a mut Mission,
    pub(super) supervisor: &'a mut Supervisor,
    pub(super) report: &'a mut RunReport,
    pub(super) wall: Instant,
}

/// What the loop keeps between ticks.
#[derive(Default)]
struct Kept {
    compute: Decimator,
    latency: Decimator,
    age: Decimator,
    queue: Decimator,
    /// The arm thread reads once on its own before the first tick.
    arm_requested: u64,
    holes_seen: u64,
    quiet_limited: bool,
    link_events: u64,
    log_failed: bool,
}

/// The control loop (see the module docs of `runtime::run`).
pub(super) fn control_loop(sh: &mut Shell) -> Result<(), RunError> {
    let clock = sh.opts.clock.clone();
    let mut intake =
        MocapIntake::start(sh.cfg, sh.natnet, sh.report, sh.log, clock.now(), sh.wall)?;
    let mut vision = VisionForwarder::new(
        sh.cfg.autopilot.vision_rate_hz,
        sh.cfg.autopilot.vision_max_age_ms,
        sh.cfg.autopilot.profile == AutopilotProfile::Px4,
    );
    let mut k = Kept {
        arm_requested: u64::from(sh.opts.use_arm),
        link_events: sh.link.event_cursor(),
        ..Kept::default()
    };
    loop {
        if let Some(max) = sh.opts.max_duration_s
            && sh.wall.elapsed().as_secs_f64() > max
        {
            sh.report
                .errors
                .push(format!("run stopped at its {max} s limit"));
            break;
        }
        // Everything queued is read; only the newest frame is ticked on, when due.
        let Some(received) = intake.next(sh.natnet, sh.companion, sh.report, sh.opts, sh.log)?
        else {
            continue;
        };
        let now = clock.now();
        let frame = received
            .as_ref()
            .map(|r| intake.frame(sh.natnet, r, sh.report, sh.log, now));
        let (view, ap_state, stream_hole_s) = autopilot(sh, &mut k);

        // Whether the flight goes on, and how.
        let est = sh.companion.estimate_at(now);
        if !supervise(sh, now, view, est.as_ref()) {
            break;
        }

        // What to fly, and what to send.
        let arm = arm_state(sh.arm_shared);
        let mctx = MissionContext {
            pos_w_m: est.map(|e| e.state.pos_w_m),
            att_w_flu: est.map(|e| e.state.att_w_flu),
            target: frame.as_ref().and_then(|f| f.target),
            arm: est.zip(arm).map(|(e, a)| ArmSense {
                pitch_rad: crate::frames::EulerZxy::from_quaternion(&e.state.att_w_flu).pitch_rad,
                pitch_rate_rad_s: e.state.rate_b_rad_s.y,
                present_rad: a.present_rad,
                present_vel_rad_s: a.present_vel_rad_s,
            }),
        };
        let phase = sh.supervisor.phase();
        let m = sh
            .mission
            .step(now, phase, sh.supervisor.companion_descent(), &mctx);
        for (level, text) in &m.events {
            event(sh.log, *level, "mission", text.clone(), now);
        }
        let inputs = TickInputs {
            mocap: frame.as_ref().and_then(|f| f.sample),
            target: mctx.target,
            autopilot: AutopilotInput {
                heartbeat_last: sh.supervisor.heartbeat_at(),
                stream_hole_s,
                state: ap_state,
                in_companion_mode: sh.supervisor.in_companion_mode(),
            },
            arm,
            mission: MissionInput {
                reference: m.reference,
                arm_goal_rad: m.arm_goal_rad,
                engaged: sh.supervisor.engaged(),
                payload_held: m.payload_held,
            },
            policy: m.policy.as_ref().map(|p| p.outcome),
            policy_obs: m.policy.as_ref().and_then(|p| p.obs),
        };
        let mut out = sh.companion.tick(now, &inputs);
        out.record.timing.frame = intake.ticked(sh.companion, frame.as_ref());
        if let Some(run) = &m.policy {
            sh.report.policy_ticks += 1;
            sh.report.policy_fallbacks += u64::from(run.fallback.is_some());
            // The policy guard latched: the mission stops asking the policy.
            if sh.companion.policy_latched() {
                sh.mission.bench_goal_source();
            }
        }
        let wall_rx = received.as_ref().map_or_else(Instant::now, |r| r.rx_wall);
        let compute_us = if sh.opts.wall_latency {
            wall_rx.elapsed().as_secs_f64() * 1e6
        } else {
            clock.now().secs_since(frame.as_ref().map_or(now, |f| f.rx)) * 1e6
        };
        sh.report.ticks += 1;
        k.compute
            .push(&mut sh.report.compute_us, compute_us, sh.opts.keep_trace);
        out.record.timing.compute_us = compute_us;
        out.record.timing.queue_delay_us = frame.as_ref().map(|f| f.queue_delay_us);
        if let Some(q) = out.record.timing.queue_delay_us {
            k.queue
                .push(&mut sh.report.queue_delay_us, q, sh.opts.keep_trace);
        }
        send_setpoint(sh, &mut k, &mut out, frame.as_ref(), wall_rx, now);
        if out.command == FlightCommand::Land {
            let orders = sh.supervisor.handle(now, &Input::ControlLand);
            carry_out(sh, orders, now);
        }
        // Vision to the autopilot's EKF: decimated, never stale (runtime::vision).
        if let Some(v) = frame.as_ref().and_then(|f| f.vision.as_ref())
            && let Some(pose) = vision.offer(clock.now(), v)
            && let Err(e) = sh.link.send_vision(&pose)
        {
            sh.report.errors.push(format!("vision: {e}"));
        }
        arm_cycle(sh, &mut k, &out);
        record(sh, &mut k, &mut out, &m, phase, now);
        if let Some(tx) = &sh.opts.on_tick {
            // "Had a frame": a NatNet frame was received, tracked or not (an occluded
            // vehicle's frames still pace the lockstep world).
            let sent = out.record.setpoint.is_some();
            let _ = tx.send((received.is_some(), sent));
        }
        outcomes(sh, &mut k, now);
    }
    intake.finish(sh.natnet, sh.report);
    sh.report.vision = vision.counts();
    sh.report.loop_stalls = sh.companion.loop_stalls();
    sh.report.stop = sh.supervisor.stop_outcome().cloned();
    sh.report.land_commanded = sh.supervisor.land_commanded();
    Ok(())
}

/// The supervisor's tick: what the autopilot, the estimate, the operator, the guards and the
/// mission report, in; its orders carried out. `false` once the run is over.
fn supervise(
    sh: &mut Shell,
    now: Stamp,
    autopilot: AutopilotView,
    est: Option<&crate::estimate::Estimate>,
) -> bool {
    let progress = match sh.mission.progress(now, est.map(|e| e.state.pos_w_m)) {
        Ok(p) => p,
        Err(e) => {
            event(sh.log, Level::Error, "mission", e.to_string(), now);
            Progress::Invalid
        }
    };
    let report = TickReport {
        autopilot,
        pos_w_m: est.map(|e| e.state.pos_w_m),
        pos_age_s: est.map_or(f64::INFINITY, |e| e.age_s),
        stop_requested: sh.opts.stop.load(Ordering::Acquire),
        guard_landing: sh.companion.landing(),
        pilot_took_over: sh.companion.pilot_override(),
        mission: progress,
    };
    let orders = sh.supervisor.handle(now, &Input::Tick(report));
    carry_out(sh, orders, now);
    if sh.supervisor.ending().is_some() {
        return false;
    }
    if sh.supervisor.landing() {
        sh.companion.request_land();
    }
    if sh.supervisor.companion_descent() {
        sh.companion.land_refused();
    }
    true
}

fn event(log: &LogSender, level: Level, source: &'static str, message: String, now: Stamp) {
    let _ = log.event(Event {
        stamp: now,
        level,
        source,
        message: message.into(),
    });
}

fn flag(report: &mut RunReport, what: &str) {
    if !report.failsafes.iter().any(|x| x == what) {
        report.failsafes.push(what.to_string());
    }
}

/// The supervisor's orders: its commands to the command thread, its events to the log.
fn carry_out(sh: &mut Shell, orders: Orders, now: Stamp) {
    for (level, source, text) in orders.events {
        event(sh.log, level, source, text, now);
    }
    for f in orders.failsafes {
        flag(sh.report, f);
    }
    for c in orders.commands {
        if sh.cmd_tx.send(c).is_err() {
            sh.report
                .errors
                .push(format!("command thread gone; {c:?} not sent"));
        }
    }
}

/// The autopilot as its link sees it: the supervisor's view, the log's, and a hole in its
/// attitude stream heard of since the last tick (on the autopilot's own clock,
/// time_boot_ms: neither clock here can tell a silent link from a descheduled receive
/// thread).
fn autopilot(sh: &mut Shell, k: &mut Kept) -> (AutopilotView, Option<AutopilotState>, Option<f64>) {
    let st = sh.link.status();
    let stream_hole_s = (st.stream_holes != k.holes_seen).then_some(st.stream_hole_last_s);
    k.holes_seen = st.stream_holes;
    // PX4's COM_OF_LOSS_T, once the link has read it, bounds the link-quiet window.
    if !k.quiet_limited
        && let Some(loss) = sh.link.offboard_loss_timeout_s()
    {
        k.quiet_limited = true;
        sh.companion.limit_link_quiet_s(loss);
    }
    let att = sh
        .link
        .telemetry()
        .attitude
        .map(|a| crate::frames::world_flu_quat_from_ned_frd(&a.q_ned_frd));
    let profile = sh.cfg.autopilot.profile;
    let state = st.mode.map(|m| AutopilotState {
        att_w_flu: att.unwrap_or_else(nalgebra::UnitQuaternion::identity),
        custom_mode: m.custom_mode,
        base_mode: if st.armed { 0x80 } else { 0 },
        armed: st.armed,
        mode: mode_name(profile, m.kind()),
    });
    let view = AutopilotView {
        heartbeats: st.heartbeats,
        heartbeat_wall_age_s: st.last_heartbeat.map(|at| at.elapsed().as_secs_f64()),
        armed: st.armed,
        mode: st.mode.map(|m| m.kind()),
    };
    (view, state, stream_hole_s)
}

fn arm_state(shared: &Mutex<ArmShared>) -> Option<crate::runtime::tick::ArmInput> {
    shared
        .lock()
        .map(|a| a.state)
        .unwrap_or_else(|p| p.into_inner().state)
}

/// The setpoint out, unless the host stalled since the tick: the last look before the
/// command goes out. A host that stalled between the tick and here (CPU starved, a page
/// fault) may hold data the guard saw as fresh and is now stale. Such a setpoint is
/// withheld; the next tick's guard answers for the gap. One instant for the check and for
/// the age recorded: the setpoint is written now.
fn send_setpoint(
    sh: &mut Shell,
    k: &mut Kept,
    out: &mut TickOutputs,
    frame: Option<&FrameIn>,
    wall_rx: Instant,
    now: Stamp,
) {
    let FlightCommand::Attitude(c) = out.command else {
        return;
    };
    let clock = sh.opts.clock.as_ref();
    let t_send = clock.now();
    let data_age_s = sh.companion.mocap_last().map(|c| t_send.secs_since(c));
    let stale_s = sh.cfg.guards.mocap_stale_ms * 1e-3;
    if data_age_s.is_some_and(|a| a > stale_s) && !sh.companion.mocap_guard_fired() {
        sh.report.setpoints_withheld_stale += 1;
        out.record.setpoint = None;
        let age_ms = data_age_s.unwrap_or(0.0) * 1e3;
        event(
            sh.log,
            Level::Warning,
            "mocap",
            format!(
                "setpoint withheld: its mocap was {age_ms:.0} ms old when it was ready to go \
                 (the host stalled after the tick)"
            ),
            now,
        );
        return;
    }
    let sp = AttitudeSetpoint {
        q_w_flu: c.att_w_flu,
        thrust_norm: c.thrust_norm,
    };
    if let Err(e) = sh.link.send_attitude_target(&sp) {
        out.record.setpoint = None;
        sh.report.errors.push(format!("setpoint: {e}"));
        return;
    }
    sh.report.setpoints_tx += 1;
    let sent = clock.now();
    let keep = sh.opts.keep_trace;
    if let Some(age) = data_age_s {
        let ms = age * 1e3;
        k.age.push(&mut sh.report.mocap_age_ms, ms, keep);
        out.record.timing.mocap_age_ms = Some(ms);
    }
    if let Some(f) = frame {
        let us = if sh.opts.wall_latency {
            wall_rx.elapsed().as_secs_f64() * 1e6
        } else {
            sent.secs_since(f.rx) * 1e6
        };
        k.latency.push(&mut sh.report.latency_us, us, keep);
        out.record.timing.mocap_to_setpoint_us = Some(us);
    }
    if let Some(s) = out.record.setpoint.as_mut() {
        s.sent = sent;
    }
}

/// The arm goal to the servo thread and one bus cycle (goal write, state read), which is
/// let finish before the loop waits for the next frame (outside the frame → setpoint path;
/// on the vehicle it is long done by then).
fn arm_cycle(sh: &mut Shell, k: &mut Kept, out: &TickOutputs) {
    if let Ok(mut a) = sh.arm_shared.lock()
        && out.arm_goal_rad.is_some()
    {
        a.goal = out.arm_goal_rad;
    }
    if let Some(g) = out.arm_goal_rad.filter(|_| sh.opts.keep_trace) {
        sh.report.arm_goals_sent.push(g);
    }
    if !sh.opts.use_arm || sh.arm_go.send(()).is_err() {
        return;
    }
    k.arm_requested += 1;
    let waited = Instant::now();
    while waited.elapsed() < sh.opts.arm_cycle_wait {
        let done = sh
            .arm_shared
            .lock()
            .map(|a| a.cycles >= k.arm_requested)
            .unwrap_or(true);
        if done {
            break;
        }
        std::thread::sleep(Duration::from_micros(50));
    }
}

/// The tick into the log and the report.
fn record(
    sh: &mut Shell,
    k: &mut Kept,
    out: &mut TickOutputs,
    m: &MissionOutput,
    phase: Phase,
    now: Stamp,
) {
    // The disk filled or went away in flight: say so everywhere that may still work, and
    // fly on (the flight matters more than its log).
    if sh.log.writer_failed() && !k.log_failed {
        k.log_failed = true;
        flag(sh.report, "log_write_failed");
        let why = "flight log: a write failed (disk full or gone); the log is incomplete, \
                   flying on";
        eprintln!("error: {why}");
        sh.report.errors.push(why.to_string());
        event(sh.log, Level::Error, "log", why.to_string(), now);
    }
    let _ = sh.log.tick(&out.record);
    for e in out.events.drain(..) {
        let _ = sh.log.event(e);
    }
    for e in &out.guard_events {
        if let Some(n) = failsafe_name(e) {
            flag(sh.report, n);
        }
    }
    let flying = phase == Phase::Flying;
    if sh.opts.keep_trace {
        sh.report.trace.push(TraceRow {
            t_s: now.as_secs_f64(),
            est_pos_w_m: out.record.estimate.pos_w_m.into(),
            ref_pos_w_m: m.reference.pos_w_m.into(),
            mass_est_kg: sh.companion.controller().mass_estimate_kg(),
            thrust_norm: out.record.setpoint.map(|s| s.thrust_norm),
            flying,
            att_sp_w_flu: out.record.setpoint.map(|s| s.att_w_flu),
        });
    }
    if sh.report.flying_from_s.is_none() && flying {
        sh.report.flying_from_s = sh.mission.elapsed_s(now).map(|e| now.as_secs_f64() - e);
    }
}

/// The command thread's answers (to the supervisor) and the link's events (to the log).
fn outcomes(sh: &mut Shell, k: &mut Kept, now: Stamp) {
    while let Ok((level, text, command, ok)) = sh.ev_rx.try_recv() {
        if level >= Level::Error {
            sh.report.errors.push(text.clone());
        }
        event(sh.log, level, "command", text, now);
        let orders = sh.supervisor.handle(now, &Input::Outcome { command, ok });
        carry_out(sh, orders, now);
    }
    for e in sh.link.events_since(k.link_events) {
        k.link_events = e.seq + 1;
        event(
            sh.log,
            e.event.log_level(),
            "autopilot",
            e.event.to_string(),
            now,
        );
    }
}

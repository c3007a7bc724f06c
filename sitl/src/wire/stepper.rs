//! The companion and the world side by side: the companion's thread (exactly
//! `osprey::runtime::run::fly`, pointed at the world), and the loop that steps the world one
//! mocap period at a time against it — in lockstep, waiting (bounded) for the companion's
//! tick on each frame and for the autopilot to have its SET_ATTITUDE_TARGET; in real time,
//! letting the world pace itself on the wall clock. Afterwards the companion may still be
//! landing on the world's clock, which then runs on at the wall clock's pace.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use osprey::config::Config;
use osprey::runtime::mission::MissionFile;
use osprey::runtime::run::{RunOptions, RunReport, fly};
use osprey::time::{Clock as _, SimClock, Stamp};

use super::{TruthRow, WireError, WireOptions};
use crate::fast::Scenario;
use crate::world::{Pacing, SimWorld};

/// What the stepper shares with the companion's thread.
pub(super) struct CompanionLink {
    /// Every control tick: (it had a frame, it sent a setpoint).
    pub ticks: mpsc::Receiver<(bool, bool)>,
    /// The companion's `fly` returned.
    pub done: Arc<AtomicBool>,
    /// The operator's stop, also raised by the stepper at the time limit or a crash.
    pub stop: Arc<AtomicBool>,
}

/// Start the companion on its own thread: `fly` with the mission, on the world's clock,
/// reporting each tick on `on_tick`.
pub(super) fn spawn_companion(
    cfg: &Config,
    scenario: &Scenario,
    opts: &WireOptions,
    mission: MissionFile,
    clock: &SimClock,
    on_tick: mpsc::Sender<(bool, bool)>,
    done: &Arc<AtomicBool>,
) -> Result<JoinHandle<Result<RunReport, WireError>>, WireError> {
    let realtime = opts.pacing == Pacing::Realtime;
    let cfg = cfg.clone();
    let run_opts = RunOptions {
        mission,
        scenario: scenario.name.clone(),
        mode: "wire",
        log_dir: opts.log_dir.clone(),
        clock: Arc::new(clock.clone()),
        stop: opts.stop.clone(),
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
        on_tick: Some(on_tick),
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
        .map_err(|e| WireError::Other(format!("companion thread: {e}")))
}

/// Step the world until the companion is done, the scenario's time limit or a crash: the
/// plant's truth at every frame, and how many frames went out.
pub(super) fn fly_frames(
    world: &mut SimWorld,
    link: &CompanionLink,
    clock: &SimClock,
    scenario: &Scenario,
    opts: &WireOptions,
) -> Result<(Vec<TruthRow>, u64), WireError> {
    let realtime = opts.pacing == Pacing::Realtime;
    let (tick_rx, done, stop) = (&link.ticks, &*link.done, &link.stop);
    // Lockstep: wait for the companion's control loop (it ticks on its watchdog before any
    // frame), so the clock does not move while it connects. Real time: stream as soon as
    // its NatNet client has connected, as Motive would, whatever the companion does next.
    let ready = if realtime {
        wait_connected(world, done, Duration::from_secs(60))
    } else {
        wait_tick(tick_rx, done, Duration::from_secs(60), false)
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
                if wait_tick(tick_rx, done, opts.answer_bound, true) && !silent {
                    world.wait_for_answer(opts.answer_bound);
                }
            } else if opts.pacing == Pacing::Lockstep && pace_gaps && unsent % 2 == 0 {
                // A gap in the stream: the companion's watchdog ticks every two periods
                // (wall time) without frames. Wait for one such tick per two periods so the
                // simulated clock does not race ahead of the guards watching the gap.
                while tick_rx.try_recv().is_ok() {}
                let bound = opts.answer_bound.min(Duration::from_millis(500));
                if wait_any_tick(tick_rx, done, bound) == Some(true) && !silent {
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
    Ok((truth, frames_sent))
}

/// The world has stopped (the mission's end, its time limit, a crash): the companion may
/// still be finishing — waiting out a bounded landing or disarm. Its clock is the world's;
/// frozen, those bounds would never pass. Let it run on at the wall clock's pace.
pub(super) fn run_on_wall_clock<T>(clock: &SimClock, companion: &JoinHandle<T>) {
    let wall = std::time::Instant::now();
    let t0 = clock.now();
    while !companion.is_finished() {
        std::thread::sleep(Duration::from_millis(5));
        clock.set(Stamp::from_secs_f64(
            t0.as_secs_f64() + wall.elapsed().as_secs_f64(),
        ));
    }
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

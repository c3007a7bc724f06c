//! The shell's two helper threads: the command thread (the supervisor's MAVLink exchanges,
//! each waiting for its ACK) and the arm thread (one Dynamixel bus cycle per control tick).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use super::RunError;
use crate::io::dynamixel::arm::Arm;
use crate::io::mavlink::{FlightMode, Link};
use crate::log::Level;
use crate::runtime::guards::servo::ServoSample;
use crate::runtime::supervisor::Command;
use crate::runtime::tick::ArmInput;
use crate::time::Clock;

/// What the command thread reports: the log line, the command and whether the autopilot
/// accepted it.
pub(super) type CmdOutcome = (Level, String, Command, bool);

/// The arm thread's view, shared with the control thread.
#[derive(Debug, Default)]
pub(super) struct ArmShared {
    pub(super) goal: Option<[f64; 2]>,
    pub(super) state: Option<ArmInput>,
    /// Bus cycles completed.
    pub(super) cycles: u64,
}

pub(super) fn spawn_commands(
    link: Arc<Link>,
    rx: Receiver<Command>,
    ev: Sender<CmdOutcome>,
) -> Result<JoinHandle<()>, RunError> {
    std::thread::Builder::new()
        .name("osprey-commands".into())
        .spawn(move || {
            for c in rx {
                let r = match c {
                    // The mission asks only after streaming setpoints for a while (PX4
                    // refuses OFFBOARD without the stream).
                    Command::EngageAndArm => link.engage().and_then(|()| link.arm()),
                    Command::Land => link.set_mode(FlightMode::Land),
                    Command::Disarm => link.disarm(),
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

pub(super) fn spawn_arm(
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

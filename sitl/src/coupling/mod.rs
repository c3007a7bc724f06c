//! Wiring the emulators to the coupled plant, so that what the companion's drivers read and
//! command over real bytes is what the plant integrates.
//!
//! * [`servo_joints`] — [`ServoJoints`]: the emulated XH430 bus ([`crate::servo`], in
//!   [`crate::servo::Physics::External`]) drives the plant's two joints. Each sub-step the
//!   servos read the plant's η, η̇ (through each servo's [`crate::servo::JointMount`]: shaft
//!   ticks ↔ the paper's η) and return the joint torques the plant applies between link and
//!   parent, so the arm's reaction on the body is the plant's, not an approximation.
//! * [`realtime`] — [`RealTimePlant`]: a thread that steps a shared plant in wall-clock time
//!   (the drivers on the other side of the pty and the sockets run in wall-clock time), with
//!   an observer hook for logs and tests.
//!
//! The Motive side is [`crate::motive::PlantSource`], which reads the same shared plant.

pub mod realtime;
pub mod servo_joints;

pub use realtime::{RealTimeConfig, RealTimePlant, RunError, RunStats};
pub use servo_joints::{CouplingError, ServoJoints};

use std::sync::{Mutex, MutexGuard};

/// Lock, recovering the data if another thread panicked while holding it (the emulators
/// must keep answering so the driver under test sees a timeout, not a hang).
pub(crate) fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    match m.lock() {
        Ok(g) => g,
        Err(poisoned) => poisoned.into_inner(),
    }
}

/// Wait on `cv` (at most `timeout`, wall time) until `done` holds for what `m` guards; whether
/// it did. A poisoned lock is taken over, as [`lock`] does.
pub(crate) fn wait_until<T>(
    m: &Mutex<T>,
    cv: &std::sync::Condvar,
    timeout: std::time::Duration,
    done: impl Fn(&T) -> bool,
) -> bool {
    let deadline = std::time::Instant::now() + timeout;
    let mut g = lock(m);
    while !done(&g) {
        let left = deadline.saturating_duration_since(std::time::Instant::now());
        if left.is_zero() {
            return false;
        }
        g = match cv.wait_timeout(g, left) {
            Ok((g, _)) => g,
            Err(p) => p.into_inner().0,
        };
    }
    true
}

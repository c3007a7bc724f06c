//! Dynamixel XH430-W350-T arm on a U2D2 (Protocol 2.0 over USB serial).
//!
//! - [`xh430`]: control table addresses and units.
//! - [`link`]: bounded, counted transactions (sync read, never bulk read).
//! - [`status`]: status packets parsed from raw bytes (CRC, stuffing, typed errors).
//! - [`joint`]: joint angle ↔ ticks with per-joint offset, direction and clamped limits.
//! - [`arm`]: the two-servo arm: configure, torque, goals, feedback, errors, reboot, health.
//! - [`ports`]: which serial ports exist and whether the FTDI latency timer is set to 1 ms.
//!
//! Angles are the paper's joint angles η1, η2 (see [`crate::arm::kinematics`]).

pub mod arm;
pub mod error;
pub mod joint;
pub mod link;
pub mod ports;
pub mod status;
pub mod xh430;

pub use arm::{Arm, ArmSettings, ArmState, ArmStats, GoalReport, JointState, ServoHealth};
pub use error::{DxlError, HardwareErrors, HardwareFault, StatusError};
pub use joint::{Clamp, Goal, JointMap};
pub use link::{Link, LinkStats, PingInfo, Reply};

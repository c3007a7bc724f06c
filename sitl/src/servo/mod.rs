//! Emulated Dynamixel bus: XH430-W350-T servos speaking Protocol 2.0 on a pseudo-terminal.
//!
//! The companion's driver opens [`EmulatedBus::path`] exactly as it opens the U2D2 and cannot
//! tell the difference: real bytes, real CRCs, real timeouts.
//!
//! - [`protocol`]: CRC-16, byte stuffing, instruction parser, status packets.
//! - [`table`]: the XH430 control table and its access rules (EEPROM locked under torque).
//! - [`motor`]: profile generator, position controller and DC-motor torque (torque out).
//! - [`device`]: one servo: instructions, hardware errors, shutdown, fault injection.
//! - [`bus`]: several servos on one wire: broadcast, sync read/write, answer order, physics.
//! - [`pty`]: the pseudo-terminal and the serving thread, with optional line-rate pacing.
//!
//! **Coupling to the plant.** With [`Physics::Standalone`] each servo drives its own
//! [`motor::Inertia`], in real time or on a simulated clock that tests advance
//! ([`PhysicsClock`], [`EmulatedBus::advance`]), enough to test the driver. With
//! [`Physics::External`] the coupled plant owns the joints: each plant step calls
//! [`Bus::step_joints`] with the joint angles and rates (paper convention, through each
//! servo's [`JointMount`]) and applies the returned motor torques (N·m, bounded by the
//! current limit and the 3.4 N·m stall line). [`crate::coupling::ServoJoints`] does that,
//! adding the gearbox-reflected rotor inertia the plant does not model.

pub mod bus;
pub mod device;
pub mod motor;
pub mod protocol;
pub mod pty;
pub mod table;

pub use bus::{Bus, BusStats, JointMount, Physics};
pub use device::{Faults, Servo, hw_error};
pub use pty::{ClockError, EmulatedBus, EmulatorConfig, PhysicsClock, PtyError, RawPty};

//! `osprey-sitl`: the simulator that stands in for the hardware in tests and CI.
//!
//! The plant here is the *coupled* quadrotor + arm model (paper eq. 2–3): the truth every
//! controller in the project is judged against, never the decoupled model the controllers
//! are designed on.
//!
//! * [`plant`] — the rigid-body plant: [`plant::Plant`] (`step(input, dt)`, payload
//!   attach/release, ground contact, wind) around the pure [`plant::Model`], which exposes
//!   M(q), C(q,ν)ν + G(q) and B for model-based controllers. Vehicle parameters live in
//!   `sitl/vehicles/*.toml` ([`plant::VehicleParams`]).
//! * [`motive`] — an emulated OptiTrack Motive server speaking NatNet over UDP; its poses can
//!   come from the plant ([`motive::PlantSource`]).
//! * [`fc`] — an emulated flight controller (PX4 / ArduPilot personalities) on MAVLink 2 over UDP,
//!   flying the plant through the inner loop ([`fc::plant_vehicle::PlantVehicle`]).
//! * [`firmware`] — real PX4 SITL firmware as the world's autopilot (its simulator protocol,
//!   lockstep), flying the same plant.
//! * [`servo`] — an emulated Dynamixel XH430 bus speaking Protocol 2.0 on a pseudo-terminal.
//! * [`closed_loop`] — the one closed loop (plant, mocap and setpoint queues, autopilot, servos,
//!   `Companion::tick`) that the fast SITL and the training environment both fly.
//! * [`computed_torque`] — the coupled computed-torque baseline of Table I (full M, C, G per tick).
//! * [`coupling`] — the servo bus driving the plant's joints ([`coupling::ServoJoints`]) and
//!   the plant stepped in wall-clock time for wire-level runs ([`coupling::RealTimePlant`]).
//! * [`world`] — [`world::SimWorld`]: wire-mode SITL's world (autopilot, Motive, servo bus
//!   around the plant) on one simulated clock, lockstep or real time.
//! * [`train`] — the DDPG arm-policy environment (eq. 16 reward) and evaluation; the trainer
//!   itself (candle) with the `train` feature.
//! * [`tune`] — `osprey tune`'s sweep of the mass projection bounds and the adaptive/robust
//!   gains over payload cases in the fast SITL (rayon), its cost, CSV and heatmap.

pub mod closed_loop;
pub mod computed_torque;
pub mod coupling;
pub mod fast;
pub mod fc;
pub mod firmware;
pub mod host;
pub mod inner;
pub mod motive;
pub mod plant;
/// The project's one seeded generator (the library's).
pub use osprey::rng;
pub mod servo;
pub mod starve;
pub mod suite;
pub mod train;
pub mod tune;
pub mod wire;
pub mod world;

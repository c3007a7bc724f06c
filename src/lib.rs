//! Osprey: flight companion for an aerial manipulator (quadrotor + 2-DoF Dynamixel arm under
//! OptiTrack), implementing "DDPG-Based Adaptive Robust Tracking Control for Aerial
//! Manipulators With Decoupling Approach". See docs/src/architecture.md for the architecture.

// The flight path never unwraps or panics: bad input is a typed error (tests may unwrap).
#![cfg_attr(
    not(test),
    deny(clippy::unwrap_used, clippy::expect_used, clippy::panic)
)]

pub mod arm;
pub mod config;
pub mod control;
pub mod estimate;
pub mod expect;
pub mod frames;
pub mod io;
pub mod log;
pub mod review;
pub mod rng;
pub mod runtime;
pub mod scorecard;
pub mod time;
pub mod traj;

/// `CARGO_PKG_VERSION (git revision)`, as printed by `osprey --version` and logged.
pub const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), " (", env!("OSPREY_GIT_REV"), ")");
/// The git revision this binary was built from (`-dirty` if the tree had changes).
pub const GIT_REV: &str = env!("OSPREY_GIT_REV");

//! Pure control laws of the paper (Sec. III-B): no I/O, no clocks, no allocation per step.
//!
//! Each law is a struct with `update(&mut self, input, dt_s) -> Result<Output, ControlError>`
//! in the style of PX4's `PositionControl`: the caller owns time (it passes `dt_s`), the law
//! owns its adaptive estimates. A step with a bad input returns a typed error, counts it, and
//! leaves every estimate untouched; no output is ever non-finite.
//!
//! * [`position`] — eqs. (20), (23), (27), (30): attitude + collective thrust setpoint, mass
//!   adaptation with projection, robust term. The thrust uses the non-singular form of
//!   DESIGN.md "Deviations" (see the module docs for the derivation).
//! * [`attitude`] — eqs. (21)–(22), (24)–(26), (28)–(29), (31): body torques with inertia and
//!   Θ adaptation (for the emulated autopilot's torque path in SITL).
//! * [`robust`], [`projection`], [`thrust_model`] — the pieces both use.
//! * [`baseline`] — what a user would fly instead: backstepping with fixed parameters
//!   (paper ref. [34]) and a PX4-style cascade with its hover-thrust estimator.
//! * [`controller`] — the [`controller::PositionController`] trait the loop flies (the
//!   paper's law and the baselines alike).

pub mod attitude;
pub mod baseline;
pub mod controller;
pub mod position;
pub mod projection;
pub mod registry;
pub mod robust;
pub mod thrust_model;

use nalgebra::{UnitQuaternion, Vector3};

/// Standard gravity, m/s² (the paper's g).
pub const GRAVITY_M_S2: f64 = 9.80665;

/// `r` as it is, a refusal counted in `errors`: every law reports how many steps it refused
/// (the scorecard's and the log's `control errors`).
pub fn counted<T>(errors: &mut u64, r: Result<T, ControlError>) -> Result<T, ControlError> {
    if r.is_err() {
        *errors = errors.saturating_add(1);
    }
    r
}

/// Largest time step a law accepts, s. Longer gaps mean the loop stalled; integrating an
/// adaptive law across them would be wrong, so the caller must reset or clamp instead.
pub const MAX_DT_S: f64 = 0.5;

/// What the controllers know about the vehicle at one instant, in the world frame (z up)
/// and body FLU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VehicleState {
    pub pos_w_m: Vector3<f64>,
    pub vel_w_m_s: Vector3<f64>,
    /// Body FLU → world.
    pub att_w_flu: UnitQuaternion<f64>,
    /// Body angular rate, FLU, rad/s.
    pub rate_b_rad_s: Vector3<f64>,
}

impl VehicleState {
    /// At rest, level, facing +x, at `pos_w_m`.
    pub fn at_rest(pos_w_m: Vector3<f64>) -> Self {
        Self {
            pos_w_m,
            vel_w_m_s: Vector3::zeros(),
            att_w_flu: UnitQuaternion::identity(),
            rate_b_rad_s: Vector3::zeros(),
        }
    }
}

/// Why a control step was refused.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ControlError {
    #[error("non-finite input: {0}")]
    NonFiniteInput(&'static str),
    #[error("time step {dt_s} s is outside (0, {max_s}] s")]
    BadTimeStep { dt_s: f64, max_s: f64 },
    /// Finite inputs produced a non-finite result (e.g. an overflow); nothing was updated.
    #[error("non-finite output: {0}; estimates left unchanged")]
    NonFiniteOutput(&'static str),
    #[error("attitude outside the domain of the paper's z-x-y angles: {0}")]
    OutOfDomain(&'static str),
    #[error("invalid gains: {0}")]
    InvalidGains(String),
}

pub(crate) fn check_dt(dt_s: f64) -> Result<(), ControlError> {
    if dt_s.is_finite() && dt_s > 0.0 && dt_s <= MAX_DT_S {
        Ok(())
    } else {
        Err(ControlError::BadTimeStep {
            dt_s,
            max_s: MAX_DT_S,
        })
    }
}

pub(crate) fn finite3(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

pub(crate) fn finite_quat(q: &UnitQuaternion<f64>) -> bool {
    q.coords.iter().all(|x| x.is_finite())
}

//! Reference trajectories for the position law: ζd(t) with its derivatives and ψd(t).
//!
//! The paper needs ζd, ζ̇d, ζ̈d and ψd, "bounded and twice differentiable, such as the
//! trajectory obtained by using the minimum snap trajectory generation [23]" (Sec. III-B).
//! Every trajectory here gives analytic derivatives up to snap (the minimum-snap generator is
//! continuous to snap at its knots; the others are smooth where they are used), so a
//! feed-forward in jerk/snap (differential flatness) can be added later without changes.
//!
//! * [`Hover`] — hold a point.
//! * [`Takeoff`] — a rest-to-rest climb along a degree-7 smoothstep (zero velocity,
//!   acceleration and jerk at both ends), then hold.
//! * [`Lemniscate`] — the paper's Sec. IV-A1 figure-eight in x–y at a fixed height, entered
//!   with a smooth phase ramp so that it starts from rest.
//! * [`MinSnap`] — piecewise polynomials through waypoints minimising ∫‖snap‖² (Mellinger &
//!   Kumar 2011, paper ref. [23]).
//! * [`Sequence`] — legs one after another (take off, then fly a figure).
//!
//! Sampling is pure, cheap and allocation-free; construction validates and may allocate.

mod lemniscate;
mod minsnap;
mod poly;
mod simple;

pub use lemniscate::Lemniscate;
pub use minsnap::MinSnap;
pub use simple::{Hover, Takeoff};

use nalgebra::Vector3;

use crate::control::position::PositionSetpoint;

/// One sample of a reference: position and derivatives (world, z up) and yaw (paper z-x-y ψ).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrajPoint {
    pub pos_w_m: Vector3<f64>,
    pub vel_w_m_s: Vector3<f64>,
    pub acc_w_m_s2: Vector3<f64>,
    pub jerk_w_m_s3: Vector3<f64>,
    pub snap_w_m_s4: Vector3<f64>,
    pub yaw_rad: f64,
    pub yaw_rate_rad_s: f64,
    pub yaw_acc_rad_s2: f64,
}

impl TrajPoint {
    /// At rest at `pos_w_m` facing `yaw_rad`.
    pub fn at_rest(pos_w_m: Vector3<f64>, yaw_rad: f64) -> Self {
        Self {
            pos_w_m,
            vel_w_m_s: Vector3::zeros(),
            acc_w_m_s2: Vector3::zeros(),
            jerk_w_m_s3: Vector3::zeros(),
            snap_w_m_s4: Vector3::zeros(),
            yaw_rad,
            yaw_rate_rad_s: 0.0,
            yaw_acc_rad_s2: 0.0,
        }
    }

    /// What the position law takes.
    pub fn setpoint(&self) -> PositionSetpoint {
        PositionSetpoint {
            pos_w_m: self.pos_w_m,
            vel_w_m_s: self.vel_w_m_s,
            acc_w_m_s2: self.acc_w_m_s2,
            yaw_rad: self.yaw_rad,
        }
    }
}

/// A reference defined for t ≥ 0 (local time; before 0 it is its start, after its end it holds).
pub trait Trajectory {
    fn sample(&self, t_s: f64) -> TrajPoint;
    /// When the reference stops moving, if it ever does.
    fn duration_s(&self) -> Option<f64>;
}

/// Why a trajectory could not be built.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TrajError {
    #[error("non-finite parameter: {0}")]
    NonFinite(&'static str),
    #[error("{what} must be > 0, got {value}")]
    NotPositive { what: &'static str, value: f64 },
    #[error("need at least 2 waypoints, got {0}")]
    TooFewWaypoints(usize),
    #[error("{waypoints} waypoints need {} segment times, got {times}", waypoints - 1)]
    TimesMismatch { waypoints: usize, times: usize },
    #[error("minimum-snap system is singular (segment times too disparate?)")]
    Singular,
    #[error("sequence legs must start at increasing times ≥ 0")]
    LegOrder,
    #[error("{what} needs at least {min} s, got {value} s")]
    TooShort {
        what: &'static str,
        value: f64,
        min: f64,
    },
}

pub(crate) fn positive(what: &'static str, value: f64) -> Result<f64, TrajError> {
    if !value.is_finite() {
        Err(TrajError::NonFinite(what))
    } else if value <= 0.0 {
        Err(TrajError::NotPositive { what, value })
    } else {
        Ok(value)
    }
}

pub(crate) fn finite(what: &'static str, v: &[f64]) -> Result<(), TrajError> {
    if v.iter().all(|x| x.is_finite()) {
        Ok(())
    } else {
        Err(TrajError::NonFinite(what))
    }
}

/// Any of the references, so that a [`Sequence`] needs no boxing.
#[derive(Debug, Clone, PartialEq)]
pub enum Reference {
    Hover(Hover),
    Takeoff(Takeoff),
    Lemniscate(Lemniscate),
    MinSnap(MinSnap),
}

impl Trajectory for Reference {
    fn sample(&self, t_s: f64) -> TrajPoint {
        match self {
            Reference::Hover(r) => r.sample(t_s),
            Reference::Takeoff(r) => r.sample(t_s),
            Reference::Lemniscate(r) => r.sample(t_s),
            Reference::MinSnap(r) => r.sample(t_s),
        }
    }

    fn duration_s(&self) -> Option<f64> {
        match self {
            Reference::Hover(r) => r.duration_s(),
            Reference::Takeoff(r) => r.duration_s(),
            Reference::Lemniscate(r) => r.duration_s(),
            Reference::MinSnap(r) => r.duration_s(),
        }
    }
}

/// Legs flown one after another: leg k is sampled at `t − start_k` from its start time on.
/// Building one checks nothing about continuity between legs: place them so that each starts
/// where the previous one ends (e.g. a lemniscate centred at the take-off's end point).
#[derive(Debug, Clone, PartialEq)]
pub struct Sequence {
    legs: Vec<(f64, Reference)>,
}

impl Sequence {
    pub fn new(legs: Vec<(f64, Reference)>) -> Result<Self, TrajError> {
        let mut last = -1.0;
        for (start, _) in &legs {
            if !(start.is_finite() && *start >= 0.0 && *start > last) {
                return Err(TrajError::LegOrder);
            }
            last = *start;
        }
        if legs.is_empty() {
            return Err(TrajError::TooFewWaypoints(0));
        }
        Ok(Self { legs })
    }
}

impl Trajectory for Sequence {
    fn sample(&self, t_s: f64) -> TrajPoint {
        let idx = self.legs.partition_point(|(start, _)| *start <= t_s);
        let (start, leg) = match self.legs.get(idx.saturating_sub(1)) {
            Some((s, l)) => (*s, l),
            // unreachable: `new` refuses an empty sequence
            None => return TrajPoint::at_rest(Vector3::zeros(), 0.0),
        };
        leg.sample(t_s - start)
    }

    fn duration_s(&self) -> Option<f64> {
        let (start, leg) = self.legs.last()?;
        leg.duration_s().map(|d| start + d)
    }
}

//! From a streamed rigid body to a world-frame pose, and from frame ticks to times.
//!
//! * Pose: Motive Y-up (default) or Z-up to the world frame (z up), converted through
//!   [`crate::frames`] for the position *and* the orientation (DESIGN.md: bridges that
//!   convert only positions report a level vehicle as tilted 90°).
//! * Time: a pose is valid at camera **mid-exposure**, not when it was received. The
//!   server stamps three ticks of its high-resolution clock: mid-exposure, data received and
//!   transmit. System latency = (transmit − mid-exposure) / f, software latency =
//!   (transmit − data received) / f (what OptiTrack's SampleClient prints). The client maps
//!   mid-exposure onto the local clock as `arrival time − system latency`, the arrival being
//!   the kernel's receive stamp (`super::socket`), not the moment the datagram was read: the
//!   network transit on a mocap LAN (tens of µs) is the only part left out.

use nalgebra::{UnitQuaternion, Vector3};

use crate::frames::{UpAxis, motive_quat_from_xyzw, world_pos_from_motive, world_quat_from_motive};

use super::frame::{FrameSuffix, RigidBodyData};

/// A rigid body's pose in the world frame (z up), body FLU.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BodyPose {
    pub id: i32,
    pub pos_w_m: Vector3<f64>,
    pub q_w_flu: UnitQuaternion<f64>,
    pub tracking_valid: bool,
    pub mean_error_m: f64,
}

/// Why a streamed body has no usable pose.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum PoseError {
    #[error("rigid body {id}: position is not finite")]
    NonFinitePosition { id: i32 },
    #[error("rigid body {id}: orientation quaternion is not finite or has (near-)zero norm")]
    BadQuaternion { id: i32 },
}

/// Convert one streamed rigid body to the world frame. A body Motive lost (tracking not
/// valid) is still converted if its numbers are sane — Motive then repeats the last pose —
/// and carries `tracking_valid = false`; NaN or a zero quaternion is an error.
pub fn world_pose(rb: &RigidBodyData, up: UpAxis) -> Result<BodyPose, PoseError> {
    let p = rb.pos_m.map(f64::from);
    if !p.iter().all(|v| v.is_finite()) {
        return Err(PoseError::NonFinitePosition { id: rb.id });
    }
    let q_m = motive_quat_from_xyzw(rb.quat_xyzw).ok_or(PoseError::BadQuaternion { id: rb.id })?;
    Ok(BodyPose {
        id: rb.id,
        pos_w_m: world_pos_from_motive(Vector3::from(p), up),
        q_w_flu: world_quat_from_motive(&q_m, up),
        tracking_valid: rb.tracking_valid(),
        mean_error_m: f64::from(rb.mean_error_m),
    })
}

/// The frame's clock readings in seconds.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct FrameTiming {
    /// Camera mid-exposure on the server's high-resolution clock, seconds.
    pub mid_exposure_s: f64,
    /// Transmit − mid-exposure: from the cameras to the wire.
    pub system_latency_s: f64,
    /// Transmit − data received: Motive's own processing.
    pub software_latency_s: f64,
}

/// Timing from the suffix ticks and the server clock frequency (Hz). `None` if the
/// frequency is unknown or zero, or if the ticks run backwards (a corrupt frame).
pub fn frame_timing(s: &FrameSuffix, clock_hz: Option<u64>) -> Option<FrameTiming> {
    let hz = clock_hz.filter(|&f| f > 0)? as f64;
    let system = s.transmit_ticks.checked_sub(s.mid_exposure_ticks)?;
    let software = s.transmit_ticks.checked_sub(s.data_received_ticks)?;
    Some(FrameTiming {
        mid_exposure_s: s.mid_exposure_ticks as f64 / hz,
        system_latency_s: system as f64 / hz,
        software_latency_s: software as f64 / hz,
    })
}

/// Longest system latency (transmit − mid-exposure) taken at face value, s. Motive's is a
/// few milliseconds; a second is the companion's `mocap_lost` threshold, so nothing older
/// could be used anyway. A frame beyond it — or with transmit before mid-exposure — is one
/// that straddled a step of the Motive PC's clock (an NTP or operator `date` step between
/// exposure and transmit): its difference of ticks is the step, not a latency.
pub const MAX_SYSTEM_LATENCY_S: f64 = 1.0;

/// What a frame's ticks say about its latency.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum LatencyCheck {
    /// No server clock frequency (command channel blocked), or no ticks in the frame.
    Unknown,
    /// A latency Motive can have.
    Plausible(FrameTiming),
    /// Ticks running backwards, or a latency beyond [`MAX_SYSTEM_LATENCY_S`]: the server's
    /// clock was stepped inside this frame. The value is transmit − mid-exposure, s (negative
    /// when the ticks run backwards).
    Implausible { system_latency_s: f64 },
}

/// [`frame_timing`] with the plausibility check the client stamps frames by.
pub fn check_latency(s: &FrameSuffix, clock_hz: Option<u64>) -> LatencyCheck {
    let Some(hz) = clock_hz.filter(|&f| f > 0) else {
        return LatencyCheck::Unknown;
    };
    if s.mid_exposure_ticks == 0 && s.transmit_ticks == 0 {
        return LatencyCheck::Unknown;
    }
    match frame_timing(s, Some(hz)) {
        Some(t) if t.system_latency_s <= MAX_SYSTEM_LATENCY_S => LatencyCheck::Plausible(t),
        _ => LatencyCheck::Implausible {
            system_latency_s: (s.transmit_ticks as f64 - s.mid_exposure_ticks as f64) / hz as f64,
        },
    }
}

/// Why a configured body has no pose in a frame.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum BodyError {
    #[error("no rigid body named {name:?} in Motive's model definitions")]
    UnknownName { name: String },
    #[error("rigid body {name:?} (id {id}) is not in this frame")]
    NotStreamed { name: String, id: i32 },
    #[error(transparent)]
    Pose(#[from] PoseError),
}

/// What the flight code takes from one frame: the configured bodies in the world frame,
/// stamped at camera mid-exposure.
#[derive(Debug, Clone, PartialEq)]
pub struct MocapSample {
    pub frame_number: i32,
    /// Camera mid-exposure on the local clock (`None` without the server clock rate).
    pub capture: Option<crate::time::Stamp>,
    pub rx: crate::time::Stamp,
    /// When the datagram reached the socket, on the local clock (the read time where the
    /// platform gives no kernel stamp).
    pub arrival: crate::time::Stamp,
    pub system_latency_s: Option<f64>,
    /// `mocap.vehicle_body`.
    pub vehicle: Result<BodyPose, BodyError>,
    /// `mocap.target_body`, if configured.
    pub target: Option<Result<BodyPose, BodyError>>,
}

/// The pose of the body called `name` in `bodies`, via the model definitions' name → id map.
pub fn body_by_name(
    bodies: &[RigidBodyData],
    models: &super::model_def::ModelDefinitions,
    name: &str,
    up: UpAxis,
) -> Result<BodyPose, BodyError> {
    let id = models
        .rigid_body_id(name)
        .ok_or_else(|| BodyError::UnknownName { name: name.into() })?;
    let rb = bodies
        .iter()
        .find(|b| b.id == id)
        .ok_or_else(|| BodyError::NotStreamed {
            name: name.into(),
            id,
        })?;
    Ok(world_pose(rb, up)?)
}

#[cfg(test)]
mod latency_tests {
    use super::*;

    fn suffix(mid: u64, received: u64, transmit: u64) -> FrameSuffix {
        FrameSuffix {
            mid_exposure_ticks: mid,
            data_received_ticks: received,
            transmit_ticks: transmit,
            ..FrameSuffix::default()
        }
    }

    #[test]
    fn given_a_frame_straddling_a_step_of_the_motive_clock_then_its_latency_is_implausible() {
        let hz = Some(10_000_000);
        let t0 = 1_000_000_000_000u64;
        // Given: 8 ms of latency, nothing stepped.
        let ok = check_latency(&suffix(t0, t0 + 70_000, t0 + 80_000), hz);
        assert!(
            matches!(ok, LatencyCheck::Plausible(t) if (t.system_latency_s - 0.008).abs() < 1e-9),
            "{ok:?}"
        );
        // When the clock steps +1 h between exposure and transmit: 3600.008 s "latency".
        let hour = 3600 * 10_000_000u64;
        match check_latency(&suffix(t0, t0 + hour + 70_000, t0 + hour + 80_000), hz) {
            LatencyCheck::Implausible { system_latency_s } => {
                assert!(
                    (system_latency_s - 3600.008).abs() < 1e-6,
                    "{system_latency_s}"
                )
            }
            other => panic!("{other:?}"),
        }
        // …and −1 h: transmit an hour before mid-exposure.
        match check_latency(&suffix(t0, t0 - hour + 70_000, t0 - hour + 80_000), hz) {
            LatencyCheck::Implausible { system_latency_s } => {
                assert!(
                    (system_latency_s + 3599.992).abs() < 1e-6,
                    "{system_latency_s}"
                )
            }
            other => panic!("{other:?}"),
        }
        // No clock frequency or no ticks: unknown, not implausible.
        assert_eq!(
            check_latency(&suffix(t0, t0, t0 + 5), None),
            LatencyCheck::Unknown
        );
        assert_eq!(check_latency(&suffix(0, 0, 0), hz), LatencyCheck::Unknown);
        // Just inside the bound is still a latency (a slow Motive PC), just beyond is not.
        let b = (MAX_SYSTEM_LATENCY_S * 1e7) as u64;
        assert!(matches!(
            check_latency(&suffix(t0, t0, t0 + b), hz),
            LatencyCheck::Plausible(_)
        ));
        assert!(matches!(
            check_latency(&suffix(t0, t0, t0 + b + 1), hz),
            LatencyCheck::Implausible { .. }
        ));
    }
}

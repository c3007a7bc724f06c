//! What the companion sends to fly: attitude setpoints and the mocap pose for the EKF.
//!
//! * SET_ATTITUDE_TARGET (id 82): `q` is the attitude of body FRD in local NED, `[w, x, y, z]`;
//!   `thrust` is normalised 0..1 (PX4; ArduPilot only with GUID_OPTIONS bit 3, otherwise it
//!   is a climb rate — see [`super::link`]). Body rates are ignored (type_mask bits 1, 2, 4).
//!   The controller speaks world z-up / body FLU; the conversion is
//!   [`frames::ned_frd_quat_from_world_flu`] and nothing here flips an axis itself.
//! * ODOMETRY (id 331) for PX4 and VISION_POSITION_ESTIMATE (id 102) for ArduPilot (PX4 takes
//!   both): NED position, FRD attitude, capture-time stamp in µs, covariance as the 21-element
//!   upper triangle of the 6×6 pose covariance (x, y, z, roll, pitch, yaw), row-major, whose
//!   diagonal sits at indices 0, 6, 11, 15, 18, 20. Velocity is not measured by mocap: NaN, as
//!   the ODOMETRY spec asks for unknown fields.

use ::mavlink::dialects::ardupilotmega::{
    AttitudeTargetTypemask, MavEstimatorType, MavFrame, ODOMETRY_DATA, SET_ATTITUDE_TARGET_DATA,
    VISION_POSITION_ESTIMATE_DATA,
};
use nalgebra::{UnitQuaternion, Vector3};

use crate::frames::{self, EulerZyx};
use crate::time::Stamp;

/// Indices of the variances on the diagonal of a 21-element upper-triangular 6×6 covariance.
pub const COVARIANCE_DIAGONAL: [usize; 6] = [0, 6, 11, 15, 18, 20];

/// An attitude + thrust command in the controller's frames.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSetpoint {
    /// Body FLU → world (z up).
    pub q_w_flu: UnitQuaternion<f64>,
    /// Collective thrust as a fraction of the maximum, 0..=1.
    pub thrust_norm: f64,
}

#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum SetpointError {
    #[error("attitude setpoint quaternion is not finite: {0:?}")]
    NonFiniteAttitude([f64; 4]),
    #[error("normalised thrust {0} is outside 0..=1 (or not finite)")]
    ThrustOutOfRange(f64),
    #[error("vision pose is not finite (position {pos:?})")]
    NonFiniteVision { pos: [f64; 3] },
    #[error("vision variance {0} must be finite and > 0")]
    BadVariance(f64),
}

/// The SET_ATTITUDE_TARGET message for `sp`.
pub fn attitude_target(
    sp: &AttitudeSetpoint,
    target_system: u8,
    target_component: u8,
    time_boot_ms: u32,
) -> Result<SET_ATTITUDE_TARGET_DATA, SetpointError> {
    let q = sp.q_w_flu.quaternion();
    if !q.coords.iter().all(|c| c.is_finite()) {
        return Err(SetpointError::NonFiniteAttitude([q.w, q.i, q.j, q.k]));
    }
    if !(0.0..=1.0).contains(&sp.thrust_norm) {
        return Err(SetpointError::ThrustOutOfRange(sp.thrust_norm));
    }
    let q_ned_frd = frames::ned_frd_quat_from_world_flu(&sp.q_w_flu);
    Ok(SET_ATTITUDE_TARGET_DATA {
        time_boot_ms,
        q: frames::mavlink_quat_from_ned_frd(&q_ned_frd),
        body_roll_rate: 0.0,
        body_pitch_rate: 0.0,
        body_yaw_rate: 0.0,
        thrust: sp.thrust_norm as f32,
        target_system,
        target_component,
        type_mask: AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_ROLL_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_PITCH_RATE_IGNORE
            | AttitudeTargetTypemask::ATTITUDE_TARGET_TYPEMASK_BODY_YAW_RATE_IGNORE,
        thrust_body: [0.0; 3],
    })
}

/// One mocap pose to forward to the autopilot's estimator.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionPose {
    /// When the cameras saw it (mid-exposure), on the link's clock.
    pub capture: Stamp,
    pub pos_w_m: Vector3<f64>,
    pub q_w_flu: UnitQuaternion<f64>,
    /// Position variance per axis, m².
    pub pos_var_m2: f64,
    /// Attitude variance per axis, rad².
    pub att_var_rad2: f64,
    /// Incremented when the mocap frame jumps (re-calibration, tracking re-acquired).
    pub reset_counter: u8,
    /// 0..=100, −1 for "failed"; ODOMETRY only.
    pub quality_pct: i8,
}

impl VisionPose {
    fn check(&self) -> Result<(), SetpointError> {
        let q = self.q_w_flu.quaternion();
        if !self.pos_w_m.iter().all(|c| c.is_finite()) || !q.coords.iter().all(|c| c.is_finite()) {
            return Err(SetpointError::NonFiniteVision {
                pos: [self.pos_w_m.x, self.pos_w_m.y, self.pos_w_m.z],
            });
        }
        for v in [self.pos_var_m2, self.att_var_rad2] {
            if !(v.is_finite() && v > 0.0) {
                return Err(SetpointError::BadVariance(v));
            }
        }
        Ok(())
    }

    fn covariance(&self) -> [f32; 21] {
        let mut c = [0.0f32; 21];
        for (k, &i) in COVARIANCE_DIAGONAL.iter().enumerate() {
            c[i] = if k < 3 {
                self.pos_var_m2 as f32
            } else {
                self.att_var_rad2 as f32
            };
        }
        c
    }

    fn time_usec(&self) -> u64 {
        self.capture.ns / 1_000
    }
}

/// ODOMETRY (PX4's preferred vision input): pose in LOCAL_NED, body FRD, velocity unknown.
pub fn odometry(v: &VisionPose) -> Result<ODOMETRY_DATA, SetpointError> {
    v.check()?;
    let p = frames::ned_from_world(v.pos_w_m);
    let q = frames::ned_frd_quat_from_world_flu(&v.q_w_flu);
    let mut vel_cov = [0.0f32; 21];
    vel_cov[0] = f32::NAN;
    Ok(ODOMETRY_DATA {
        time_usec: v.time_usec(),
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        q: frames::mavlink_quat_from_ned_frd(&q),
        vx: f32::NAN,
        vy: f32::NAN,
        vz: f32::NAN,
        rollspeed: f32::NAN,
        pitchspeed: f32::NAN,
        yawspeed: f32::NAN,
        pose_covariance: v.covariance(),
        velocity_covariance: vel_cov,
        frame_id: MavFrame::MAV_FRAME_LOCAL_NED,
        child_frame_id: MavFrame::MAV_FRAME_BODY_FRD,
        reset_counter: v.reset_counter,
        // VISION, not MOCAP: PX4's receiver publishes MOCAP odometry to
        // `vehicle_mocap_odometry`, which EKF2 never reads; only UNKNOWN, NAIVE, VISION
        // and VIO reach `vehicle_visual_odometry`, the EKF's external-vision input (PX4
        // main, mavlink_receiver.cpp handle_message_odometry). Flown against real PX4:
        // with MOCAP the EKF had no position and arming was denied.
        estimator_type: MavEstimatorType::MAV_ESTIMATOR_TYPE_VISION,
        quality: v.quality_pct,
    })
}

/// VISION_POSITION_ESTIMATE: NED position and MAVLink (z-y-x, NED/FRD) Euler angles.
pub fn vision_position_estimate(
    v: &VisionPose,
) -> Result<VISION_POSITION_ESTIMATE_DATA, SetpointError> {
    v.check()?;
    let p = frames::ned_from_world(v.pos_w_m);
    let e = EulerZyx::from_world_flu(&v.q_w_flu);
    Ok(VISION_POSITION_ESTIMATE_DATA {
        usec: v.time_usec(),
        x: p.x as f32,
        y: p.y as f32,
        z: p.z as f32,
        roll: e.roll_rad as f32,
        pitch: e.pitch_rad as f32,
        yaw: e.yaw_rad as f32,
        covariance: v.covariance(),
        reset_counter: v.reset_counter,
    })
}

/// Decimates a mocap stream (120 Hz from Motive) to the rate forwarded to the EKF, keyed on
/// capture time so the output rate does not depend on arrival jitter. A phase accumulator
/// keeps the average rate at `rate_hz` even when it does not divide the input rate.
#[derive(Debug, Clone)]
pub struct VisionDecimator {
    period_ns: u64,
    next_due_ns: Option<u64>,
}

impl VisionDecimator {
    pub fn new(rate_hz: f64) -> Self {
        let period_ns = if rate_hz.is_finite() && rate_hz > 0.0 {
            (1e9 / rate_hz) as u64
        } else {
            0
        };
        Self {
            period_ns,
            next_due_ns: None,
        }
    }

    /// Whether the sample captured at `capture` should be sent.
    pub fn admit(&mut self, capture: Stamp) -> bool {
        let t = capture.ns;
        match self.next_due_ns {
            Some(due) if t < due => false,
            Some(due) if t < due + self.period_ns => {
                self.next_due_ns = Some(due + self.period_ns);
                true
            }
            // First sample, or a gap longer than one period: restart the phase.
            _ => {
                self.next_due_ns = Some(t + self.period_ns);
                true
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frames::EulerZxy;

    #[test]
    fn rejects_bad_setpoints() {
        let sp = AttitudeSetpoint {
            q_w_flu: UnitQuaternion::identity(),
            thrust_norm: 1.2,
        };
        assert_eq!(
            attitude_target(&sp, 1, 1, 0),
            Err(SetpointError::ThrustOutOfRange(1.2))
        );
        let nan = AttitudeSetpoint {
            q_w_flu: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(f64::NAN, 0., 0., 0.)),
            thrust_norm: 0.5,
        };
        assert!(matches!(
            attitude_target(&nan, 1, 1, 0),
            Err(SetpointError::NonFiniteAttitude(_))
        ));
        let ok = attitude_target(
            &AttitudeSetpoint {
                q_w_flu: UnitQuaternion::identity(),
                thrust_norm: 0.5,
            },
            1,
            1,
            7,
        )
        .unwrap();
        // Level, facing x_W = north: the identity quaternion in NED/FRD too.
        assert_eq!(ok.q, [1.0, 0.0, 0.0, 0.0]);
        assert_eq!(ok.thrust, 0.5);
        assert_eq!(ok.type_mask.bits(), 7);
    }

    #[test]
    fn vision_pose_is_ned_with_diagonal_covariance() {
        let v = VisionPose {
            capture: Stamp { ns: 12_345_678_000 },
            pos_w_m: Vector3::new(1.0, 2.0, 3.0),
            q_w_flu: EulerZxy::new(0.0, 0.0, std::f64::consts::FRAC_PI_2).to_quaternion(),
            pos_var_m2: 1e-4,
            att_var_rad2: 1e-3,
            reset_counter: 2,
            quality_pct: 100,
        };
        let o = odometry(&v).unwrap();
        assert_eq!((o.x, o.y, o.z), (1.0, -2.0, -3.0));
        assert_eq!(o.time_usec, 12_345_678);
        assert_eq!(o.pose_covariance[0], 1e-4);
        assert_eq!(o.pose_covariance[20], 1e-3);
        assert_eq!(o.pose_covariance[1], 0.0);
        assert!(o.vx.is_nan() && o.velocity_covariance[0].is_nan());
        let e = vision_position_estimate(&v).unwrap();
        assert_eq!((e.x, e.y, e.z), (1.0, -2.0, -3.0));
        // +90° yaw about world z-up (towards +y_W, i.e. west of x_W = north) is NED yaw −90°.
        assert!((f64::from(e.yaw) + std::f64::consts::FRAC_PI_2).abs() < 1e-6);
        let bad = VisionPose {
            pos_var_m2: 0.0,
            ..v
        };
        assert_eq!(odometry(&bad), Err(SetpointError::BadVariance(0.0)));
    }

    #[test]
    fn decimator_keeps_the_average_rate() {
        let mut d = VisionDecimator::new(50.0);
        // 120 Hz for 10 s.
        let sent = (0..1200)
            .filter(|k| d.admit(Stamp::from_secs_f64(f64::from(*k) / 120.0)))
            .count();
        assert!((499..=501).contains(&sent), "{sent}");
        let mut d = VisionDecimator::new(30.0);
        let sent = (0..1200)
            .filter(|k| d.admit(Stamp::from_secs_f64(f64::from(*k) / 120.0)))
            .count();
        assert!((299..=301).contains(&sent), "{sent}");
    }
}

//! What the autopilot's EKF is told about the mocap pose: PX4 fuses it from ODOMETRY,
//! ArduPilot from VISION_POSITION_ESTIMATE (`io::mavlink::Link::send_vision`). An EKF that
//! fuses a stale or wrong pose as if it were fresh and exact corrupts the autopilot's own
//! estimate, and with it every failsafe that lands on it; so:
//!
//! * **Age.** A pose older than `autopilot.vision_max_age_ms` (now − camera mid-exposure) is
//!   never forwarded, and counted.
//! * **Time base.** The stamp is the camera mid-exposure on the companion's flight clock. PX4
//!   maps it to its own time through TIMESYNC, which the link answers with the same clock
//!   (`Link`'s TIMESYNC handler), so `EKF2_EV_DELAY` is only what is left: ≈ 0. ArduPilot
//!   maps companion stamps onto its clock by the smallest offset it sees (its jitter
//!   correction treats the least-delayed message as sent the moment it arrived), so with
//!   mid-exposure stamps `VISO_DELAY_MS` is the usual mid-exposure → arrival latency: Motive's
//!   system latency plus the link (`hw/ardupilot.parm`: 10 ms).
//! * **Covariance** from Motive's mean marker error: σ_pos = max(mean error, 1 mm) per axis;
//!   σ_att = max(σ_pos / 0.1 m, 0.01 rad) (the markers of an F450-class vehicle spread over
//!   about 10 cm, so a marker error of e tilts the fitted body by about e / 0.1 m).
//! * **Quality** from tracking validity: 100 while Motive tracks the body. When it does not
//!   (it then repeats the last pose), PX4 is sent the pose with quality −1 ("failed"), which
//!   EKF2 rejects, and ArduPilot, whose message has no quality, is sent nothing.
//! * **Reset counter** increments when the pose jumps — tracking re-acquired after a loss,
//!   or a step farther than [`JUMP_M`] plus [`MAX_SPEED_M_S`] × Δt between two forwarded
//!   poses (a re-calibration, a rigid body re-fitted to other markers) — so the EKF resets
//!   its position states instead of rejecting the new pose as an outlier.
//!
//! Pure: samples and `now` in, the pose to send (or nothing) out.

use nalgebra::{UnitQuaternion, Vector3};

use crate::io::mavlink::{VisionDecimator, VisionPose};
use crate::time::Stamp;

/// A position step beyond this (plus [`MAX_SPEED_M_S`] × Δt) is a jump, m.
pub const JUMP_M: f64 = 0.05;
/// Faster than this the vehicle does not fly under mocap, m/s.
pub const MAX_SPEED_M_S: f64 = 5.0;
/// Floor of the position standard deviation, m (Motive reports sub-millimetre errors that
/// the rigid-body fit and the mount do not reach).
pub const MIN_POS_SIGMA_M: f64 = 0.001;
/// Floor of the attitude standard deviation, rad.
pub const MIN_ATT_SIGMA_RAD: f64 = 0.01;
/// Marker spread that turns a marker error into an attitude error, m.
const MARKER_SPREAD_M: f64 = 0.1;

/// One vehicle pose as Motive gave it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct VisionSample {
    /// Camera mid-exposure on the flight clock.
    pub capture: Stamp,
    pub pos_w_m: Vector3<f64>,
    pub q_w_flu: UnitQuaternion<f64>,
    pub tracking_valid: bool,
    /// Motive's mean marker error for the body, m.
    pub mean_error_m: f64,
}

/// Counters of what was not forwarded.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct VisionCounts {
    pub sent: u64,
    /// Older than `vision_max_age_ms`.
    pub too_old: u64,
    /// Tracking lost (sent as failed to PX4, not at all to ArduPilot).
    pub untracked: u64,
    pub resets: u64,
}

/// See the module docs.
#[derive(Debug, Clone)]
pub struct VisionForwarder {
    decimator: VisionDecimator,
    max_age_s: f64,
    /// Send untracked poses flagged as failed (PX4's ODOMETRY has a quality field).
    send_failed: bool,
    reset_counter: u8,
    last_valid: Option<(Stamp, Vector3<f64>)>,
    lost_since_last: bool,
    counts: VisionCounts,
}

impl VisionForwarder {
    pub fn new(rate_hz: f64, max_age_ms: f64, send_failed: bool) -> Self {
        Self {
            decimator: VisionDecimator::new(rate_hz),
            max_age_s: max_age_ms * 1e-3,
            send_failed,
            reset_counter: 0,
            last_valid: None,
            lost_since_last: false,
            counts: VisionCounts::default(),
        }
    }

    pub fn counts(&self) -> VisionCounts {
        self.counts
    }

    /// The pose to forward for sample `s` at `now`, if any.
    pub fn offer(&mut self, now: Stamp, s: &VisionSample) -> Option<VisionPose> {
        if !s.tracking_valid {
            self.lost_since_last = true;
            self.counts.untracked += 1;
        }
        if now.secs_since(s.capture) > self.max_age_s {
            self.counts.too_old += 1;
            return None;
        }
        if !s.tracking_valid && !self.send_failed {
            return None;
        }
        if !self.decimator.admit(s.capture) {
            return None;
        }
        if s.tracking_valid {
            let jumped = self.last_valid.is_some_and(|(t, p)| {
                let dt = s.capture.secs_since(t).max(0.0);
                (s.pos_w_m - p).norm() > JUMP_M + MAX_SPEED_M_S * dt
            });
            if jumped || (self.lost_since_last && self.last_valid.is_some()) {
                self.reset_counter = self.reset_counter.wrapping_add(1);
                self.counts.resets += 1;
            }
            self.lost_since_last = false;
            self.last_valid = Some((s.capture, s.pos_w_m));
        }
        let sigma_pos = s.mean_error_m.max(MIN_POS_SIGMA_M);
        let sigma_att = (sigma_pos / MARKER_SPREAD_M).max(MIN_ATT_SIGMA_RAD);
        self.counts.sent += 1;
        Some(VisionPose {
            capture: s.capture,
            pos_w_m: s.pos_w_m,
            q_w_flu: s.q_w_flu,
            pos_var_m2: sigma_pos * sigma_pos,
            att_var_rad2: sigma_att * sigma_att,
            reset_counter: self.reset_counter,
            quality_pct: if s.tracking_valid { 100 } else { -1 },
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn at(s: f64) -> Stamp {
        Stamp::from_secs_f64(s)
    }

    fn sample(t: f64, x: f64, valid: bool) -> VisionSample {
        VisionSample {
            capture: at(t),
            pos_w_m: Vector3::new(x, 0.0, 1.0),
            q_w_flu: UnitQuaternion::identity(),
            tracking_valid: valid,
            mean_error_m: 0.0004,
        }
    }

    #[test]
    fn given_a_pose_older_than_the_limit_then_it_is_never_forwarded() {
        let mut v = VisionForwarder::new(50.0, 50.0, true);
        // 49 ms old: sent. 51 ms old: not, and counted.
        assert!(v.offer(at(1.049), &sample(1.0, 0.0, true)).is_some());
        assert!(v.offer(at(1.091), &sample(1.04, 0.0, true)).is_none());
        assert_eq!(v.counts().too_old, 1);
        // The 8–12 s old frames of the duplicated-stream flight: never.
        assert!(v.offer(at(20.0), &sample(10.0, 0.0, true)).is_none());
        assert_eq!(v.counts().too_old, 2);
    }

    #[test]
    fn given_tracking_lost_then_px4_hears_failed_and_ardupilot_nothing() {
        let mut px4 = VisionForwarder::new(50.0, 50.0, true);
        let p = px4.offer(at(1.001), &sample(1.0, 0.0, false)).unwrap();
        assert_eq!(p.quality_pct, -1);
        let mut ap = VisionForwarder::new(50.0, 50.0, false);
        assert!(ap.offer(at(1.001), &sample(1.0, 0.0, false)).is_none());
        assert_eq!(ap.counts().untracked, 1);
        let ok = ap.offer(at(1.021), &sample(1.02, 0.0, true)).unwrap();
        assert_eq!(ok.quality_pct, 100);
    }

    #[test]
    fn given_a_jump_or_a_reacquisition_then_the_reset_counter_increments() {
        let mut v = VisionForwarder::new(50.0, 50.0, false);
        let r = |v: &mut VisionForwarder, t: f64, x: f64, ok: bool| {
            v.offer(at(t + 0.001), &sample(t, x, ok))
                .map(|p| p.reset_counter)
        };
        assert_eq!(r(&mut v, 1.00, 0.0, true), Some(0));
        // Flying at 1 m/s: 2 cm in 20 ms is no jump.
        assert_eq!(r(&mut v, 1.02, 0.02, true), Some(0));
        // 30 cm in 20 ms: a jump.
        assert_eq!(r(&mut v, 1.04, 0.32, true), Some(1));
        assert_eq!(r(&mut v, 1.06, 0.33, true), Some(1));
        // Lost, then re-acquired where it was: a reset all the same (the EKF has drifted).
        assert_eq!(r(&mut v, 1.08, 0.33, false), None);
        assert_eq!(r(&mut v, 1.10, 0.33, true), Some(2));
        assert_eq!(v.counts().resets, 2);
    }

    #[test]
    fn given_a_larger_marker_error_then_the_covariance_grows() {
        let mut v = VisionForwarder::new(50.0, 50.0, false);
        let small = v.offer(at(1.001), &sample(1.0, 0.0, true)).unwrap();
        // Motive's sub-mm error: the 1 mm / 0.01 rad floors.
        assert!((small.pos_var_m2 - 1e-6).abs() < 1e-12);
        assert!((small.att_var_rad2 - 1e-4).abs() < 1e-10);
        let mut s = sample(1.02, 0.0, true);
        s.mean_error_m = 0.004;
        let big = v.offer(at(1.021), &s).unwrap();
        assert!(
            (big.pos_var_m2 - 1.6e-5).abs() < 1e-12,
            "{}",
            big.pos_var_m2
        );
        assert!(
            (big.att_var_rad2 - 1.6e-3).abs() < 1e-9,
            "{}",
            big.att_var_rad2
        );
    }

    #[test]
    fn given_a_120_hz_stream_then_it_is_decimated_to_the_vision_rate() {
        let mut v = VisionForwarder::new(50.0, 50.0, false);
        let sent = (0..120)
            .filter(|i| {
                let t = f64::from(*i) / 120.0;
                v.offer(at(t + 0.005), &sample(t, 0.0, true)).is_some()
            })
            .count();
        assert!((49..=51).contains(&sent), "{sent} per second");
    }
}

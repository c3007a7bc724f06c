//! Safety shield between the DDPG policy and the servos (issue #8; the paper has none: its
//! actor's tanh output is simply scaled to the joints, Sec. III-B).
//!
//! Every tick the shield takes what the policy proposed — set-points, or the error that
//! replaced them — plus the measured joint angles and `dt`, and returns the goal to send:
//!
//! 1. **Fallback.** On a policy error or a non-finite set-point, hold the current pose (the
//!    measured angles, clamped into the limits) and report a [`Fallback`]. If the measured
//!    angles are not finite either, hold the last goal sent; with no goal ever sent, return
//!    no goal at all (`None`: the servos keep the one they have, which is finite).
//! 2. **Angle limits.** Clamp each joint into `[min_rad, max_rad]`.
//! 3. **Rate limit.** Move at most `max_rate_rad_s · dt` from the last goal (from the
//!    measured pose for the first goal). `dt` is clamped to `[0, MAX_DT_S]`, and a
//!    non-finite `dt` counts as 0: after a pause the arm does not get one huge step.
//!
//! So a goal leaving the shield is always finite and within the limits. Events are returned,
//! not logged: the caller counts them, logs them and lets the guards escalate (for example
//! on [`Shield::consecutive_fallbacks`]).

use super::policy::PolicyError;
use super::spec::JointLimitsSpec;

/// Longest `dt` the rate limit accepts, s (a late tick moves as if it were this long).
pub const MAX_DT_S: f64 = 0.1;

/// Angle and rate limits for the two joints.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ShieldLimits {
    pub min_rad: [f64; 2],
    pub max_rad: [f64; 2],
    pub max_rate_rad_s: f64,
}

/// Limits that cannot be used.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ShieldError {
    #[error("shield joint {joint} limits {min_rad}..={max_rad} rad: need finite min < max")]
    Angle {
        joint: usize,
        min_rad: f64,
        max_rad: f64,
    },
    #[error("shield rate limit {0} rad/s: need a finite value > 0")]
    Rate(f64),
    #[error("the config's and the policy's joint ranges do not overlap for joint {joint}")]
    Disjoint { joint: usize },
}

impl ShieldLimits {
    pub fn new(
        min_rad: [f64; 2],
        max_rad: [f64; 2],
        max_rate_rad_s: f64,
    ) -> Result<Self, ShieldError> {
        for j in 0..2 {
            if !(min_rad[j].is_finite() && max_rad[j].is_finite() && min_rad[j] < max_rad[j]) {
                return Err(ShieldError::Angle {
                    joint: j + 1,
                    min_rad: min_rad[j],
                    max_rad: max_rad[j],
                });
            }
        }
        if !(max_rate_rad_s.is_finite() && max_rate_rad_s > 0.0) {
            return Err(ShieldError::Rate(max_rate_rad_s));
        }
        Ok(Self {
            min_rad,
            max_rad,
            max_rate_rad_s,
        })
    }

    /// `arm.joint1/2.min_rad/max_rad` and `arm.shield_max_rate_rad_s`.
    pub fn from_arm_config(arm: &crate::config::ArmConfig) -> Result<Self, ShieldError> {
        Self::new(
            [arm.joint1.min_rad, arm.joint2.min_rad],
            [arm.joint1.max_rad, arm.joint2.max_rad],
            arm.shield_max_rate_rad_s,
        )
    }

    /// The tighter of these limits and a policy spec's joint limits.
    pub fn intersect(&self, spec: &JointLimitsSpec) -> Result<Self, ShieldError> {
        let mut out = *self;
        for j in 0..2 {
            out.min_rad[j] = out.min_rad[j].max(spec.min_rad[j]);
            out.max_rad[j] = out.max_rad[j].min(spec.max_rad[j]);
            // partial_cmp, not `>=`: NaN in the spec must not slip through.
            if out.min_rad[j].partial_cmp(&out.max_rad[j]) != Some(std::cmp::Ordering::Less) {
                return Err(ShieldError::Disjoint { joint: j + 1 });
            }
        }
        Ok(out)
    }

    fn clamp(&self, q: [f64; 2]) -> ([f64; 2], [bool; 2]) {
        let mut out = q;
        let mut hit = [false; 2];
        for j in 0..2 {
            out[j] = q[j].clamp(self.min_rad[j], self.max_rad[j]);
            hit[j] = out[j] != q[j];
        }
        (out, hit)
    }
}

/// Why the shield held the pose instead of following the policy.
#[derive(Debug, Clone, PartialEq)]
pub enum Fallback {
    /// The policy returned an error (the message is the error's).
    PolicyError { message: String },
    /// The policy returned set-points that are not finite.
    NonFinite { setpoint_rad: [f64; 2] },
}

/// What the shield did this tick.
#[derive(Debug, Clone, PartialEq)]
pub struct ShieldOutput {
    /// The goal to send, rad: finite and within the limits; `None` only when there is
    /// nothing safe to send (see the module docs) — then send nothing.
    pub goal_rad: Option<[f64; 2]>,
    /// Set when the policy was not followed.
    pub fallback: Option<Fallback>,
    /// Joints whose set-point was clamped into the angle limits.
    pub angle_clamped: [bool; 2],
    /// Joints whose step was cut by the rate limit.
    pub rate_limited: [bool; 2],
}

/// The shield's state: the last goal it let through.
#[derive(Debug, Clone)]
pub struct Shield {
    limits: ShieldLimits,
    last_goal: Option<[f64; 2]>,
    consecutive_fallbacks: u32,
}

fn finite2(q: [f64; 2]) -> bool {
    q[0].is_finite() && q[1].is_finite()
}

impl Shield {
    pub fn new(limits: ShieldLimits) -> Self {
        Self {
            limits,
            last_goal: None,
            consecutive_fallbacks: 0,
        }
    }

    pub fn limits(&self) -> &ShieldLimits {
        &self.limits
    }

    /// The last goal let through, if any.
    pub fn last_goal(&self) -> Option<[f64; 2]> {
        self.last_goal
    }

    /// Ticks in a row that fell back (0 after any tick that followed the policy).
    pub fn consecutive_fallbacks(&self) -> u32 {
        self.consecutive_fallbacks
    }

    /// Forgets the last goal (after the servos were re-enabled or moved by hand).
    pub fn reset(&mut self) {
        self.last_goal = None;
        self.consecutive_fallbacks = 0;
    }

    /// Holds the measured pose if it is usable, else the last goal, else sends nothing.
    fn hold(&mut self, fallback: Fallback, measured_rad: [f64; 2]) -> ShieldOutput {
        self.consecutive_fallbacks = self.consecutive_fallbacks.saturating_add(1);
        let (goal, angle_clamped) = if finite2(measured_rad) {
            let (g, hit) = self.limits.clamp(measured_rad);
            (Some(g), hit)
        } else {
            (self.last_goal, [false; 2])
        };
        if goal.is_some() {
            self.last_goal = goal;
        }
        ShieldOutput {
            goal_rad: goal,
            fallback: Some(fallback),
            angle_clamped,
            rate_limited: [false; 2],
        }
    }

    /// One tick: `proposal` is what [`super::policy::ArmPolicy::act`] returned, `measured_rad`
    /// the joint angles now, `dt_s` the time since the previous tick.
    pub fn step(
        &mut self,
        proposal: Result<[f64; 2], &PolicyError>,
        measured_rad: [f64; 2],
        dt_s: f64,
    ) -> ShieldOutput {
        let q = match proposal {
            Ok(q) if finite2(q) => q,
            Ok(q) => return self.hold(Fallback::NonFinite { setpoint_rad: q }, measured_rad),
            Err(e) => {
                let message = e.to_string();
                return self.hold(Fallback::PolicyError { message }, measured_rad);
            }
        };
        self.consecutive_fallbacks = 0;
        let (target, angle_clamped) = self.limits.clamp(q);
        let from = self
            .last_goal
            .or_else(|| finite2(measured_rad).then(|| self.limits.clamp(measured_rad).0));
        let dt = if dt_s.is_finite() {
            dt_s.clamp(0.0, MAX_DT_S)
        } else {
            0.0
        };
        let max_step = self.limits.max_rate_rad_s * dt;
        let mut goal = target;
        let mut rate_limited = [false; 2];
        if let Some(from) = from {
            for j in 0..2 {
                let step = target[j] - from[j];
                if step.abs() > max_step {
                    goal[j] = from[j] + max_step.copysign(step);
                    rate_limited[j] = true;
                }
            }
        }
        self.last_goal = Some(goal);
        ShieldOutput {
            goal_rad: Some(goal),
            fallback: None,
            angle_clamped,
            rate_limited,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::arm::observation::{Observation, ObservationKind};
    use crate::arm::onnx;
    use crate::arm::policy::ArmPolicy;
    use crate::arm::spec::{sha256_hex, tests::example};

    fn shield() -> Shield {
        Shield::new(ShieldLimits::new([3.15, -2.6], [6.25, 2.6], 3.0).unwrap())
    }

    const HANGING: [f64; 2] = [4.71, 0.0];

    #[test]
    fn given_a_small_step_inside_the_limits_then_it_passes_unchanged() {
        let mut s = shield();
        let out = s.step(Ok([4.75, 0.02]), HANGING, 0.02);
        assert_eq!(out.goal_rad, Some([4.75, 0.02]));
        assert_eq!(out.fallback, None);
        assert_eq!(
            (out.angle_clamped, out.rate_limited),
            ([false; 2], [false; 2])
        );
    }

    #[test]
    fn given_a_jump_then_the_rate_limit_cuts_it_to_rate_times_dt() {
        let mut s = shield();
        // From the measured pose for the first goal: 3 rad/s · 0.02 s = 0.06 rad.
        let out = s.step(Ok([5.71, -1.0]), HANGING, 0.02);
        let g = out.goal_rad.unwrap();
        assert!(
            (g[0] - 4.77).abs() < 1e-12 && (g[1] + 0.06).abs() < 1e-12,
            "{g:?}"
        );
        assert_eq!(out.rate_limited, [true, true]);
        // Then from the last goal, not from the (lagging) measurement.
        let g2 = s.step(Ok([5.71, -1.0]), HANGING, 0.02).goal_rad.unwrap();
        assert!((g2[0] - 4.83).abs() < 1e-12, "{g2:?}");
        // A long pause does not buy a long step; a NaN dt buys none.
        let g3 = s.step(Ok([5.71, -1.0]), HANGING, 5.0).goal_rad.unwrap();
        assert!((g3[0] - (4.83 + 0.3)).abs() < 1e-12, "{g3:?}");
        let g4 = s
            .step(Ok([5.71, -1.0]), HANGING, f64::NAN)
            .goal_rad
            .unwrap();
        assert_eq!(g4, g3);
    }

    #[test]
    fn given_a_set_point_past_a_limit_then_it_is_clamped() {
        let mut s = shield();
        s.step(Ok([6.2, 2.55]), [6.2, 2.55], 0.02);
        let out = s.step(Ok([7.0, 2.61]), [6.2, 2.55], 0.02);
        assert_eq!(out.goal_rad, Some([6.25, 2.6]));
        assert_eq!(out.angle_clamped, [true, true]);
    }

    #[test]
    fn given_a_non_finite_set_point_then_the_shield_holds_the_measured_pose() {
        let mut s = shield();
        s.step(Ok([4.75, 0.0]), HANGING, 0.02);
        let out = s.step(Ok([f64::NAN, 0.1]), [4.73, 0.01], 0.02);
        assert_eq!(out.goal_rad, Some([4.73, 0.01]));
        assert!(matches!(out.fallback, Some(Fallback::NonFinite { .. })));
        let out = s.step(Ok([0.0, f64::INFINITY]), [4.73, 0.01], 0.02);
        assert!(out.fallback.is_some());
        assert_eq!(s.consecutive_fallbacks(), 2);
        // The next good output resumes, rate-limited from the held pose.
        let out = s.step(Ok([4.9, 0.01]), [4.73, 0.01], 0.02);
        assert_eq!(out.fallback, None);
        assert!((out.goal_rad.unwrap()[0] - 4.79).abs() < 1e-12);
        assert_eq!(s.consecutive_fallbacks(), 0);
    }

    #[test]
    fn given_nan_everywhere_then_no_goal_is_non_finite() {
        let mut s = shield();
        // No goal ever sent and no usable measurement: nothing to send.
        let out = s.step(Ok([f64::NAN; 2]), [f64::NAN; 2], 0.02);
        assert_eq!(out.goal_rad, None);
        // With a goal sent before, that goal is held.
        s.step(Ok(HANGING), HANGING, 0.02);
        let out = s.step(Ok([f64::NAN; 2]), [f64::NAN, 0.0], 0.02);
        assert_eq!(out.goal_rad, Some(HANGING));
        // A good set-point with a NaN measurement still moves from the last goal.
        let out = s.step(Ok([4.72, 0.0]), [f64::NAN; 2], 0.02);
        assert_eq!(out.goal_rad, Some([4.72, 0.0]));
    }

    #[test]
    fn given_a_policy_whose_weights_are_nan_then_the_shield_falls_back() {
        let mut layers = onnx::random_mlp(&[7, 16, 2], 4);
        for w in &mut layers[0].0.weight {
            *w = f32::NAN;
        }
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let spec = example(sha256_hex(&bytes));
        let mut policy =
            ArmPolicy::from_bytes(&bytes, spec, std::path::Path::new("nan.onnx")).unwrap();
        let obs = Observation::from_slice(ObservationKind::Paper, &[0.1; 7]).unwrap();
        let mut s = shield();
        let proposal = policy.act(&obs, [0.0; 2]);
        let out = s.step(proposal.as_ref().copied(), HANGING, 0.02);
        assert_eq!(out.goal_rad, Some(HANGING));
        match out.fallback {
            Some(Fallback::PolicyError { message }) => {
                assert!(message.contains("not two finite"), "{message}")
            }
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn given_a_measurement_outside_the_limits_when_holding_then_the_hold_is_clamped() {
        let mut s = shield();
        let out = s.step(Ok([f64::NAN; 2]), [7.0, 0.0], 0.02);
        assert_eq!(out.goal_rad, Some([6.25, 0.0]));
        assert_eq!(out.angle_clamped, [true, false]);
    }

    #[test]
    fn limits_are_validated_and_intersected_with_the_spec() {
        assert!(matches!(
            ShieldLimits::new([1.0, 0.0], [0.5, 1.0], 1.0),
            Err(ShieldError::Angle { joint: 1, .. })
        ));
        assert!(matches!(
            ShieldLimits::new([0.0; 2], [1.0; 2], f64::NAN),
            Err(ShieldError::Rate(_))
        ));
        let cfg = ShieldLimits::from_arm_config(&crate::config::ArmConfig::default()).unwrap();
        assert_eq!(cfg.max_rate_rad_s, 3.0);
        let narrow = JointLimitsSpec {
            min_rad: [4.0, -3.0],
            max_rad: [5.0, 1.0],
        };
        let both = cfg.intersect(&narrow).unwrap();
        assert_eq!((both.min_rad, both.max_rad), ([4.0, -2.6], [5.0, 1.0]));
        let apart = JointLimitsSpec {
            min_rad: [0.0, -1.0],
            max_rad: [1.0, 1.0],
        };
        assert_eq!(
            cfg.intersect(&apart),
            Err(ShieldError::Disjoint { joint: 1 })
        );
    }
}

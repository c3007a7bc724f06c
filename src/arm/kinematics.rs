//! Forward and inverse kinematics of the 2-DoF planar arm (paper Sec. II-A, Fig. 1).
//!
//! # Convention
//!
//! Both joints rotate about the body y axis, so the arm moves in the body x–z plane and
//! `y_e = 0` (paper Sec. II-A). Positions are in the body frame (FLU: x forward, z up),
//! relative to the shoulder joint (add `vehicle.arm_mount_b_m` for the body origin):
//!
//! ```text
//! x₁ = l₁ cos η₁                    z₁ = l₁ sin η₁                     (elbow)
//! x_e = l₁ cos η₁ + l₂ cos(η₁+η₂)   z_e = l₁ sin η₁ + l₂ sin(η₁+η₂)    (end effector)
//! ```
//!
//! - η₁ is the angle of link 1 measured from +x_b toward +z_b; η₂ is link 2 relative to
//!   link 1, in the same sense. So η₁ = 3π/2 ≈ 4.71 rad points link 1 straight down
//!   (the paper's η₁(0) = 4.71, η₂(0) = 0: the arm hanging), and η₁ = 2π points it forward.
//! - Measured from +x toward +z is a right-handed rotation about **−y_b** (FLU), i.e. about
//!   +y of the FRD body frame — the sense of a nose-up pitch. A right-handed rotation about
//!   +y_FLU would turn +x toward −z, and then "4.71 = hanging down" would force the arm to
//!   swing *backward* as η₁ grows.
//!
//! Why this sign: with it, the paper's test trajectory η₁d(t) = 4.71 + 0.0175 t,
//! η₂d(t) = 0.0175 t (Sec. IV-A, t = 0…35 s) lifts the hanging arm *forward*: at t = 35 s
//! η₁ = 5.32 rad (link 1 31° forward of straight down) and the end effector is at
//! x_e ≈ +0.17 m, z_e ≈ −0.14 m — in front of and below the vehicle, where the object to be
//! grasped is (the reward (16) and the observation ξ use x_e, z_e in Σ_B). It is also the
//! textbook planar-manipulator form that the paper says the arm is ("as a planar
//! manipulator"), so 4.71 rad = 3π/2 reads as "down" with no extra offset.

use std::f64::consts::{PI, TAU};

/// Joint angles in the paper's convention, radians.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct JointAngles {
    /// Shoulder η₁: link 1 from +x_b toward +z_b (4.71 = hanging down).
    pub eta1_rad: f64,
    /// Elbow η₂: link 2 relative to link 1 (0 = straight).
    pub eta2_rad: f64,
}

impl JointAngles {
    /// The paper's initial pose: hanging straight down.
    pub const HANGING: JointAngles = JointAngles {
        eta1_rad: 1.5 * PI,
        eta2_rad: 0.0,
    };

    pub fn new(eta1_rad: f64, eta2_rad: f64) -> Self {
        Self { eta1_rad, eta2_rad }
    }

    pub fn to_array(self) -> [f64; 2] {
        [self.eta1_rad, self.eta2_rad]
    }
}

/// Elbow and end-effector positions in the body x–z plane relative to the shoulder, metres.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct ArmPose {
    /// Elbow (end of link 1): the paper's (x₁, z₁).
    pub elbow_xz_m: [f64; 2],
    /// End effector: the paper's (x_e, z_e).
    pub ee_xz_m: [f64; 2],
}

/// Which of the two inverse-kinematics solutions to take: the sign of η₂.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ElbowBranch {
    /// η₂ ∈ [0, π]: link 2 turns from link 1 toward increasing angle.
    Positive,
    /// η₂ ∈ [−π, 0].
    Negative,
}

/// Why a target has no joint solution.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum IkError {
    #[error("target ({x_m}, {z_m}) m is not a finite position")]
    NonFinite { x_m: f64, z_m: f64 },
    #[error(
        "target at {distance_m:.4} m from the shoulder is out of reach: the arm spans {min_m:.4}..={max_m:.4} m"
    )]
    Unreachable {
        distance_m: f64,
        min_m: f64,
        max_m: f64,
    },
    /// On the shoulder axis (possible only when l₁ = l₂): every η₁ is a solution.
    #[error("target is on the shoulder axis: the shoulder angle is undetermined")]
    Singular,
}

/// Link lengths l₁, l₂.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmGeometry {
    pub link1_m: f64,
    pub link2_m: f64,
}

/// Targets this close outside the reach (rounding in FK∘IK) are pulled onto the boundary.
const REACH_EPS_M: f64 = 1e-9;

impl ArmGeometry {
    pub fn new(link1_m: f64, link2_m: f64) -> Self {
        Self { link1_m, link2_m }
    }

    /// From the vehicle config (`vehicle.link1_m`, `vehicle.link2_m`).
    pub fn from_vehicle(v: &crate::config::VehicleConfig) -> Self {
        Self::new(v.link1_m, v.link2_m)
    }

    pub fn reach_m(&self) -> (f64, f64) {
        (
            (self.link1_m - self.link2_m).abs(),
            self.link1_m + self.link2_m,
        )
    }

    pub fn forward(&self, q: JointAngles) -> ArmPose {
        let (l1, l2) = (self.link1_m, self.link2_m);
        let a12 = q.eta1_rad + q.eta2_rad;
        let elbow = [l1 * q.eta1_rad.cos(), l1 * q.eta1_rad.sin()];
        ArmPose {
            elbow_xz_m: elbow,
            ee_xz_m: [elbow[0] + l2 * a12.cos(), elbow[1] + l2 * a12.sin()],
        }
    }

    /// Joint angles that put the end effector at (`x_m`, `z_m`) (body x–z, from the
    /// shoulder). η₁ is returned in [π/2, 5π/2): within half a turn of hanging down, the
    /// range the shoulder limits live in; η₂ in [−π, π] with the sign of `branch`.
    pub fn inverse(&self, x_m: f64, z_m: f64, branch: ElbowBranch) -> Result<JointAngles, IkError> {
        if !x_m.is_finite() || !z_m.is_finite() {
            return Err(IkError::NonFinite { x_m, z_m });
        }
        let (l1, l2) = (self.link1_m, self.link2_m);
        let (min_m, max_m) = self.reach_m();
        let r = x_m.hypot(z_m);
        if r > max_m + REACH_EPS_M || r < min_m - REACH_EPS_M {
            return Err(IkError::Unreachable {
                distance_m: r,
                min_m,
                max_m,
            });
        }
        if r < REACH_EPS_M {
            return Err(IkError::Singular);
        }
        // Law of cosines for the elbow; clamp only absorbs the rounding allowed above.
        let c2 = ((r * r - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)).clamp(-1.0, 1.0);
        let s2_abs = (1.0 - c2 * c2).max(0.0).sqrt();
        let s2 = match branch {
            ElbowBranch::Positive => s2_abs,
            ElbowBranch::Negative => -s2_abs,
        };
        let eta2 = s2.atan2(c2);
        let eta1 = z_m.atan2(x_m) - (l2 * s2).atan2(l1 + l2 * c2);
        Ok(JointAngles {
            eta1_rad: wrap_shoulder(eta1),
            eta2_rad: eta2,
        })
    }
}

/// A joint-angle box: `min_rad[i] ≤ η_i ≤ max_rad[i]` (the servo limits a policy is trained
/// with, `arm_policy.json`'s `joint_limits`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointLimits {
    pub min_rad: [f64; 2],
    pub max_rad: [f64; 2],
}

impl JointLimits {
    pub fn clamp(&self, q: [f64; 2]) -> [f64; 2] {
        [
            q[0].clamp(self.min_rad[0], self.max_rad[0]),
            q[1].clamp(self.min_rad[1], self.max_rad[1]),
        ]
    }

    pub fn contains(&self, q: [f64; 2]) -> bool {
        self.clamp(q) == q
    }
}

impl ArmGeometry {
    /// The IK solution the IK baseline sends and the `extended-ik` observation measures
    /// against: of the two elbow branches, the one inside `limits` closest (|Δη₁| + |Δη₂|)
    /// to `current_rad`. `None` if neither branch lies inside the limits or the target is
    /// out of reach.
    pub fn inverse_nearest(
        &self,
        target_xz_m: [f64; 2],
        current_rad: [f64; 2],
        limits: &JointLimits,
    ) -> Option<JointAngles> {
        let mut best: Option<(JointAngles, f64)> = None;
        for branch in [ElbowBranch::Positive, ElbowBranch::Negative] {
            let Ok(q) = self.inverse(target_xz_m[0], target_xz_m[1], branch) else {
                continue;
            };
            if !limits.contains(q.to_array()) {
                continue;
            }
            let d = l1_distance(q.to_array(), current_rad);
            if best.is_none_or(|(_, b)| d < b) {
                best = Some((q, d));
            }
        }
        best.map(|(q, _)| q)
    }

    /// [`Self::inverse_nearest`] where it exists; otherwise the best the arm can do, so that
    /// an observation exists for any finite target (a flight target can be out of reach):
    /// the target pulled onto the reachable annulus along its direction from the shoulder
    /// (straight down if it is on the shoulder), each branch's solution clamped to the
    /// limits, the one nearest `current_rad`. `None` only for a non-finite input.
    pub fn inverse_nearest_or_closest(
        &self,
        target_xz_m: [f64; 2],
        current_rad: [f64; 2],
        limits: &JointLimits,
    ) -> Option<JointAngles> {
        if !(target_xz_m
            .iter()
            .chain(&current_rad)
            .all(|v| v.is_finite()))
        {
            return None;
        }
        if let Some(q) = self.inverse_nearest(target_xz_m, current_rad, limits) {
            return Some(q);
        }
        let (min_m, max_m) = self.reach_m();
        let r = target_xz_m[0].hypot(target_xz_m[1]);
        let dir = if r > 1e-9 {
            [target_xz_m[0] / r, target_xz_m[1] / r]
        } else {
            [0.0, -1.0]
        };
        // Just inside the annulus, so that rounding never makes it unreachable again.
        let span = max_m - min_m;
        let rr = r.clamp(min_m + 1e-6 * span, max_m - 1e-6 * span);
        let p = [dir[0] * rr, dir[1] * rr];
        let mut best: Option<(JointAngles, f64)> = None;
        for branch in [ElbowBranch::Positive, ElbowBranch::Negative] {
            let Ok(q) = self.inverse(p[0], p[1], branch) else {
                continue;
            };
            let c = limits.clamp(q.to_array());
            let d = l1_distance(c, current_rad);
            if best.is_none_or(|(_, b)| d < b) {
                best = Some((JointAngles::new(c[0], c[1]), d));
            }
        }
        best.map(|(q, _)| q)
    }
}

fn l1_distance(a: [f64; 2], b: [f64; 2]) -> f64 {
    (a[0] - b[0]).abs() + (a[1] - b[1]).abs()
}

/// η₁ into [π/2, 5π/2): the half-turn either side of hanging down (3π/2).
pub fn wrap_shoulder(eta1_rad: f64) -> f64 {
    let lo = 0.5 * PI;
    lo + (eta1_rad - lo).rem_euclid(TAU)
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;

    const PAPER_ARM: ArmGeometry = ArmGeometry {
        link1_m: 0.13,
        link2_m: 0.105,
    };

    fn close(a: [f64; 2], b: [f64; 2], tol: f64) -> bool {
        (a[0] - b[0]).abs() < tol && (a[1] - b[1]).abs() < tol
    }

    #[test]
    fn hanging_arm_points_straight_down() {
        let p = PAPER_ARM.forward(JointAngles::new(4.71, 0.0));
        assert!(p.ee_xz_m[0].abs() < 1e-3, "{p:?}");
        assert!((p.ee_xz_m[1] + 0.235).abs() < 1e-6);
        assert!((p.elbow_xz_m[1] + 0.13).abs() < 1e-6);
    }

    #[test]
    fn paper_scenario_swings_the_arm_forward() {
        // η1d(t) = 4.71 + 0.0175 t, η2d(t) = 0.0175 t: the end effector moves to +x and up.
        let traj = |t: f64| JointAngles::new(4.71 + 0.0175 * t, 0.0175 * t);
        let mut last = PAPER_ARM.forward(traj(0.0));
        for k in 1..=35 {
            let p = PAPER_ARM.forward(traj(f64::from(k)));
            assert!(p.ee_xz_m[0] > last.ee_xz_m[0], "x_e grows at t = {k}");
            assert!(p.ee_xz_m[1] > last.ee_xz_m[1], "z_e rises at t = {k}");
            last = p;
        }
        assert!(close(last.ee_xz_m, [0.1735, -0.1420], 5e-4), "{last:?}");
    }

    #[test]
    fn straight_forward_and_folded_poses() {
        let p = PAPER_ARM.forward(JointAngles::new(TAU, 0.0));
        assert!(close(p.ee_xz_m, [0.235, 0.0], 1e-12));
        let p = PAPER_ARM.forward(JointAngles::new(1.5 * PI, PI));
        assert!(close(p.ee_xz_m, [0.0, -0.025], 1e-12), "{p:?}");
    }

    #[test]
    fn both_elbow_branches_reach_the_same_point() {
        let target = PAPER_ARM.forward(JointAngles::new(5.0, 0.8)).ee_xz_m;
        let up = PAPER_ARM
            .inverse(target[0], target[1], ElbowBranch::Positive)
            .unwrap();
        let down = PAPER_ARM
            .inverse(target[0], target[1], ElbowBranch::Negative)
            .unwrap();
        assert!((up.eta1_rad - 5.0).abs() < 1e-9 && (up.eta2_rad - 0.8).abs() < 1e-9);
        assert!((down.eta2_rad + 0.8).abs() < 1e-9, "{down:?}");
        assert!(close(PAPER_ARM.forward(down).ee_xz_m, target, 1e-12));
        assert_ne!(up.eta1_rad, down.eta1_rad);
    }

    #[test]
    fn unreachable_targets_are_typed_errors() {
        assert!(matches!(
            PAPER_ARM.inverse(0.3, 0.0, ElbowBranch::Positive),
            Err(IkError::Unreachable { max_m, .. }) if (max_m - 0.235).abs() < 1e-12
        ));
        // Inside the inner hole |l1 − l2| = 0.025 m.
        assert!(matches!(
            PAPER_ARM.inverse(0.01, 0.0, ElbowBranch::Negative),
            Err(IkError::Unreachable { min_m, .. }) if (min_m - 0.025).abs() < 1e-12
        ));
        assert!(matches!(
            PAPER_ARM.inverse(f64::NAN, 0.0, ElbowBranch::Positive),
            Err(IkError::NonFinite { .. })
        ));
        let equal = ArmGeometry::new(0.1, 0.1);
        assert_eq!(
            equal.inverse(0.0, 0.0, ElbowBranch::Positive),
            Err(IkError::Singular)
        );
        let msg = PAPER_ARM
            .inverse(0.0, -0.5, ElbowBranch::Positive)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("out of reach"), "{msg}");
    }

    #[test]
    fn fully_stretched_arm_is_reachable() {
        let q = PAPER_ARM
            .inverse(0.0, -0.235, ElbowBranch::Positive)
            .unwrap();
        assert!(
            (q.eta1_rad - 1.5 * PI).abs() < 1e-6 && q.eta2_rad.abs() < 1e-6,
            "{q:?}"
        );
    }

    const LIMITS: JointLimits = JointLimits {
        min_rad: [3.15, -2.6],
        max_rad: [6.25, 2.6],
    };

    #[test]
    fn given_two_branches_in_the_limits_then_the_nearest_to_the_joints_is_taken() {
        let target = PAPER_ARM.forward(JointAngles::new(5.0, 0.8)).ee_xz_m;
        let q = PAPER_ARM
            .inverse_nearest(target, [5.1, 0.5], &LIMITS)
            .unwrap();
        assert!((q.eta1_rad - 5.0).abs() < 1e-9 && (q.eta2_rad - 0.8).abs() < 1e-9);
        let mirror = PAPER_ARM
            .inverse(target[0], target[1], ElbowBranch::Negative)
            .unwrap();
        let q = PAPER_ARM
            .inverse_nearest(target, mirror.to_array(), &LIMITS)
            .unwrap();
        assert_eq!(q, mirror);
        // Only one branch inside the limits: that one, wherever the joints are.
        let narrow = JointLimits {
            min_rad: [3.15, 0.0],
            max_rad: [6.25, 2.6],
        };
        let q = PAPER_ARM
            .inverse_nearest(target, mirror.to_array(), &narrow)
            .unwrap();
        assert!(q.eta2_rad > 0.0);
        assert_eq!(
            PAPER_ARM.inverse_nearest_or_closest(target, mirror.to_array(), &narrow),
            Some(q)
        );
    }

    #[test]
    fn given_an_unreachable_target_then_the_closest_pose_in_the_limits_is_taken() {
        // Too far: the arm stretched toward it.
        assert_eq!(
            PAPER_ARM.inverse_nearest([0.0, -0.5], [4.7, 0.0], &LIMITS),
            None
        );
        let q = PAPER_ARM
            .inverse_nearest_or_closest([0.0, -0.5], [4.7, 0.0], &LIMITS)
            .unwrap();
        let p = PAPER_ARM.forward(q).ee_xz_m;
        assert!(p[0].abs() < 1e-4 && (p[1] + 0.235).abs() < 1e-4, "{p:?}");
        // On the shoulder, and inside the hole the elbow limit leaves: finite, in the limits.
        for t in [[0.0, 0.0], [0.0, -0.04]] {
            let q = PAPER_ARM
                .inverse_nearest_or_closest(t, [4.7, 0.0], &LIMITS)
                .unwrap();
            assert!(LIMITS.contains(q.to_array()), "{q:?}");
        }
        assert_eq!(
            PAPER_ARM.inverse_nearest_or_closest([f64::NAN, 0.0], [4.7, 0.0], &LIMITS),
            None
        );
    }

    proptest! {
        #[test]
        fn fk_of_ik_is_the_target(
            eta1 in 0.5 * PI..2.5 * PI,
            eta2 in prop_oneof![0.05f64..3.09, -3.09f64..-0.05],
        ) {
            let target = PAPER_ARM.forward(JointAngles::new(eta1, eta2)).ee_xz_m;
            for branch in [ElbowBranch::Positive, ElbowBranch::Negative] {
                let q = PAPER_ARM.inverse(target[0], target[1], branch).unwrap();
                prop_assert!(close(PAPER_ARM.forward(q).ee_xz_m, target, 1e-10));
                prop_assert_eq!(q.eta2_rad >= 0.0, branch == ElbowBranch::Positive);
                prop_assert!((0.5 * PI..2.5 * PI).contains(&q.eta1_rad));
            }
            // The branch with η2's sign gives back the very angles.
            let branch = if eta2 > 0.0 { ElbowBranch::Positive } else { ElbowBranch::Negative };
            let q = PAPER_ARM.inverse(target[0], target[1], branch).unwrap();
            prop_assert!((q.eta1_rad - eta1).abs() < 1e-8 && (q.eta2_rad - eta2).abs() < 1e-8);
        }
    }
}

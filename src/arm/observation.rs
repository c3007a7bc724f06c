//! The arm policy's observation (paper Sec. III-A): ξ = [θ, x₁, z₁, x_e, z_e, x_ed, z_ed].
//!
//! - θ: the vehicle's pitch, rad (the disturbance the reward (16) penalises);
//! - (x₁, z₁): the elbow, (x_e, z_e): the end effector, both in the body x–z plane relative
//!   to the shoulder, from [`ArmGeometry::forward`] (`kinematics.rs` gives the convention);
//! - (x_ed, z_ed): the target end-effector position, same frame.
//!
//! [`ObservationKind::Extended`] appends what the paper's ξ leaves the policy to infer:
//! the joint angles η₁, η₂, their rates η̇₁, η̇₂ and the pitch rate θ̇ (12 elements). Which
//! one a model was trained on is recorded in its spec (`arm_policy.json`, `"paper"` |
//! `"extended"` | `"extended-ik"`), so inference builds exactly the vector the trainer did.
//!
//! [`ObservationKind::ExtendedIk`] appends to the extended vector the joint-space error to
//! the IK solution, `η_ik − η` (14 elements), where η_ik is
//! [`ArmGeometry::inverse_nearest_or_closest`]: the elbow branch inside the policy's joint
//! limits nearest the present joints — the branch the IK baseline picks. It removes the
//! ambiguity the end-effector error leaves (two branches reach every target), which is where
//! the extended policy's tail came from (docs/src/training.md). The flight code
//! and the trainer both get it from this one function, with the spec's joint limits.
//!
//! The vector is a fixed-size `f32` array (no allocation on the flight path); every input
//! is checked for finiteness first, so a NaN from a sensor becomes a typed error here rather
//! than a NaN set-point downstream.

use serde::{Deserialize, Serialize};

use super::kinematics::{ArmGeometry, JointAngles, JointLimits};

/// Length of the paper's ξ.
pub const PAPER_LEN: usize = 7;
/// Length of the extended observation: ξ + η₁, η₂, η̇₁, η̇₂, θ̇.
pub const EXTENDED_LEN: usize = 12;
/// Length of the extended observation with the IK joint error: + η₁,ik − η₁, η₂,ik − η₂.
pub const EXTENDED_IK_LEN: usize = 14;
/// The longest observation: the size of [`Observation`]'s storage.
pub const MAX_LEN: usize = EXTENDED_IK_LEN;

/// Which observation vector a policy consumes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, Default)]
#[serde(rename_all = "lowercase")]
pub enum ObservationKind {
    /// The paper's ξ (7 elements).
    #[default]
    Paper,
    /// ξ + joint angles + joint rates + pitch rate (12 elements).
    Extended,
    /// Extended + the joint error to the nearest IK solution (14 elements).
    #[serde(rename = "extended-ik")]
    ExtendedIk,
}

impl ObservationKind {
    pub const fn len(self) -> usize {
        match self {
            ObservationKind::Paper => PAPER_LEN,
            ObservationKind::Extended => EXTENDED_LEN,
            ObservationKind::ExtendedIk => EXTENDED_IK_LEN,
        }
    }

    /// Never true; present because clippy pairs `len` with it.
    pub const fn is_empty(self) -> bool {
        false
    }

    /// Element names, in order (for specs, logs and error messages).
    pub const fn names(self) -> &'static [&'static str] {
        const NAMES: [&str; EXTENDED_IK_LEN] = [
            "pitch_rad",
            "elbow_x_m",
            "elbow_z_m",
            "ee_x_m",
            "ee_z_m",
            "target_x_m",
            "target_z_m",
            "eta1_rad",
            "eta2_rad",
            "eta1_rate_rad_s",
            "eta2_rate_rad_s",
            "pitch_rate_rad_s",
            "eta1_ik_err_rad",
            "eta2_ik_err_rad",
        ];
        match self {
            ObservationKind::Paper => NAMES.split_at(PAPER_LEN).0,
            ObservationKind::Extended => NAMES.split_at(EXTENDED_LEN).0,
            ObservationKind::ExtendedIk => &NAMES,
        }
    }

    /// The serde word (`"paper"` | `"extended"` | `"extended-ik"`).
    pub const fn as_str(self) -> &'static str {
        match self {
            ObservationKind::Paper => "paper",
            ObservationKind::Extended => "extended",
            ObservationKind::ExtendedIk => "extended-ik",
        }
    }
}

impl std::fmt::Display for ObservationKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// What the observation is built from: one sample of vehicle and arm state plus the target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    /// Vehicle pitch θ (paper eq. 1, z-x-y Euler angles), rad.
    pub pitch_rad: f64,
    /// Pitch rate θ̇, rad/s (extended observation only).
    pub pitch_rate_rad_s: f64,
    /// Measured joint angles η₁, η₂.
    pub joints: JointAngles,
    /// Joint rates η̇₁, η̇₂, rad/s (extended observation only).
    pub joint_rates_rad_s: [f64; 2],
    /// Target end-effector position (x_ed, z_ed), body x–z plane from the shoulder, m.
    pub target_xz_m: [f64; 2],
    /// The joint limits the policy was trained with (its spec's `joint_limits`): the IK
    /// solution of the `extended-ik` observation lies inside them.
    pub joint_limits: JointLimits,
}

/// Why no observation could be built.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub enum ObservationError {
    /// An input (or a value computed from it) is NaN or infinite.
    #[error("observation element {name} is not finite ({value})")]
    NonFinite { name: &'static str, value: f64 },
    #[error("a {kind} observation has {expected} elements, not {found}")]
    Length {
        kind: ObservationKind,
        expected: usize,
        found: usize,
    },
}

/// One observation: the first `kind.len()` elements of `values` are meaningful, the rest 0.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Observation {
    kind: ObservationKind,
    values: [f32; MAX_LEN],
}

impl Observation {
    /// Builds ξ (or the extended vector) from `state` with the arm's link lengths.
    ///
    /// Inputs the chosen kind does not use are not checked (a paper-ξ policy runs even when
    /// no joint-rate estimate exists).
    pub fn build(
        kind: ObservationKind,
        geometry: &ArmGeometry,
        state: &ArmState,
    ) -> Result<Observation, ObservationError> {
        let pose = geometry.forward(state.joints);
        let q = state.joints.to_array();
        // Only the `extended-ik` kind pays for the IK (and a non-finite input makes it NaN,
        // caught below like any other element).
        let ik_err = match kind {
            ObservationKind::ExtendedIk => geometry
                .inverse_nearest_or_closest(state.target_xz_m, q, &state.joint_limits)
                .map_or([f64::NAN; 2], |ik| [ik.eta1_rad - q[0], ik.eta2_rad - q[1]]),
            _ => [0.0; 2],
        };
        let all: [f64; EXTENDED_IK_LEN] = [
            state.pitch_rad,
            pose.elbow_xz_m[0],
            pose.elbow_xz_m[1],
            pose.ee_xz_m[0],
            pose.ee_xz_m[1],
            state.target_xz_m[0],
            state.target_xz_m[1],
            state.joints.eta1_rad,
            state.joints.eta2_rad,
            state.joint_rates_rad_s[0],
            state.joint_rates_rad_s[1],
            state.pitch_rate_rad_s,
            ik_err[0],
            ik_err[1],
        ];
        let names = kind.names();
        let mut values = [0.0f32; MAX_LEN];
        for (i, (&v, &name)) in all.iter().zip(names).enumerate() {
            // Checked in f64 and again after narrowing: 1e39 is finite in f64, not in f32.
            let narrowed = v as f32;
            if !v.is_finite() || !narrowed.is_finite() {
                return Err(ObservationError::NonFinite { name, value: v });
            }
            values[i] = narrowed;
        }
        Ok(Observation { kind, values })
    }

    /// Wraps a vector built elsewhere (a replay, a test), checking its length and finiteness.
    pub fn from_slice(
        kind: ObservationKind,
        values: &[f32],
    ) -> Result<Observation, ObservationError> {
        if values.len() != kind.len() {
            return Err(ObservationError::Length {
                kind,
                expected: kind.len(),
                found: values.len(),
            });
        }
        let mut out = [0.0f32; MAX_LEN];
        for (i, (&v, &name)) in values.iter().zip(kind.names()).enumerate() {
            if !v.is_finite() {
                return Err(ObservationError::NonFinite {
                    name,
                    value: f64::from(v),
                });
            }
            out[i] = v;
        }
        Ok(Observation { kind, values: out })
    }

    pub fn kind(&self) -> ObservationKind {
        self.kind
    }

    /// The `kind.len()` values, in the order of [`ObservationKind::names`].
    pub fn as_slice(&self) -> &[f32] {
        self.values.split_at(self.kind.len()).0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const ARM: ArmGeometry = ArmGeometry {
        link1_m: 0.13,
        link2_m: 0.105,
    };

    fn state() -> ArmState {
        ArmState {
            pitch_rad: 0.05,
            pitch_rate_rad_s: -0.2,
            joints: JointAngles::new(1.5 * std::f64::consts::PI, 0.0),
            joint_rates_rad_s: [0.3, -0.4],
            target_xz_m: [0.15, -0.12],
            joint_limits: JointLimits {
                min_rad: [3.15, -2.6],
                max_rad: [6.25, 2.6],
            },
        }
    }

    #[test]
    fn given_the_hanging_arm_when_building_xi_then_elbow_and_ee_point_down() {
        let obs = Observation::build(ObservationKind::Paper, &ARM, &state()).unwrap();
        let v = obs.as_slice();
        assert_eq!(v.len(), 7);
        assert_eq!(v[0], 0.05);
        assert!(v[1].abs() < 1e-6 && (v[2] + 0.13).abs() < 1e-6, "{v:?}");
        assert!(v[3].abs() < 1e-6 && (v[4] + 0.235).abs() < 1e-6, "{v:?}");
        assert_eq!([v[5], v[6]], [0.15, -0.12]);
    }

    #[test]
    fn given_the_extended_kind_then_joints_rates_and_pitch_rate_follow_xi() {
        let s = state();
        let paper = Observation::build(ObservationKind::Paper, &ARM, &s).unwrap();
        let ext = Observation::build(ObservationKind::Extended, &ARM, &s).unwrap();
        let v = ext.as_slice();
        assert_eq!(v.len(), 12);
        assert_eq!(&v[..7], paper.as_slice());
        assert_eq!(
            &v[7..],
            &[4.712_389, 0.0, 0.3, -0.4, -0.2],
            "η1, η2, η̇1, η̇2, θ̇"
        );
    }

    #[test]
    fn given_a_nan_input_when_building_then_the_element_is_named() {
        let mut s = state();
        s.target_xz_m[1] = f64::NAN;
        assert!(matches!(
            Observation::build(ObservationKind::Paper, &ARM, &s),
            Err(ObservationError::NonFinite {
                name: "target_z_m",
                ..
            })
        ));
        // A NaN joint angle poisons the kinematics: the elbow is the first element to show it.
        let mut s = state();
        s.joints.eta1_rad = f64::NAN;
        let e = Observation::build(ObservationKind::Paper, &ARM, &s).unwrap_err();
        assert!(e.to_string().contains("elbow_x_m"), "{e}");
        // Out of f32 range is not finite either.
        let mut s = state();
        s.pitch_rad = 1e39;
        assert!(Observation::build(ObservationKind::Paper, &ARM, &s).is_err());
    }

    #[test]
    fn given_a_paper_policy_then_a_nan_joint_rate_is_not_its_concern() {
        let mut s = state();
        s.joint_rates_rad_s[0] = f64::NAN;
        assert!(Observation::build(ObservationKind::Paper, &ARM, &s).is_ok());
        assert!(matches!(
            Observation::build(ObservationKind::Extended, &ARM, &s),
            Err(ObservationError::NonFinite {
                name: "eta1_rate_rad_s",
                ..
            })
        ));
    }

    #[test]
    fn from_slice_checks_length_and_finiteness() {
        let ok = Observation::from_slice(ObservationKind::Paper, &[0.0; 7]).unwrap();
        assert_eq!(ok.as_slice(), &[0.0; 7]);
        assert!(matches!(
            Observation::from_slice(ObservationKind::Paper, &[0.0; 6]),
            Err(ObservationError::Length {
                expected: 7,
                found: 6,
                ..
            })
        ));
        assert!(Observation::from_slice(ObservationKind::Paper, &[0.0; 12]).is_err());
        assert!(Observation::from_slice(ObservationKind::Extended, &[f32::INFINITY; 12]).is_err());
    }

    #[test]
    fn given_the_extended_ik_kind_then_the_joint_error_to_the_nearest_ik_branch_follows() {
        let mut s = state();
        let q_goal = JointAngles::new(4.2, 2.2);
        s.target_xz_m = ARM.forward(q_goal).ee_xz_m;
        s.joints = JointAngles::new(4.5, 1.0);
        let ext = Observation::build(ObservationKind::Extended, &ARM, &s).unwrap();
        let ik = Observation::build(ObservationKind::ExtendedIk, &ARM, &s).unwrap();
        let v = ik.as_slice();
        assert_eq!(v.len(), 14);
        assert_eq!(&v[..12], ext.as_slice());
        // The same function the IK baseline uses, and here the branch the joints are near.
        let want = ARM
            .inverse_nearest(s.target_xz_m, s.joints.to_array(), &s.joint_limits)
            .unwrap();
        assert!((want.eta2_rad - 2.2).abs() < 1e-9, "{want:?}");
        assert!((f64::from(v[12]) - (4.2 - 4.5)).abs() < 1e-6, "{v:?}");
        assert!((f64::from(v[13]) - (2.2 - 1.0)).abs() < 1e-6, "{v:?}");
        // At the goal the error is zero.
        s.joints = q_goal;
        let v = *Observation::build(ObservationKind::ExtendedIk, &ARM, &s)
            .unwrap()
            .as_slice()
            .last()
            .unwrap();
        assert!(v.abs() < 1e-6);
        // An unreachable target still gives a finite observation (the closest pose).
        s.target_xz_m = [0.0, -1.0];
        assert!(Observation::build(ObservationKind::ExtendedIk, &ARM, &s).is_ok());
        s.target_xz_m = [f64::NAN, -1.0];
        assert!(Observation::build(ObservationKind::ExtendedIk, &ARM, &s).is_err());
    }

    #[test]
    fn kind_serialises_as_paper_or_extended() {
        assert_eq!(
            serde_json::to_string(&ObservationKind::Extended).unwrap(),
            "\"extended\""
        );
        let k: ObservationKind = serde_json::from_str("\"paper\"").unwrap();
        assert_eq!(k, ObservationKind::Paper);
        assert!(serde_json::from_str::<ObservationKind>("\"other\"").is_err());
        assert_eq!(ObservationKind::Extended.names().len(), 12);
        let k: ObservationKind = serde_json::from_str("\"extended-ik\"").unwrap();
        assert_eq!(k, ObservationKind::ExtendedIk);
        assert_eq!(k.as_str(), "extended-ik");
        assert_eq!(k.names().len(), k.len());
    }
}

//! The robotic arm, independent of how it is driven: kinematics of the planar 2-link arm
//! and the DDPG arm policy (paper Sec. III) from observation to servo goal.
//!
//! The flight path, one tick: [`Observation::build`] (ξ from pitch, joint angles, target) →
//! [`ArmPolicy::act`] (normalise, ONNX Runtime, map to joint set-points) →
//! [`Shield::step`] (angle and rate limits; hold the pose on an error or a non-finite
//! output) → the servos. The trainer (`sitl/src/train`) writes the model with
//! [`onnx::export_mlp`] and its [`PolicySpec`] with [`spec::sha256_hex`] of those bytes;
//! [`ArmPolicy::from_bytes`] + [`ArmPolicy::forward_normalised`] run a model it holds in
//! memory. [`ort_runtime`] finds or provisions the ONNX Runtime library.

pub mod kinematics;
pub mod observation;
pub mod onnx;
pub mod ort_runtime;
pub mod policy;
pub mod shield;
pub mod spec;

pub use kinematics::{ArmGeometry, ArmPose, ElbowBranch, IkError, JointAngles, JointLimits};
pub use observation::{ArmState, Observation, ObservationError, ObservationKind};
pub use policy::{ArmPolicy, PolicyError};
pub use shield::{Fallback, Shield, ShieldLimits, ShieldOutput};
pub use spec::{PolicySpec, SpecError};

//! Episode targets (paper Sec. IV-A: a random reachable target per episode): how training
//! draws them ([`TargetSampling`]), the evaluation's joint-uniform draw ([`sample_target`]) and
//! the IK baseline's set-point ([`ik_setpoint`]).

use osprey::arm::{ArmGeometry, JointAngles};

use super::env::EnvConfig;
use crate::motive::rng::Rng;

/// How training draws an episode's target. The evaluation always draws with
/// [`sample_target`] (joint-uniform), so figures stay comparable across training choices.
#[derive(Debug, Clone, Copy, PartialEq, Default, serde::Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum TargetSampling {
    /// [`sample_target`]: joint angles uniform within the limits.
    #[default]
    Joint,
    /// With probability `prob`, a target needing the elbow folded by at least `min_rad`
    /// (|η₂| uniform in [min_rad, the elbow limit]); otherwise as [`TargetSampling::Joint`].
    /// The folded near-shoulder targets are where the extended policy's tail was.
    #[serde(rename_all = "snake_case")]
    Folded { prob: f64, min_rad: f64 },
}

impl TargetSampling {
    pub fn name(&self) -> String {
        match self {
            TargetSampling::Joint => "joint".into(),
            TargetSampling::Folded { prob, min_rad } => format!("folded:{prob}:{min_rad}"),
        }
    }
}

impl std::str::FromStr for TargetSampling {
    type Err = String;
    /// `joint` or `folded:PROB:MIN_RAD`.
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "joint" {
            return Ok(TargetSampling::Joint);
        }
        if let Some(rest) = s.strip_prefix("folded:") {
            let mut it = rest.split(':').map(str::parse::<f64>);
            if let (Some(Ok(prob)), Some(Ok(min_rad)), None) = (it.next(), it.next(), it.next()) {
                if (0.0..=1.0).contains(&prob) && min_rad.is_finite() && min_rad >= 0.0 {
                    return Ok(TargetSampling::Folded { prob, min_rad });
                }
            }
            return Err(format!(
                "`{s}`: folded:PROB:MIN_RAD takes a probability in [0, 1] and an angle ≥ 0 rad"
            ));
        }
        Err(format!(
            "unknown target sampling `{s}` (joint, folded:PROB:MIN_RAD)"
        ))
    }
}

/// A random reachable target: joint angles uniform within the limits, kept if the elbow is
/// not above the shoulder, the end effector is at most `target_max_z_m` high and at least
/// `target_min_reach_m` away from it (below the frame, clear of the rotors). Returns the
/// target (x_ed, z_ed) and the joint angles that reach it.
pub fn sample_target(cfg: &EnvConfig, geom: &ArmGeometry, rng: &mut Rng) -> ([f64; 2], [f64; 2]) {
    loop {
        let q = [
            lerp(cfg.joint1_rad, rng.uniform()),
            lerp(cfg.joint2_rad, rng.uniform()),
        ];
        if let Some(ee) = acceptable(cfg, geom, q) {
            return (ee, q);
        }
    }
}

/// The end effector (x_ed, z_ed) at `q` if it makes a target: the elbow not above the
/// shoulder, the end effector at most `target_max_z_m` high and at least
/// `target_min_reach_m` from the shoulder.
fn acceptable(cfg: &EnvConfig, geom: &ArmGeometry, q: [f64; 2]) -> Option<[f64; 2]> {
    let p = geom.forward(JointAngles::new(q[0], q[1]));
    let r = p.ee_xz_m[0].hypot(p.ee_xz_m[1]);
    (p.elbow_xz_m[1] <= 0.0 && p.ee_xz_m[1] <= cfg.target_max_z_m && r >= cfg.target_min_reach_m)
        .then_some(p.ee_xz_m)
}

/// A training target as `cfg.target_sampling` says (the evaluation uses [`sample_target`]).
pub fn sample_training_target(
    cfg: &EnvConfig,
    geom: &ArmGeometry,
    rng: &mut Rng,
) -> ([f64; 2], [f64; 2]) {
    let TargetSampling::Folded { prob, min_rad } = cfg.target_sampling else {
        return sample_target(cfg, geom, rng);
    };
    if rng.uniform() >= prob {
        return sample_target(cfg, geom, rng);
    }
    loop {
        let q1 = lerp(cfg.joint1_rad, rng.uniform());
        let mag = lerp(
            [min_rad, cfg.joint2_rad[1].max(-cfg.joint2_rad[0])],
            rng.uniform(),
        );
        let q2 = if rng.uniform() < 0.5 { mag } else { -mag };
        let q = [q1, q2];
        if cfg.clamp_joints(q) != q {
            continue;
        }
        if let Some(ee) = acceptable(cfg, geom, q) {
            return (ee, q);
        }
    }
}

pub(crate) fn lerp(r: [f64; 2], u: f64) -> f64 {
    r[0] + u * (r[1] - r[0])
}

/// The IK solution the baseline sends: of the two elbow branches, the one inside the joint
/// limits closest to the current joint angles (`ArmGeometry::inverse_nearest`, the function
/// the `extended-ik` observation uses too).
pub fn ik_setpoint(
    cfg: &EnvConfig,
    geom: &ArmGeometry,
    target_xz_m: [f64; 2],
    current_rad: [f64; 2],
) -> Option<[f64; 2]> {
    geom.inverse_nearest(target_xz_m, current_rad, &cfg.joint_limits())
        .map(JointAngles::to_array)
}

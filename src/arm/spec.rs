//! The policy spec `models/arm_policy.json`: everything needed to use `arm_policy.onnx`
//! correctly and to know where it came from.
//!
//! - the ONNX graph's input/output names and shapes (`-1` = a dynamic batch dimension);
//! - the observation kind (paper ξ, extended or extended-ik, [`super::observation`]) and its
//!   per-element normalisation `n_i = (ξ_i − offset_i) / scale_i`;
//! - the action mapping ([`ActionMode`]): the actor's output `a ∈ [−1, 1]²` (tanh) becomes
//!   the joint set-point `η_d = mid + half_range · a`, rad, within the joint limits (the
//!   paper's absolute set-points), or moves the previous set-point by
//!   `a · max_rate_rad_s · period_s` (a bounded joint-rate command); and the period the
//!   policy was trained at, which is the period it is run at;
//! - how it was trained (command, seed, episodes, wall time, git revision), the sha256 of
//!   the .onnx file, and the evaluation figures of issue #8's acceptance.
//!
//! [`PolicySpec::load`] parses and [`PolicySpec::validate`]s; every failure is a distinct
//! [`SpecError`] naming the key and what was wrong.

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use super::observation::ObservationKind;

/// The spec format this code reads and writes.
pub const FORMAT_VERSION: u32 = 1;

/// One named tensor of the ONNX graph.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TensorSpec {
    pub name: String,
    /// Dimensions; `-1` is a dynamic (batch) dimension.
    pub shape: Vec<i64>,
}

/// Observation kind and normalisation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ObservationSpec {
    pub kind: ObservationKind,
    /// Subtracted from each element before scaling (`kind.len()` values).
    pub offset: Vec<f32>,
    /// Each element is divided by this (`kind.len()` positive values).
    pub scale: Vec<f32>,
}

/// How an action in [−1, 1]² becomes the servos' joint set-points.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case")]
pub enum ActionMode {
    /// The paper's: the action is the set-point, `mid_rad + half_range_rad · a`.
    #[default]
    Absolute,
    /// The set-point moves by `a · max_rate_rad_s · period_s` from the previous set-point
    /// each period (a bounded joint-rate command), clamped to the joint limits.
    #[serde(rename_all = "snake_case")]
    Increment { max_rate_rad_s: f64 },
}

impl ActionMode {
    /// The command-line spelling (`absolute`, `increment:R`).
    pub fn name(&self) -> String {
        match self {
            ActionMode::Absolute => "absolute".into(),
            ActionMode::Increment { max_rate_rad_s } => format!("increment:{max_rate_rad_s}"),
        }
    }
}

impl std::str::FromStr for ActionMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        if s == "absolute" {
            return Ok(ActionMode::Absolute);
        }
        if let Some(r) = s.strip_prefix("increment:") {
            let max_rate_rad_s: f64 = r
                .parse()
                .map_err(|_| format!("`{s}`: the rate after `increment:` must be a number"))?;
            if max_rate_rad_s.is_finite() && max_rate_rad_s > 0.0 {
                return Ok(ActionMode::Increment { max_rate_rad_s });
            }
            return Err(format!("`{s}`: the rate must be > 0 rad/s"));
        }
        Err(format!(
            "unknown action mode `{s}` (absolute, increment:RATE_RAD_S)"
        ))
    }
}

/// The period the policies of format 1 without `period_s` were trained at (the training
/// environment's 50 ms step), s.
pub const DEFAULT_POLICY_PERIOD_S: f64 = 0.05;

fn default_period_s() -> f64 {
    DEFAULT_POLICY_PERIOD_S
}

/// Policy output in [−1, 1] → joint set-point ([`ActionMode`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ActionSpec {
    /// Absent in older specs: absolute.
    #[serde(default)]
    pub mode: ActionMode,
    /// The control period the policy was trained at (and is run at), s.
    #[serde(default = "default_period_s")]
    pub period_s: f64,
    pub mid_rad: [f64; 2],
    pub half_range_rad: [f64; 2],
}

impl ActionSpec {
    /// The mapping that spans the joint limits exactly.
    pub fn spanning(limits: &JointLimitsSpec) -> Self {
        let f = |i: usize| {
            (
                0.5 * (limits.min_rad[i] + limits.max_rad[i]),
                0.5 * (limits.max_rad[i] - limits.min_rad[i]),
            )
        };
        let (m0, h0) = f(0);
        let (m1, h1) = f(1);
        Self {
            mode: ActionMode::Absolute,
            period_s: DEFAULT_POLICY_PERIOD_S,
            mid_rad: [m0, m1],
            half_range_rad: [h0, h1],
        }
    }

    /// `mid + half_range · a`, with `a` clamped to [−1, 1] (a policy without a final tanh
    /// must not reach past the limits either).
    pub fn map(&self, a: [f32; 2]) -> [f64; 2] {
        let f =
            |i: usize| self.mid_rad[i] + self.half_range_rad[i] * f64::from(a[i]).clamp(-1.0, 1.0);
        [f(0), f(1)]
    }
}

/// Joint limits η₁, η₂, rad (the paper's convention, `kinematics.rs`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct JointLimitsSpec {
    pub min_rad: [f64; 2],
    pub max_rad: [f64; 2],
}

impl JointLimitsSpec {
    /// From the `[arm]` config's joint limits.
    pub fn from_arm_config(arm: &crate::config::ArmConfig) -> Self {
        Self {
            min_rad: [arm.joint1.min_rad, arm.joint2.min_rad],
            max_rad: [arm.joint1.max_rad, arm.joint2.max_rad],
        }
    }

    /// As the kinematics and the observation take them.
    pub fn limits(&self) -> super::kinematics::JointLimits {
        super::kinematics::JointLimits {
            min_rad: self.min_rad,
            max_rad: self.max_rad,
        }
    }
}

/// How the model was produced (`osprey train`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainingSpec {
    /// The exact command line that produced the model.
    pub command: String,
    pub seed: u64,
    pub episodes: u32,
    pub wall_s: f64,
    pub git_rev: String,
}

/// Evaluation on random reachable targets (issue #8's acceptance figures).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvaluationSpec {
    pub ee_err_median_m: f64,
    pub ee_err_p95_m: f64,
    pub pitch_rms_rad: f64,
    /// The same targets with the IK solution sent to the servos at once.
    pub baseline_pitch_rms_rad: f64,
    /// `baseline_pitch_rms_rad / pitch_rms_rad` (≥ 2 is the acceptance bound).
    pub ratio: f64,
    pub eval_seed: u64,
    pub n_targets: u32,
}

/// `models/arm_policy.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PolicySpec {
    pub format_version: u32,
    pub input: TensorSpec,
    pub output: TensorSpec,
    pub observation: ObservationSpec,
    pub action: ActionSpec,
    pub joint_limits: JointLimitsSpec,
    pub training: TrainingSpec,
    /// Lowercase hex sha256 of the .onnx file this spec describes.
    pub onnx_sha256: String,
    /// Absent until the model has been evaluated.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub evaluation: Option<EvaluationSpec>,
}

/// Why a spec cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum SpecError {
    #[error("policy spec {path}: cannot read it: {source}")]
    Read {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("policy spec {path}: not a valid spec: {source}")]
    Parse {
        path: PathBuf,
        #[source]
        source: serde_json::Error,
    },
    #[error(
        "policy spec: format_version {found} is not supported (this build reads {FORMAT_VERSION})"
    )]
    Version { found: u32 },
    #[error("policy spec: {key} = {value}: expected {expected}")]
    Invalid {
        key: &'static str,
        value: String,
        expected: String,
    },
}

fn invalid(
    key: &'static str,
    value: impl std::fmt::Debug,
    expected: impl Into<String>,
) -> SpecError {
    SpecError::Invalid {
        key,
        value: format!("{value:?}"),
        expected: expected.into(),
    }
}

/// Margin for rounding when checking `mid ± half_range` against the limits, rad.
const LIMIT_EPS_RAD: f64 = 1e-9;

impl PolicySpec {
    /// The spec of an MLP from `kind` observations (tensor `obs`, batch dimension symbolic)
    /// to two actions (`action`) spanning `joint_limits`, unnormalised (offset 0, scale 1)
    /// and not yet evaluated: the trainer then sets its normalisation and metrics; a
    /// hand-built model (tests, benchmarks) uses it as it is.
    pub fn for_mlp(
        kind: ObservationKind,
        joint_limits: JointLimitsSpec,
        onnx_sha256: String,
        training: TrainingSpec,
    ) -> PolicySpec {
        PolicySpec {
            format_version: FORMAT_VERSION,
            input: TensorSpec {
                name: "obs".into(),
                shape: vec![-1, kind.len() as i64],
            },
            output: TensorSpec {
                name: "action".into(),
                shape: vec![-1, 2],
            },
            observation: ObservationSpec {
                kind,
                offset: vec![0.0; kind.len()],
                scale: vec![1.0; kind.len()],
            },
            action: ActionSpec::spanning(&joint_limits),
            joint_limits,
            training,
            onnx_sha256,
            evaluation: None,
        }
    }

    /// Reads, parses and validates the spec at `path`.
    pub fn load(path: &Path) -> Result<PolicySpec, SpecError> {
        let text = std::fs::read_to_string(path).map_err(|source| SpecError::Read {
            path: path.to_owned(),
            source,
        })?;
        let spec: PolicySpec = serde_json::from_str(&text).map_err(|source| SpecError::Parse {
            path: path.to_owned(),
            source,
        })?;
        spec.validate()?;
        Ok(spec)
    }

    /// Pretty JSON with a trailing newline (what `osprey train` writes).
    pub fn to_json(&self) -> String {
        // A struct of plain fields always serialises; the fallback only keeps this total.
        let mut s = serde_json::to_string_pretty(self).unwrap_or_default();
        s.push('\n');
        s
    }

    /// Checks internal consistency; the checks against the .onnx file are `ArmPolicy::load`'s.
    pub fn validate(&self) -> Result<(), SpecError> {
        if self.format_version != FORMAT_VERSION {
            return Err(SpecError::Version {
                found: self.format_version,
            });
        }
        let n_obs = self.observation.kind.len() as i64;
        let batch_ok = |d: i64| d == -1 || d >= 1;
        let shape_ok = |s: &[i64], last: i64| s.len() == 2 && batch_ok(s[0]) && s[1] == last;
        if self.input.name.is_empty() {
            return Err(invalid("input.name", &self.input.name, "a tensor name"));
        }
        if self.output.name.is_empty() {
            return Err(invalid("output.name", &self.output.name, "a tensor name"));
        }
        if !shape_ok(&self.input.shape, n_obs) {
            return Err(invalid(
                "input.shape",
                &self.input.shape,
                format!(
                    "[batch, {n_obs}] for the {} observation (batch = -1 or ≥ 1)",
                    self.observation.kind
                ),
            ));
        }
        if !shape_ok(&self.output.shape, 2) {
            return Err(invalid(
                "output.shape",
                &self.output.shape,
                "[batch, 2]: the two joint set-points",
            ));
        }
        let n = n_obs as usize;
        if self.observation.offset.len() != n
            || self.observation.offset.iter().any(|v| !v.is_finite())
        {
            return Err(invalid(
                "observation.offset",
                &self.observation.offset,
                format!("{n} finite values"),
            ));
        }
        if self.observation.scale.len() != n
            || self
                .observation
                .scale
                .iter()
                .any(|v| !(v.is_finite() && *v > 0.0))
        {
            return Err(invalid(
                "observation.scale",
                &self.observation.scale,
                format!("{n} finite values > 0"),
            ));
        }
        let lim = &self.joint_limits;
        for i in 0..2 {
            if !(lim.min_rad[i].is_finite()
                && lim.max_rad[i].is_finite()
                && lim.min_rad[i] < lim.max_rad[i])
            {
                return Err(invalid(
                    "joint_limits",
                    lim,
                    "finite min_rad < max_rad for both joints",
                ));
            }
            let (m, h) = (self.action.mid_rad[i], self.action.half_range_rad[i]);
            if !(m.is_finite() && h.is_finite() && h > 0.0) {
                return Err(invalid(
                    "action",
                    &self.action,
                    "finite mid_rad and half_range_rad > 0",
                ));
            }
            if m - h < lim.min_rad[i] - LIMIT_EPS_RAD || m + h > lim.max_rad[i] + LIMIT_EPS_RAD {
                return Err(invalid(
                    "action",
                    &self.action,
                    format!(
                        "mid_rad ± half_range_rad within joint_limits (joint {}: {}..={} rad)",
                        i + 1,
                        lim.min_rad[i],
                        lim.max_rad[i]
                    ),
                ));
            }
        }
        if !(self.action.period_s.is_finite()
            && self.action.period_s >= 0.005
            && self.action.period_s <= 0.5)
        {
            return Err(invalid(
                "action.period_s",
                self.action.period_s,
                "a period of 0.005..=0.5 s",
            ));
        }
        if let ActionMode::Increment { max_rate_rad_s } = self.action.mode {
            if !(max_rate_rad_s.is_finite() && max_rate_rad_s > 0.0 && max_rate_rad_s <= 10.0) {
                return Err(invalid(
                    "action.mode.max_rate_rad_s",
                    max_rate_rad_s,
                    "a rate > 0 and ≤ 10 rad/s",
                ));
            }
        }
        let sha = &self.onnx_sha256;
        if sha.len() != 64 || !sha.bytes().all(|b| matches!(b, b'0'..=b'9' | b'a'..=b'f')) {
            return Err(invalid("onnx_sha256", sha, "64 lowercase hex digits"));
        }
        if !(self.training.wall_s.is_finite() && self.training.wall_s >= 0.0) {
            return Err(invalid(
                "training.wall_s",
                self.training.wall_s,
                "a finite time ≥ 0 s",
            ));
        }
        if let Some(e) = &self.evaluation {
            let figures = [
                e.ee_err_median_m,
                e.ee_err_p95_m,
                e.pitch_rms_rad,
                e.baseline_pitch_rms_rad,
                e.ratio,
            ];
            if figures.iter().any(|v| !(v.is_finite() && *v >= 0.0)) {
                return Err(invalid("evaluation", e, "finite figures ≥ 0"));
            }
        }
        Ok(())
    }

    /// The joint set-points for policy output `a`, given the set-points of the previous
    /// period (`previous_rad`, used by [`ActionMode::Increment`]): [`ActionSpec::map`] or
    /// the bounded increment, then clamped into the joint limits (which also absorbs the
    /// rounding of `mid ± half_range`). A non-finite `a` component moves nothing
    /// (increment) or is clamped like any other value (absolute: NaN → the limit's min; the
    /// policy already refuses non-finite outputs before this).
    pub fn setpoint_rad(&self, a: [f32; 2], previous_rad: [f64; 2]) -> [f64; 2] {
        let m = match self.action.mode {
            ActionMode::Absolute => self.action.map(a),
            ActionMode::Increment { max_rate_rad_s } => {
                let d = max_rate_rad_s * self.action.period_s;
                let step = |i: usize| {
                    let u = f64::from(a[i]);
                    let u = if u.is_finite() {
                        u.clamp(-1.0, 1.0)
                    } else {
                        0.0
                    };
                    previous_rad[i] + u * d
                };
                [step(0), step(1)]
            }
        };
        let lim = &self.joint_limits;
        [
            m[0].clamp(lim.min_rad[0], lim.max_rad[0]),
            m[1].clamp(lim.min_rad[1], lim.max_rad[1]),
        ]
    }

    /// Normalises `obs` (its `kind.len()` values) into `out`: `(ξ_i − offset_i) / scale_i`.
    pub fn normalise_into(&self, obs: &[f32], out: &mut [f32]) {
        let o = &self.observation;
        for (((dst, &x), &off), &sc) in out.iter_mut().zip(obs).zip(&o.offset).zip(&o.scale) {
            *dst = (x - off) / sc;
        }
    }
}

/// Lowercase hex sha256 of `bytes` (what `onnx_sha256` holds).
pub fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::Digest;
    let digest = sha2::Sha256::digest(bytes);
    let mut s = String::with_capacity(64);
    for b in digest.iter() {
        s.push_str(&format!("{b:02x}"));
    }
    s
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A valid spec for the paper observation (used by other modules' tests too).
    pub(crate) fn example(onnx_sha256: String) -> PolicySpec {
        let limits = JointLimitsSpec {
            min_rad: [3.15, -2.6],
            max_rad: [6.25, 2.6],
        };
        PolicySpec {
            format_version: FORMAT_VERSION,
            input: TensorSpec {
                name: "obs".into(),
                shape: vec![-1, 7],
            },
            output: TensorSpec {
                name: "action".into(),
                shape: vec![-1, 2],
            },
            observation: ObservationSpec {
                kind: ObservationKind::Paper,
                offset: vec![0.0, 0.0, -0.1, 0.0, -0.15, 0.1, -0.1],
                scale: vec![0.2, 0.13, 0.13, 0.235, 0.235, 0.235, 0.235],
            },
            action: ActionSpec::spanning(&limits),
            joint_limits: limits,
            training: TrainingSpec {
                command: "osprey train --episodes 10 --seed 1".into(),
                seed: 1,
                episodes: 10,
                wall_s: 1.5,
                git_rev: "0123abc".into(),
            },
            onnx_sha256,
            evaluation: Some(EvaluationSpec {
                ee_err_median_m: 0.004,
                ee_err_p95_m: 0.012,
                pitch_rms_rad: 0.01,
                baseline_pitch_rms_rad: 0.03,
                ratio: 3.0,
                eval_seed: 7,
                n_targets: 100,
            }),
        }
    }

    fn ok() -> PolicySpec {
        example(sha256_hex(b"model"))
    }

    fn key_of(e: SpecError) -> &'static str {
        match e {
            SpecError::Invalid { key, .. } => key,
            other => panic!("not an Invalid: {other}"),
        }
    }

    #[test]
    fn given_a_written_spec_when_loaded_then_it_round_trips() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("arm_policy.json");
        let spec = ok();
        std::fs::write(&path, spec.to_json()).unwrap();
        assert_eq!(PolicySpec::load(&path).unwrap(), spec);
        // The evaluation is optional (a freshly trained model has none yet).
        let mut bare = ok();
        bare.evaluation = None;
        std::fs::write(&path, bare.to_json()).unwrap();
        assert!(!bare.to_json().contains("evaluation"));
        assert_eq!(PolicySpec::load(&path).unwrap(), bare);
    }

    #[test]
    fn given_missing_or_broken_files_then_read_and_parse_errors_name_the_path() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("none.json");
        let e = PolicySpec::load(&path).unwrap_err();
        assert!(matches!(e, SpecError::Read { .. }), "{e}");
        assert!(e.to_string().contains("none.json"));
        std::fs::write(&path, "{\"format_version\": 1").unwrap();
        assert!(matches!(
            PolicySpec::load(&path),
            Err(SpecError::Parse { .. })
        ));
        // Unknown keys are refused (a typo must not silently fall back to a default).
        let mut v: serde_json::Value = serde_json::from_str(&ok().to_json()).unwrap();
        v["extra"] = 1.into();
        std::fs::write(&path, v.to_string()).unwrap();
        let e = PolicySpec::load(&path).unwrap_err();
        assert!(e.to_string().contains("extra"), "{e}");
    }

    #[test]
    fn given_inconsistent_specs_then_validate_names_the_key() {
        let mut s = ok();
        s.format_version = 2;
        assert!(matches!(s.validate(), Err(SpecError::Version { found: 2 })));

        let mut s = ok();
        s.input.shape = vec![-1, 12];
        assert_eq!(key_of(s.validate().unwrap_err()), "input.shape");
        s.observation.kind = ObservationKind::Extended;
        assert_eq!(key_of(s.validate().unwrap_err()), "observation.offset");

        let mut s = ok();
        s.output.shape = vec![1, 3];
        assert_eq!(key_of(s.validate().unwrap_err()), "output.shape");

        let mut s = ok();
        s.observation.scale[3] = 0.0;
        assert_eq!(key_of(s.validate().unwrap_err()), "observation.scale");

        let mut s = ok();
        s.action.half_range_rad[1] += 0.1;
        let e = s.validate().unwrap_err();
        assert!(e.to_string().contains("joint 2"), "{e}");

        let mut s = ok();
        s.joint_limits.min_rad[0] = 7.0;
        assert_eq!(key_of(s.validate().unwrap_err()), "joint_limits");

        let mut s = ok();
        s.onnx_sha256 = s.onnx_sha256.to_uppercase();
        assert_eq!(key_of(s.validate().unwrap_err()), "onnx_sha256");

        let mut s = ok();
        s.evaluation.as_mut().unwrap().ratio = f64::NAN;
        assert_eq!(key_of(s.validate().unwrap_err()), "evaluation");

        let mut s = ok();
        s.action.period_s = 0.0;
        assert_eq!(key_of(s.validate().unwrap_err()), "action.period_s");

        let mut s = ok();
        s.action.mode = ActionMode::Increment {
            max_rate_rad_s: f64::INFINITY,
        };
        assert_eq!(
            key_of(s.validate().unwrap_err()),
            "action.mode.max_rate_rad_s"
        );
    }

    #[test]
    fn given_a_spec_without_mode_or_period_then_it_reads_as_absolute_at_50_ms() {
        let mut v: serde_json::Value = serde_json::from_str(&ok().to_json()).unwrap();
        let action = v["action"].as_object_mut().unwrap();
        action.remove("mode");
        action.remove("period_s");
        let s: PolicySpec = serde_json::from_value(v).unwrap();
        assert_eq!(s.action.mode, ActionMode::Absolute);
        assert_eq!(s.action.period_s, DEFAULT_POLICY_PERIOD_S);
    }

    #[test]
    fn given_an_increment_spec_then_the_setpoint_moves_by_at_most_rate_times_period() {
        let mut s = ok();
        s.action.mode = ActionMode::Increment {
            max_rate_rad_s: 0.4,
        };
        s.action.period_s = 0.05;
        s.validate().unwrap();
        let json = s.to_json();
        assert!(
            json.contains("\"increment\"") && json.contains("max_rate_rad_s"),
            "{json}"
        );
        let back: PolicySpec = serde_json::from_str(&json).unwrap();
        assert_eq!(back.action, s.action);
        let prev = [4.71, 0.3];
        let q = s.setpoint_rad([1.0, -0.5], prev);
        assert!((q[0] - (4.71 + 0.02)).abs() < 1e-12, "{q:?}");
        assert!((q[1] - (0.3 - 0.01)).abs() < 1e-12, "{q:?}");
        // Saturated actions move by the bound; a NaN component holds that joint.
        let q = s.setpoint_rad([7.0, f32::NAN], prev);
        assert!((q[0] - 4.73).abs() < 1e-12 && q[1] == 0.3, "{q:?}");
        // At a limit the increment is clamped.
        let lim = s.joint_limits.clone();
        let q = s.setpoint_rad([-1.0, 1.0], [lim.min_rad[0], lim.max_rad[1]]);
        assert_eq!(q, [lim.min_rad[0], lim.max_rad[1]]);
        "increment:abc".parse::<ActionMode>().unwrap_err();
        assert_eq!("increment:0.4".parse::<ActionMode>(), Ok(s.action.mode));
        assert_eq!(s.action.mode.name(), "increment:0.4");
    }

    #[test]
    fn action_map_spans_the_limits_and_clamps() {
        let s = ok();
        let lim = &s.joint_limits;
        // Within the limits after the final clamp (mid ± half can round an ulp either way).
        for (a, edge) in [(-1.0, lim.min_rad), (1.0, lim.max_rad)] {
            let q = s.setpoint_rad([a, a], [0.0; 2]);
            for i in 0..2 {
                assert!((lim.min_rad[i]..=lim.max_rad[i]).contains(&q[i]), "{q:?}");
                assert!((q[i] - edge[i]).abs() < 1e-12, "{q:?}");
            }
        }
        let past = s.setpoint_rad([1.5, -1.5], [0.0; 2]);
        assert!(past[0] <= lim.max_rad[0] && past[1] >= lim.min_rad[1]);
        assert_eq!(s.action.map([5.0, -5.0]), s.action.map([1.0, -1.0]));
        let mid = s.action.map([0.0, 0.0]);
        assert!((mid[0] - 4.7).abs() < 1e-12 && mid[1].abs() < 1e-12);
    }

    #[test]
    fn normalise_applies_offset_and_scale() {
        let s = ok();
        let obs = [0.2f32, 0.13, 0.03, 0.235, 0.085, 0.335, 0.135];
        let mut out = [0.0f32; 7];
        s.normalise_into(&obs, &mut out);
        for v in out {
            assert!((v - 1.0).abs() < 1e-6, "{out:?}");
        }
    }

    #[test]
    fn sha256_hex_matches_a_known_digest() {
        assert_eq!(
            sha256_hex(b"abc"),
            "ba7816bf8f01cfea414140de5dae2223b00361a396177a9cb410ff61f20015ad"
        );
    }
}

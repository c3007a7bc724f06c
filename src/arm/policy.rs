//! The DDPG actor μ(ξ) (paper Sec. III-B, Fig. 3) at run time: `arm_policy.onnx` through ONNX
//! Runtime (`ort`), described by `arm_policy.json` ([`PolicySpec`]).
//!
//! [`ArmPolicy::load`] refuses anything it cannot vouch for, each with its own error: a
//! missing or unreadable file, a spec that does not validate, an .onnx whose sha256 is not
//! the spec's, a file ONNX Runtime cannot parse, and input/output names, element types or
//! shapes that differ from the spec. [`ArmPolicy::act`] then maps an [`Observation`] to two
//! joint set-points: normalise (spec offsets/scales), run, check the output is finite, map
//! `a ∈ [−1, 1]²` to `mid + half_range·a` inside the joint limits. It never panics; what it
//! returns on failure is for the [`super::shield`] to act on.
//!
//! Sessions run single-threaded: the actor is a few thousand multiply-adds, and a thread
//! pool's wake-ups would cost more than the arithmetic (and compete with the flight loop).

use std::path::{Path, PathBuf};

use ort::session::Session;
use ort::session::builder::GraphOptimizationLevel;
use ort::value::{TensorElementType, TensorRef, ValueType};

use super::observation::{MAX_LEN, Observation, ObservationKind};
use super::ort_runtime::{self, RuntimeError};
use super::spec::{PolicySpec, SpecError, sha256_hex};

/// Why a policy could not be loaded or run.
#[derive(Debug, thiserror::Error)]
pub enum PolicyError {
    #[error("policy model {path} does not exist: train one with `osprey train --out {path}`")]
    ModelMissing { path: PathBuf },
    #[error("policy model {path}: cannot read it: {message}")]
    ModelRead { path: PathBuf, message: String },
    #[error(transparent)]
    Spec(#[from] SpecError),
    #[error(
        "policy model {path} has sha256 {found}, but its spec records {expected}: the .onnx and the .json do not belong together"
    )]
    ShaMismatch {
        path: PathBuf,
        expected: String,
        found: String,
    },
    #[error(transparent)]
    Runtime(#[from] RuntimeError),
    #[error("policy model {path} is not a model ONNX Runtime can load: {message}")]
    CorruptModel { path: PathBuf, message: String },
    #[error("policy model {which}: the spec names {expected:?}, the model has {found:?}")]
    NameMismatch {
        which: &'static str,
        expected: String,
        found: Vec<String>,
    },
    #[error(
        "policy model {which} {name:?}: the spec says float32 {expected:?}, the model has {found}"
    )]
    ShapeMismatch {
        which: &'static str,
        name: String,
        expected: Vec<i64>,
        found: String,
    },
    #[error("observation is {found}, the policy was trained on {expected}")]
    ObservationKind {
        expected: ObservationKind,
        found: ObservationKind,
    },
    #[error("policy inference failed: {message}")]
    Inference { message: String },
    #[error("policy output {values:?} is not two finite numbers")]
    BadOutput { values: Vec<f32> },
}

/// A loaded, checked policy. Not `Sync`: one owner runs it (ort's `run` takes `&mut`).
pub struct ArmPolicy {
    session: Session,
    spec: PolicySpec,
}

impl std::fmt::Debug for ArmPolicy {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ArmPolicy")
            .field("spec", &self.spec)
            .finish_non_exhaustive()
    }
}

fn describe(t: &ValueType) -> String {
    match t {
        ValueType::Tensor { ty, shape, .. } => format!("{ty:?} {:?}", &**shape),
        other => format!("{other}"),
    }
}

impl ArmPolicy {
    /// Loads `onnx_path` and its spec `json_path`, checking one against the other.
    pub fn load(onnx_path: &Path, json_path: &Path) -> Result<ArmPolicy, PolicyError> {
        let spec = PolicySpec::load(json_path)?;
        let bytes = std::fs::read(onnx_path).map_err(|e| match e.kind() {
            std::io::ErrorKind::NotFound => PolicyError::ModelMissing {
                path: onnx_path.to_owned(),
            },
            _ => PolicyError::ModelRead {
                path: onnx_path.to_owned(),
                message: e.to_string(),
            },
        })?;
        Self::from_bytes(&bytes, spec, onnx_path)
    }

    /// As [`ArmPolicy::load`] with the model already in memory (`path` is only for messages).
    pub fn from_bytes(
        bytes: &[u8],
        spec: PolicySpec,
        path: &Path,
    ) -> Result<ArmPolicy, PolicyError> {
        spec.validate()?;
        let found = sha256_hex(bytes);
        if found != spec.onnx_sha256 {
            return Err(PolicyError::ShaMismatch {
                path: path.to_owned(),
                expected: spec.onnx_sha256.clone(),
                found,
            });
        }
        let env = ort_runtime::environment()?;
        let corrupt = |message: String| PolicyError::CorruptModel {
            path: path.to_owned(),
            message,
        };
        let session = Session::builder(&env)
            .map_err(|e| corrupt(e.to_string()))?
            .with_optimization_level(GraphOptimizationLevel::All)
            .map_err(|e| corrupt(e.to_string()))?
            .with_intra_threads(1)
            .map_err(|e| corrupt(e.to_string()))?
            .with_inter_threads(1)
            .map_err(|e| corrupt(e.to_string()))?
            .commit_from_memory(bytes)
            .map_err(|e| corrupt(e.to_string()))?;
        for (which, outlets, want) in [
            ("input", session.inputs(), &spec.input),
            ("output", session.outputs(), &spec.output),
        ] {
            let names: Vec<String> = outlets.iter().map(|o| o.name().to_owned()).collect();
            let [outlet] = outlets else {
                return Err(PolicyError::NameMismatch {
                    which,
                    expected: want.name.clone(),
                    found: names,
                });
            };
            if outlet.name() != want.name {
                return Err(PolicyError::NameMismatch {
                    which,
                    expected: want.name.clone(),
                    found: names,
                });
            }
            let ok = matches!(
                outlet.dtype(),
                ValueType::Tensor { ty: TensorElementType::Float32, shape, .. }
                    if **shape == *want.shape
            );
            if !ok {
                return Err(PolicyError::ShapeMismatch {
                    which,
                    name: want.name.clone(),
                    expected: want.shape.clone(),
                    found: describe(outlet.dtype()),
                });
            }
        }
        Ok(ArmPolicy { session, spec })
    }

    pub fn spec(&self) -> &PolicySpec {
        &self.spec
    }

    /// The network's raw output for an already normalised input row (`kind.len()` values):
    /// the actor's `a`, before the action mapping. For tests and tools comparing with the
    /// trainer's own forward pass.
    pub fn forward_normalised(&mut self, input: &[f32]) -> Result<[f32; 2], PolicyError> {
        let n = self.spec.observation.kind.len();
        if input.len() != n {
            return Err(PolicyError::Inference {
                message: format!("input row has {} values, the model takes {n}", input.len()),
            });
        }
        let inference = |e: ort::Error| PolicyError::Inference {
            message: e.to_string(),
        };
        let tensor = TensorRef::from_array_view(([1usize, n], input)).map_err(inference)?;
        let outputs = self.session.run(ort::inputs![tensor]).map_err(inference)?;
        // Not `outputs[0]`: indexing would panic if a runtime returned no output.
        let Some(value) = outputs.values().next() else {
            return Err(PolicyError::Inference {
                message: "the model returned no output".into(),
            });
        };
        let (_, data) = value.try_extract_tensor::<f32>().map_err(inference)?;
        match *data {
            [a0, a1] if a0.is_finite() && a1.is_finite() => Ok([a0, a1]),
            _ => Err(PolicyError::BadOutput {
                values: data.to_vec(),
            }),
        }
    }

    /// Joint set-points [η₁d, η₂d] (rad) for observation `obs`, given the set-points of
    /// the previous policy period (`previous_rad`; an increment model moves from them, an
    /// absolute one ignores them).
    pub fn act(
        &mut self,
        obs: &Observation,
        previous_rad: [f64; 2],
    ) -> Result<[f64; 2], PolicyError> {
        let a = self.action(obs)?;
        Ok(self.spec.setpoint_rad(a, previous_rad))
    }

    /// The actor's output `a ∈ [−1, 1]²` for observation `obs` (normalised, run, checked
    /// finite), before the action mapping.
    pub fn action(&mut self, obs: &Observation) -> Result<[f32; 2], PolicyError> {
        let expected = self.spec.observation.kind;
        if obs.kind() != expected {
            return Err(PolicyError::ObservationKind {
                expected,
                found: obs.kind(),
            });
        }
        let n = expected.len();
        // On the stack: 48 bytes, no allocation.
        let mut input = [0.0f32; MAX_LEN];
        self.spec.normalise_into(obs.as_slice(), &mut input[..n]);
        self.forward_normalised(&input[..n])
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use crate::arm::onnx::{self, Activation};
    use crate::arm::spec::tests::example;

    /// A random 7→64→64→2 actor, its ONNX bytes and a matching spec.
    pub(crate) fn random_policy(
        seed: u64,
    ) -> (Vec<(onnx::Dense, Activation)>, Vec<u8>, PolicySpec) {
        let layers = onnx::random_mlp(&[7, 64, 64, 2], seed);
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let spec = example(sha256_hex(&bytes));
        (layers, bytes, spec)
    }

    fn write(dir: &Path, bytes: &[u8], spec: &PolicySpec) -> (PathBuf, PathBuf) {
        let (m, j) = (dir.join("p.onnx"), dir.join("p.json"));
        std::fs::write(&m, bytes).unwrap();
        std::fs::write(&j, spec.to_json()).unwrap();
        (m, j)
    }

    /// Uniform in [−1.5, 1.5): inputs a little past the normalised range.
    fn rng(seed: u64) -> impl FnMut() -> f32 {
        let mut r = crate::rng::Rng::new(seed);
        move || (r.uniform() * 3.0 - 1.5) as f32
    }

    #[test]
    fn given_an_exported_mlp_then_ort_equals_the_plain_rust_forward_pass_on_1000_inputs() {
        let (layers, bytes, spec) = random_policy(11);
        let mut p = ArmPolicy::from_bytes(&bytes, spec, Path::new("mem.onnx")).unwrap();
        let mut r = rng(99);
        let mut worst = 0.0f32;
        for _ in 0..1000 {
            let x: Vec<f32> = (0..7).map(|_| r()).collect();
            let want = onnx::forward(&layers, &x).unwrap();
            let got = p.forward_normalised(&x).unwrap();
            for i in 0..2 {
                worst = worst.max((got[i] - want[i]).abs());
            }
        }
        println!("max |ort − reference| over 1000 inputs: {worst:e}");
        assert!(worst <= 1e-5, "{worst}");
    }

    #[test]
    fn given_an_observation_when_acting_then_normalise_run_and_map_compose() {
        let (layers, bytes, spec) = random_policy(12);
        let mut p = ArmPolicy::from_bytes(&bytes, spec.clone(), Path::new("mem.onnx")).unwrap();
        let raw = [0.1f32, 0.02, -0.12, 0.1, -0.2, 0.15, -0.1];
        let obs = Observation::from_slice(ObservationKind::Paper, &raw).unwrap();
        let q = p.act(&obs, [0.0; 2]).unwrap();
        let mut n = [0.0f32; 7];
        spec.normalise_into(&raw, &mut n);
        let a = onnx::forward(&layers, &n).unwrap();
        let want = spec.setpoint_rad([a[0], a[1]], [0.0; 2]);
        assert!(
            (q[0] - want[0]).abs() < 1e-4 && (q[1] - want[1]).abs() < 1e-4,
            "{q:?} {want:?}"
        );
        let lim = &spec.joint_limits;
        for (i, qi) in q.iter().enumerate() {
            assert!((lim.min_rad[i]..=lim.max_rad[i]).contains(qi));
        }
        // The wrong observation kind is refused, not silently truncated.
        let ext = Observation::from_slice(ObservationKind::Extended, &[0.0; 12]).unwrap();
        assert!(matches!(
            p.act(&ext, [0.0; 2]),
            Err(PolicyError::ObservationKind { .. })
        ));
    }

    #[test]
    fn given_matching_files_when_loading_then_the_policy_runs() {
        let dir = tempfile::tempdir().unwrap();
        let (_, bytes, spec) = random_policy(13);
        let (m, j) = write(dir.path(), &bytes, &spec);
        let mut p = ArmPolicy::load(&m, &j).unwrap();
        assert_eq!(p.spec(), &spec);
        assert!(p.forward_normalised(&[0.0; 7]).is_ok());
    }

    #[test]
    fn given_a_missing_model_file_then_load_says_to_train_one() {
        let dir = tempfile::tempdir().unwrap();
        let (_, bytes, spec) = random_policy(14);
        let (m, j) = write(dir.path(), &bytes, &spec);
        std::fs::remove_file(&m).unwrap();
        let e = ArmPolicy::load(&m, &j).unwrap_err();
        assert!(matches!(e, PolicyError::ModelMissing { .. }), "{e}");
        assert!(e.to_string().contains("osprey train"), "{e}");
        // A missing spec is the spec's own error.
        std::fs::remove_file(&j).unwrap();
        assert!(matches!(
            ArmPolicy::load(&m, &j),
            Err(PolicyError::Spec(SpecError::Read { .. }))
        ));
    }

    #[test]
    fn given_a_model_changed_after_its_spec_then_load_reports_the_sha_mismatch() {
        let dir = tempfile::tempdir().unwrap();
        let (_, bytes, spec) = random_policy(15);
        let (_, j) = write(dir.path(), &bytes, &spec);
        // Another (valid) model in place of the first one.
        let (_, other, _) = random_policy(16);
        let m = dir.path().join("p.onnx");
        std::fs::write(&m, &other).unwrap();
        let e = ArmPolicy::load(&m, &j).unwrap_err();
        assert!(matches!(e, PolicyError::ShaMismatch { .. }), "{e}");
        assert!(e.to_string().contains(&spec.onnx_sha256));
    }

    #[test]
    fn given_a_corrupted_model_with_its_own_hash_then_load_reports_it_corrupt() {
        let dir = tempfile::tempdir().unwrap();
        let (_, mut bytes, _) = random_policy(17);
        bytes.truncate(bytes.len() / 2);
        let spec = example(sha256_hex(&bytes));
        let (m, j) = write(dir.path(), &bytes, &spec);
        let e = ArmPolicy::load(&m, &j).unwrap_err();
        assert!(matches!(e, PolicyError::CorruptModel { .. }), "{e}");
        assert!(e.to_string().contains("p.onnx"));
    }

    #[test]
    fn given_a_model_of_another_shape_then_load_reports_the_shape() {
        // An actor for the extended observation (12 inputs) under a paper-ξ spec (7).
        let layers = onnx::random_mlp(&[12, 16, 2], 18);
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let spec = example(sha256_hex(&bytes));
        let e = ArmPolicy::from_bytes(&bytes, spec, Path::new("m.onnx")).unwrap_err();
        match &e {
            PolicyError::ShapeMismatch {
                which,
                expected,
                found,
                ..
            } => {
                assert_eq!(*which, "input");
                assert_eq!(expected, &vec![-1, 7]);
                assert!(found.contains("12"), "{found}");
            }
            other => panic!("{other}"),
        }
        // Three outputs instead of two.
        let layers = onnx::random_mlp(&[7, 16, 3], 19);
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let e =
            ArmPolicy::from_bytes(&bytes, example(sha256_hex(&bytes)), Path::new("m")).unwrap_err();
        assert!(
            matches!(
                e,
                PolicyError::ShapeMismatch {
                    which: "output",
                    ..
                }
            ),
            "{e}"
        );
    }

    #[test]
    fn given_other_tensor_names_then_load_reports_the_names() {
        let layers = onnx::random_mlp(&[7, 16, 2], 20);
        let bytes = onnx::export_mlp("xi", "action", &layers).unwrap();
        let e =
            ArmPolicy::from_bytes(&bytes, example(sha256_hex(&bytes)), Path::new("m")).unwrap_err();
        match e {
            PolicyError::NameMismatch {
                which,
                expected,
                found,
            } => {
                assert_eq!((which, expected.as_str()), ("input", "obs"));
                assert_eq!(found, ["xi"]);
            }
            other => panic!("{other}"),
        }
    }

    #[test]
    fn given_an_extended_observation_policy_then_it_loads_and_acts() {
        let layers = onnx::random_mlp(&[12, 32, 2], 22);
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let mut spec = example(sha256_hex(&bytes));
        spec.input.shape = vec![-1, 12];
        spec.observation.kind = ObservationKind::Extended;
        spec.observation.offset = vec![0.0; 12];
        spec.observation.scale = vec![1.0; 12];
        let mut p = ArmPolicy::from_bytes(&bytes, spec.clone(), Path::new("ext")).unwrap();
        let mut r = rng(5);
        let x: Vec<f32> = (0..12).map(|_| r()).collect();
        let obs = Observation::from_slice(ObservationKind::Extended, &x).unwrap();
        let a = onnx::forward(&layers, &x).unwrap();
        let want = spec.setpoint_rad([a[0], a[1]], [0.0; 2]);
        let got = p.act(&obs, [0.0; 2]).unwrap();
        assert!((got[0] - want[0]).abs() < 1e-4 && (got[1] - want[1]).abs() < 1e-4);
    }

    #[test]
    fn given_nan_weights_then_the_output_is_a_bad_output_error() {
        let mut layers = onnx::random_mlp(&[7, 16, 2], 21);
        layers[1].0.bias[0] = f32::NAN;
        let bytes = onnx::export_mlp("obs", "action", &layers).unwrap();
        let mut p =
            ArmPolicy::from_bytes(&bytes, example(sha256_hex(&bytes)), Path::new("m")).unwrap();
        let obs = Observation::from_slice(ObservationKind::Paper, &[0.0; 7]).unwrap();
        assert!(matches!(
            p.act(&obs, [0.0; 2]),
            Err(PolicyError::BadOutput { .. })
        ));
    }
}

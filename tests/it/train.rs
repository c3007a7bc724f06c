//! Issue #8 (DDPG arm policy): `osprey train` and `osprey train --eval` through the real
//! binary, and the ONNX Runtime model against the candle actor it was exported from.

use std::path::Path;
use std::process::{Command, Output};

use serde_json::Value;

fn osprey(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run osprey")
}

const MODEL: &str = "models/arm_policy.onnx";

/// `osprey train --eval models/arm_policy.onnx --json` (100 targets, 500 steps each), run
/// once for the tests that read it.
fn shipped_eval() -> Option<Value> {
    static EVAL: std::sync::OnceLock<Option<Value>> = std::sync::OnceLock::new();
    EVAL.get_or_init(run_shipped_eval).clone()
}

fn run_shipped_eval() -> Option<Value> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    if !root.join(MODEL).exists() {
        // The model ships with the repository: only a stripped checkout lacks it.
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true but {MODEL} is missing"
        );
        eprintln!("skipped: no {MODEL}");
        return None;
    }
    let o = osprey(&["train", "--eval", MODEL, "--json"]);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "stderr: {stderr}");
    Some(serde_json::from_slice(&o.stdout).expect("one JSON object"))
}

#[test]
fn given_the_shipped_model_when_evaluated_then_it_reproduces_its_spec_and_meets_the_thresholds() {
    let Some(r) = shipped_eval() else { return };
    let spec: Value =
        serde_json::from_str(&std::fs::read_to_string("models/arm_policy.json").unwrap()).unwrap();
    let e = &spec["evaluation"];
    assert_eq!(r["eval_seed"], e["eval_seed"]);
    assert_eq!(r["n_targets"].as_u64(), Some(100));
    for key in [
        "ee_err_median_m",
        "ee_err_p95_m",
        "pitch_rms_rad",
        "baseline_pitch_rms_rad",
        "ratio",
    ] {
        let (got, want) = (r[key].as_f64().unwrap(), e[key].as_f64().unwrap());
        // Same seed, same model, same simulator: the same figures (up to float formatting).
        assert!(
            (got - want).abs() <= 1e-9 * want.abs().max(1e-6),
            "{key}: {got} vs recorded {want}"
        );
    }
    assert_eq!(r["crashed"].as_u64(), Some(0));
    // The thresholds the shipped model meets (on the same evaluation, so no second
    // 100-target run: each costs a minute of a test thread): final end-effector error median
    // ≤ 1 cm and p95 ≤ 2 cm, and RMS pitch during the reaches at least 2× lower than the IK
    // baseline's.
    let f = |k: &str| r[k].as_f64().unwrap();
    assert!(f("ee_err_median_m") <= 0.01, "{r}");
    assert!(f("ee_err_p95_m") <= 0.02, "{r}");
    assert!(f("ratio") >= 2.0, "{r}");
}

#[test]
fn given_a_missing_model_when_evaluated_then_the_error_names_it() {
    let o = osprey(&["train", "--eval", "models/nope.onnx", "--json"]);
    assert_ne!(o.status.code(), Some(0));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("nope"), "{stderr}");
}

#[cfg(not(feature = "train"))]
#[test]
fn given_no_train_feature_when_training_then_it_says_how_to_rebuild() {
    let o = osprey(&["train", "--episodes", "1", "--out", "/tmp/never.onnx"]);
    assert_eq!(o.status.code(), Some(2));
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(stderr.contains("--features train"), "{stderr}");
}

/// The exported actor through ONNX Runtime equals candle's forward pass on 1000 random
/// observations (≤ 1e-5).
#[cfg(feature = "train")]
#[test]
fn given_an_exported_actor_when_run_by_onnx_runtime_then_it_equals_the_candle_forward_pass() {
    use osprey::arm::ArmPolicy;
    use osprey::arm::observation::ObservationKind;
    use osprey::arm::onnx::export_mlp;
    use osprey::arm::spec::{JointLimitsSpec, PolicySpec, TrainingSpec, sha256_hex};
    use osprey_sitl::motive::rng::Rng;
    use osprey_sitl::train::ddpg::{Agent, DdpgConfig};
    use osprey_sitl::train::trainer;

    for kind in [
        ObservationKind::Paper,
        ObservationKind::Extended,
        ObservationKind::ExtendedIk,
    ] {
        let scaling = trainer::scaling(kind);
        let agent = Agent::new(DdpgConfig::default(), scaling.clone(), 42).unwrap();
        let bytes = export_mlp("obs", "action", &trainer::actor_layers(&agent).unwrap()).unwrap();
        let limits = JointLimitsSpec {
            min_rad: [3.15, -2.6],
            max_rad: [6.25, 2.6],
        };
        let mut spec = PolicySpec::for_mlp(
            kind,
            limits,
            sha256_hex(&bytes),
            TrainingSpec {
                command: "test".into(),
                seed: 42,
                episodes: 0,
                wall_s: 0.0,
                git_rev: "test".into(),
            },
        );
        spec.observation.offset = scaling.offset.clone();
        spec.observation.scale = scaling.scale.clone();
        let mut policy =
            ArmPolicy::from_bytes(&bytes, spec.clone(), Path::new("mem.onnx")).unwrap();
        let mut rng = Rng::new(7);
        let mut worst = 0.0f32;
        for _ in 0..1000 {
            // Raw observations over a few times the scaled ranges.
            let raw: Vec<f32> = (0..kind.len())
                .map(|i| scaling.offset[i] + scaling.scale[i] * (4.0 * rng.uniform() as f32 - 2.0))
                .collect();
            let want = agent.act(&raw).unwrap();
            let mut n = vec![0.0f32; kind.len()];
            spec.normalise_into(&raw, &mut n);
            let got = policy.forward_normalised(&n).unwrap();
            for j in 0..2 {
                worst = worst.max((got[j] - want[j]).abs());
            }
        }
        assert!(worst <= 1e-5, "{kind}: largest difference {worst}");
    }
}

//! One arm-policy inference through ONNX Runtime (target: ≤ 10 µs median), including the
//! normalisation, the input tensor's creation, the run, the output extraction and the action
//! mapping: `ArmPolicy::act`. The model is a 7→64→64→2 actor (ReLU, ReLU, tanh) with
//! random weights, exported by `arm::onnx` — the same graph shape `osprey train` writes.
//! The observation varies per iteration so nothing is cached. `shipped_*` does the same with
//! the shipped model (`models/arm_policy.onnx`, its `extended-ik` observation: 14 inputs,
//! one IK solve per step, two 64-unit hidden layers).

use std::hint::black_box;
use std::path::Path;

use criterion::{Criterion, criterion_group, criterion_main};
use osprey::arm::observation::{Observation, ObservationKind};
use osprey::arm::onnx::{export_mlp, random_mlp};
use osprey::arm::spec::{JointLimitsSpec, PolicySpec, TrainingSpec, sha256_hex};
use osprey::arm::{ArmGeometry, ArmPolicy, ArmState, JointAngles};

fn policy() -> ArmPolicy {
    let layers = random_mlp(&[7, 64, 64, 2], 0x9e37_79b9_7f4a_7c15);
    let bytes = export_mlp("obs", "action", &layers).expect("export");
    let limits = JointLimitsSpec {
        min_rad: [3.15, -2.6],
        max_rad: [6.25, 2.6],
    };
    let mut spec = PolicySpec::for_mlp(
        ObservationKind::Paper,
        limits,
        sha256_hex(&bytes),
        TrainingSpec {
            command: "benches/policy_inference.rs (random weights)".into(),
            seed: 0,
            episodes: 0,
            wall_s: 0.0,
            git_rev: osprey::GIT_REV.into(),
        },
    );
    spec.observation.scale = vec![0.25; 7];
    ArmPolicy::from_bytes(&bytes, spec, Path::new("bench.onnx")).expect("policy loads")
}

/// The arm state of call `k`: pitch and shoulder wobble by up to 63 mrad so that no two
/// consecutive calls see the same input. Also returns the wobble.
fn wobbling(k: u32, joint_limits: osprey::arm::JointLimits) -> (ArmState, f64) {
    let wobble = f64::from(k % 64) * 1e-3;
    let state = ArmState {
        pitch_rad: 0.01 + wobble,
        pitch_rate_rad_s: 0.0,
        joints: JointAngles::new(4.71 + wobble, 0.2),
        joint_rates_rad_s: [0.0; 2],
        target_xz_m: [0.15, -0.12],
        joint_limits,
    };
    (state, wobble)
}

fn inference(c: &mut Criterion) {
    let mut p = policy();
    // 64 observations, cycled: inputs change every call.
    let obs: Vec<Observation> = (0..64)
        .map(|i| {
            let v = [0.01 * i as f32, 0.0, -0.13, 0.02, -0.23, 0.15, -0.12];
            Observation::from_slice(ObservationKind::Paper, &v).expect("finite")
        })
        .collect();
    let mut i = 0usize;
    c.bench_function("policy_act", |b| {
        b.iter(|| {
            i = (i + 1) % obs.len();
            black_box(p.act(black_box(&obs[i]), [4.71, 0.0]).expect("inference"))
        })
    });
    // The whole arm step the flight loop does: kinematics → ξ → act.
    let arm = ArmGeometry::new(0.13, 0.105);
    let mut k = 0u32;
    c.bench_function("policy_observe_and_act", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let (state, _) = wobbling(k, p.spec().joint_limits.limits());
            let obs = Observation::build(ObservationKind::Paper, &arm, &state).expect("finite");
            black_box(p.act(black_box(&obs), [4.71, 0.0]).expect("inference"))
        })
    });
}

fn shipped(c: &mut Criterion) {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut p = ArmPolicy::load(
        &root.join("models/arm_policy.onnx"),
        &root.join("models/arm_policy.json"),
    )
    .expect("the shipped policy loads");
    let kind = p.spec().observation.kind;
    let arm = ArmGeometry::new(0.135, 0.105);
    let limits = p.spec().joint_limits.limits();
    let mut k = 0u32;
    c.bench_function("shipped_policy_observe_and_act", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let (state, wobble) = wobbling(k, limits);
            let obs = Observation::build(kind, &arm, &state).expect("finite");
            black_box(
                p.act(black_box(&obs), [4.71 + wobble, 0.2])
                    .expect("inference"),
            )
        })
    });
}

criterion_group!(benches, inference, shipped);
criterion_main!(benches);

//! The DDPG arm policy in the wire-mode SITL (the `osprey fly` code path): a mission `reach`
//! towards the object Motive streams, driven by a policy loaded from `arm.policy_onnx`.
//! A policy that returns NaN is caught by the shield (the arm holds its pose) and the
//! policy guard (event, then benched), and the vehicle flies on; a finite policy moves the
//! arm to its output. Small hand-made models (`export_mlp`), not the shipped one.

use std::path::PathBuf;

use osprey::arm::ObservationKind;
use osprey::arm::onnx::{Activation, Dense, export_mlp};
use osprey::arm::spec::{JointLimitsSpec, PolicySpec, TrainingSpec, sha256_hex};
use osprey::config::Config;
use osprey::runtime::mission::{ArmTask, TaskKind};
use osprey_sitl::fast::Scenario;
use osprey_sitl::wire::{self, WireFlight, WireOptions};

const REACH_AT_S: f64 = 7.0;

/// A 7→2 tanh layer: zero weights and `bias` give the constant action tanh(bias); a NaN
/// weight gives NaN whatever the input.
fn model(bias: [f32; 2], nan: bool) -> (Vec<u8>, PolicySpec) {
    let mut weight = vec![0.0; 14];
    if nan {
        weight[3] = f32::NAN;
    }
    let layer = Dense {
        n_in: 7,
        n_out: 2,
        weight,
        bias: bias.to_vec(),
    };
    let bytes = export_mlp("obs", "action", &[(layer, Activation::Tanh)]).unwrap();
    let limits = JointLimitsSpec {
        min_rad: [3.15, -2.6],
        max_rad: [6.25, 2.6],
    };
    let spec = PolicySpec::for_mlp(
        ObservationKind::Paper,
        limits,
        sha256_hex(&bytes),
        TrainingSpec {
            command: "test".into(),
            seed: 1,
            episodes: 1,
            wall_s: 0.0,
            git_rev: "test".into(),
        },
    );
    (bytes, spec)
}

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("osprey-wire-policy-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// 14 s hover (take-off to 1 m in 5 s) with a `reach` at 7 s towards the object body.
fn fly(tag: &str, bytes: &[u8], spec: &PolicySpec) -> (WireFlight, PathBuf) {
    let d = dir(tag);
    let onnx = d.join("p.onnx");
    std::fs::write(&onnx, bytes).unwrap();
    std::fs::write(d.join("p.json"), spec.to_json()).unwrap();
    let mut cfg = Config::default();
    cfg.arm.policy_onnx = Some(onnx.display().to_string());
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = format!("wire-policy-{tag}");
    s.duration_s = 14.0;
    s.payload.clear();
    let opts = WireOptions {
        log_dir: d.clone(),
        object_body: Some("object".into()),
        arm_tasks: Some(vec![ArmTask {
            t_s: REACH_AT_S,
            task: TaskKind::Reach,
            goal_rad: None,
            offset_m: [0.0; 3],
        }]),
        ..WireOptions::default()
    };
    (wire::run(&s, &cfg, &opts).unwrap(), d)
}

fn assert_flew_on(f: &WireFlight) {
    let c = &f.card;
    assert!(!c.crashed, "{c:?}");
    assert!(c.pos_max_m < 0.15, "pos_max_m {}", c.pos_max_m);
    assert_eq!(
        f.report.final_phase,
        Some(osprey::runtime::mission::Phase::Done),
        "{:?}",
        f.report.errors
    );
    // Never a non-finite goal handed to the servo thread.
    assert!(!f.report.arm_goals_sent.is_empty());
    assert!(
        f.report
            .arm_goals_sent
            .iter()
            .flatten()
            .all(|x| x.is_finite())
    );
}

#[test]
fn given_a_nan_policy_in_wire_mode_when_reaching_then_the_arm_holds_the_guard_fires_and_it_flies_on()
 {
    let (bytes, spec) = model([0.0, 0.0], true);
    let (f, d) = fly("nan", &bytes, &spec);
    let c = &f.card;
    eprintln!("{}", serde_json::to_string(c).unwrap_or_default());
    assert_flew_on(&f);
    assert_eq!(c.failsafes, ["policy_failure"], "{:?}", f.report.errors);
    // Shielded on each failing tick until the guard latched (3 in a row), then benched.
    assert_eq!(f.report.policy_ticks, 3);
    assert_eq!(f.report.policy_fallbacks, 3);
    let log = osprey::log::reader::read_file(&f.report.log_path).unwrap();
    assert_eq!(log.policy.len(), 3);
    assert!(log.policy.iter().all(|p| p.msg.shielded));
    assert!(log.policy.iter().all(|p| p.msg.observation.len() == 7));
    let said = |t: &str| log.events.iter().any(|e| e.msg.message.contains(t));
    assert!(said("shield drives the arm for the rest of the flight"));
    // The arm held the pose it had when the reach began.
    let t_reach = log
        .policy
        .first()
        .map(|p| p.msg.t_s)
        .unwrap_or(f64::INFINITY);
    let at_reach = log.arm.iter().find(|a| a.msg.t_s >= t_reach).unwrap();
    let moved = log
        .arm
        .iter()
        .filter(|a| a.msg.t_s >= t_reach)
        .map(|a| {
            (a.msg.present_rad.eta1 - at_reach.msg.present_rad.eta1)
                .abs()
                .max((a.msg.present_rad.eta2 - at_reach.msg.present_rad.eta2).abs())
        })
        .fold(0.0, f64::max);
    eprintln!("largest joint excursion after the reach began: {moved:.4} rad");
    assert!(moved < 0.02, "{moved}");
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn given_a_finite_policy_in_wire_mode_when_reaching_then_the_arm_goes_to_its_output() {
    let (bytes, spec) = model([0.2, -0.3], false);
    let want = spec.setpoint_rad([0.2f32.tanh(), (-0.3f32).tanh()], [0.0; 2]);
    let (f, d) = fly("finite", &bytes, &spec);
    let c = &f.card;
    eprintln!("{}", serde_json::to_string(c).unwrap_or_default());
    assert_flew_on(&f);
    assert!(c.failsafes.is_empty(), "{:?}", c.failsafes);
    // The policy ran once per its 50 ms period through the reach (7 s to the mission's end
    // at 14 s: ≈ 140 runs).
    assert!(
        (120..=145).contains(&f.report.policy_ticks),
        "{}",
        f.report.policy_ticks
    );
    assert_eq!(f.report.policy_fallbacks, 0);
    let log = osprey::log::reader::read_file(&f.report.log_path).unwrap();
    assert_eq!(log.policy.len() as u64, f.report.policy_ticks);
    let last = log.policy.last().unwrap();
    assert!(!last.msg.shielded && last.msg.observation.len() == 7);
    let arm = log
        .arm
        .iter()
        .rev()
        .find(|a| a.msg.t_s <= last.msg.t_s)
        .unwrap();
    let got = [arm.msg.present_rad.eta1, arm.msg.present_rad.eta2];
    eprintln!("policy set-point {want:?}, arm at {got:?}");
    assert!(
        (got[0] - want[0]).abs() < 0.03 && (got[1] - want[1]).abs() < 0.03,
        "{got:?} vs {want:?}"
    );
    let _ = std::fs::remove_dir_all(&d);
}

/// The shipped model (`models/arm_policy.onnx`, from `osprey train`, or `OSPREY_POLICY_ONNX`)
/// when present: a reach
/// to a point in the arm's workspace, measured from the log's last observation (ξ holds the
/// end effector and the target in the body x–z plane). Prints "skipped" without the model.
#[test]
fn given_the_shipped_policy_in_wire_mode_when_reaching_then_the_end_effector_gets_there() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let onnx = std::env::var_os("OSPREY_POLICY_ONNX")
        .map(PathBuf::from)
        .unwrap_or_else(|| root.join("models/arm_policy.onnx"));
    if !onnx.exists() {
        // The model ships with the repository: only a stripped checkout lacks it.
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true but {} is missing",
            onnx.display()
        );
        println!("skipped: no {}", onnx.display());
        return;
    }
    let d = dir("shipped");
    let mut cfg = Config::default();
    cfg.arm.policy_onnx = Some(onnx.display().to_string());
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = "wire-policy-shipped".into();
    s.duration_s = 14.0;
    s.payload.clear();
    // The object rests where the hanging end effector was on the ground; 0.688 m above it
    // and 0.15 m ahead is (0.157, −0.198) m from the shoulder once the vehicle hovers at 1 m.
    let offset_z = 0.688;
    let opts = WireOptions {
        log_dir: d.clone(),
        object_body: Some("object".into()),
        arm_tasks: Some(vec![ArmTask {
            t_s: REACH_AT_S,
            task: TaskKind::Reach,
            goal_rad: None,
            offset_m: [0.15, 0.0, offset_z],
        }]),
        ..WireOptions::default()
    };
    let f = wire::run(&s, &cfg, &opts).unwrap();
    eprintln!("{}", serde_json::to_string(&f.card).unwrap_or_default());
    assert_flew_on(&f);
    let log = osprey::log::reader::read_file(&f.report.log_path).unwrap();
    let last = log.policy.last().unwrap();
    let o: Vec<f64> = last
        .msg
        .observation
        .iter()
        .map(|v| f64::from(v.unwrap_or(f32::NAN)))
        .collect();
    let err = ((o[3] - o[5]).powi(2) + (o[4] - o[6]).powi(2)).sqrt();
    let shielded = log.policy.iter().filter(|p| p.msg.shielded).count();
    eprintln!(
        "target ({:.3}, {:.3}) m, end effector ({:.3}, {:.3}) m: error {err:.4} m; {} policy ticks, {shielded} shielded",
        o[5],
        o[6],
        o[3],
        o[4],
        log.policy.len()
    );
    // Measured with the shipped model (extended-ik, increment:0.2, 300 episodes): 0.0140 m
    // after the 7 s of reach this flight leaves it, at 0.2 rad/s (the extended model before
    // it: 0.0169 m; the absolute-action one: 0.028–0.031 m); its own evaluation (25 s per
    // reach, no shield, no pty, no wire) reports a 0.0019 m median.
    assert!(err < 0.05, "end-effector error {err} m");
    assert_eq!(shielded, 0);
    let _ = std::fs::remove_dir_all(&d);
}

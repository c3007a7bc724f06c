//! `osprey arm check` / `osprey arm move`: the real binary against the emulated servo bus on
//! a pty.

use std::process::{Command, Output};

use osprey::config::ArmConfig;
use osprey_sitl::servo::{EmulatedBus, EmulatorConfig, JointMount, Physics, PhysicsClock};

fn emulator(initial: [f64; 2]) -> EmulatedBus {
    let c = ArmConfig::default();
    let mounts = [&c.joint1, &c.joint2]
        .iter()
        .map(|j| JointMount {
            servo_id: j.servo_id,
            zero_ticks: j.zero_ticks,
            zero_angle_rad: j.zero_angle_rad,
            direction: f64::from(j.direction),
        })
        .collect();
    EmulatedBus::spawn(EmulatorConfig {
        mounts,
        initial_joint_rad: initial.to_vec(),
        physics: Physics::Standalone,
        baud: None,
        // The binary under test waits for the arm in wall time: the servos move in it too.
        clock: PhysicsClock::Wall,
    })
    .unwrap()
}

/// Runs `osprey ARGS --config C`, C giving the bus exchange 250 ms instead of the vehicle's
/// 20 ms: the emulated servos answer from a thread on a shared (and, on CI, occasionally
/// paused) machine, and a late answer there is not what these tests are about (timeouts are
/// tested in `dynamixel_pty.rs`; the silent servo below is still named, only later).
fn osprey(args: &[&str]) -> Output {
    let dir = std::path::Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli_arm");
    std::fs::create_dir_all(&dir).unwrap();
    // One file per call: the tests run in parallel, and a file rewritten under a reader
    // would read empty.
    static N: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
    let n = N.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    let config = dir.join(format!("pty-bus-{n}.toml"));
    std::fs::write(&config, "[arm]\ntimeout_ms = 250\n").unwrap();
    Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(args)
        .arg("--config")
        .arg(&config)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run osprey")
}

fn text(b: &[u8]) -> String {
    String::from_utf8_lossy(b).into_owned()
}

#[test]
fn check_reports_both_servos_as_json() {
    let emu = emulator([4.71, 0.5]);
    let port = emu.path().to_str().unwrap().to_owned();
    let o = osprey(&["arm", "check", "--port", &port, "--json"]);
    assert_eq!(o.status.code(), Some(0), "stderr: {}", text(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let servos = v["servos"].as_array().unwrap();
    assert_eq!(servos.len(), 2);
    assert_eq!(servos[0]["id"], 1);
    assert_eq!(servos[0]["model"], 1000);
    assert_eq!(servos[0]["position_ticks"], 2048);
    assert!((servos[1]["position_rad"].as_f64().unwrap() - 0.5).abs() < 0.002);
    assert!((servos[1]["input_voltage_v"].as_f64().unwrap() - 12.0).abs() < 0.05);
    assert_eq!(servos[1]["hardware_errors"].as_array().unwrap().len(), 0);
    assert_eq!(v["stats"]["link"]["timeouts"], 0);
}

#[test]
fn check_exits_1_naming_the_servo_that_did_not_answer() {
    let emu = emulator([4.71, 0.0]);
    emu.bus().servo_mut(2).unwrap().faults.silent = true;
    let port = emu.path().to_str().unwrap().to_owned();
    let o = osprey(&["arm", "check", "--port", &port]);
    assert_eq!(o.status.code(), Some(1));
    let e = text(&o.stderr);
    assert!(e.contains("servo id 2 did not answer ping"), "{e}");
    assert!(!e.contains("servo id 1"), "{e}");
    // The servo that answered is still reported in full.
    let out = text(&o.stdout);
    assert!(out.contains("servo id 1 (joint1): model 1000"), "{out}");
    assert!(out.contains("servo id 2 (joint2): FAIL"), "{out}");
}

#[test]
fn check_names_a_hardware_error() {
    let emu = emulator([4.71, 0.0]);
    emu.bus().servo_mut(1).unwrap().inject_overload();
    let port = emu.path().to_str().unwrap().to_owned();
    let o = osprey(&["arm", "check", "--port", &port, "--json"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("servo id 1 reports a hardware error: overload"),
        "{}",
        text(&o.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["servos"][0]["hardware_errors"][0], "overload");
}

#[test]
fn check_on_a_missing_port_fails_naming_it() {
    let o = osprey(&["arm", "check", "--port", "/dev/osprey-no-such-tty"]);
    assert_eq!(o.status.code(), Some(1));
    assert!(
        text(&o.stderr).contains("/dev/osprey-no-such-tty"),
        "{}",
        text(&o.stderr)
    );
}

#[test]
fn move_goes_slowly_to_the_joints_and_holds() {
    let emu = emulator([4.71, 0.0]);
    let port = emu.path().to_str().unwrap().to_owned();
    let o = osprey(&["arm", "move", "--port", &port, "--joints", "4.81,-0.1"]);
    assert_eq!(o.status.code(), Some(0), "stderr: {}", text(&o.stderr));
    let q = emu.bus().joint_angles_rad();
    assert!(
        (q[0] - 4.81).abs() < 0.005 && (q[1] + 0.1).abs() < 0.005,
        "{q:?}"
    );
    let bus = emu.bus();
    let s1 = bus.servo(1).unwrap();
    assert!(s1.torque_on(), "holds");
    // Bench profile velocity (0.3 rad/s), not the flight one.
    assert_eq!(s1.table.get(112), 13);
    let out = text(&o.stdout);
    assert!(out.contains("arrived in"), "{out}");
}

#[test]
fn move_rejects_a_malformed_joint_list() {
    let o = osprey(&["arm", "move", "--port", "/dev/null", "--joints", "4.8"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        text(&o.stderr).contains("two angles"),
        "{}",
        text(&o.stderr)
    );
}

/// `osprey arm runtime`: the library the policy runs on, from where it came; an explicit
/// ORT_DYLIB_PATH that names no file is an error naming it (never silently replaced).
#[test]
fn runtime_names_the_library_or_the_bad_path() {
    let bin = env!("CARGO_BIN_EXE_osprey");
    let o = Command::new(bin)
        .args(["arm", "runtime"])
        .env_remove("ORT_DYLIB_PATH")
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(
        out.contains("ONNX Runtime 1.") && out.contains("libonnxruntime.so"),
        "{out}"
    );
    // The file it found, given explicitly, is taken as given.
    let path = out
        .split(" from ")
        .nth(1)
        .unwrap()
        .split(" (")
        .next()
        .unwrap();
    let o = Command::new(bin)
        .args(["arm", "runtime"])
        .env("ORT_DYLIB_PATH", path)
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(0));
    assert!(String::from_utf8_lossy(&o.stdout).contains("(EnvVar)"));
    let o = Command::new(bin)
        .args(["arm", "runtime"])
        .env("ORT_DYLIB_PATH", "/nonexistent/libonnxruntime.so")
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(1));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains("ORT_DYLIB_PATH=/nonexistent/libonnxruntime.so"),
        "{err}"
    );
}

//! Wire-mode SITL through the real binary (issue 9 acceptance): `osprey sitl --json` flies
//! `paper-lemniscate` with the companion runtime against the emulated autopilot, Motive and
//! servo bus (lockstep) and meets the [control] thresholds; its flight log is written to
//! `--log-dir`; and a SIGKILL mid-flight (realtime) loses at most the last second of it.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use osprey::log::reader::{self, Completeness};
use osprey::log::writer::unix_now_ns;
use serde_json::Value;

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("osprey-sitl-wire-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn mcap_in(d: &Path) -> Option<PathBuf> {
    std::fs::read_dir(d)
        .ok()?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
}

/// Wait until the flight log `child` is writing under `d` shows `what` (`done`) as read back
/// from disk — a truncated file reads up to its last flush — and return its path. Panics,
/// naming `what`, if `child` exits first or 120 s pass.
fn wait_for_log(
    d: &Path,
    child: &mut std::process::Child,
    what: &str,
    done: impl Fn(&reader::FlightLogData) -> bool,
) -> PathBuf {
    let started = Instant::now();
    loop {
        if let Some(path) = mcap_in(d)
            && reader::read_file(&path).is_ok_and(|data| done(&data))
        {
            return path;
        }
        if let Some(status) = child.try_wait().unwrap() {
            panic!("osprey sitl ended ({status}) before its log showed {what}");
        }
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "no {what} in the log under {} after 120 s",
            d.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64()
        .unwrap_or_else(|| panic!("{k} not a number in {v}"))
}

/// `osprey sitl --json ARGS --log-dir D`: it succeeds and prints one scorecard.
fn sitl_json(args: &[&str], d: &Path) -> Value {
    let o = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(["sitl", "--json"])
        .args(args)
        .arg("--log-dir")
        .arg(d)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let v: Value = serde_json::from_str(stdout.trim()).unwrap();
    eprintln!("{v}");
    v
}

#[test]
fn osprey_sitl_flies_the_paper_lemniscate_in_wire_mode_within_the_control_thresholds() {
    let d = dir("lemniscate");
    let v = sitl_json(&[], &d);
    assert_eq!(v["mode"], "wire");
    assert_eq!(v["scenario"], "paper-lemniscate");
    assert_eq!(v["crashed"], false);
    assert_eq!(v["failsafes"], Value::Array(vec![]), "{v}");
    assert!(num(&v, "pos_rms_m") <= 0.03, "{v}");
    assert!(num(&v, "mass_settle_s") <= 3.0, "{v}");
    assert!(num(&v, "mass_step_settle_s") <= 3.0, "{v}");
    assert!(num(&v, "mass_final_rel_err") < 0.05, "{v}");
    assert!(num(&v, "sim_s") >= 70.0);
    // Measured, not asserted against a target here (a loaded CI machine): present and sane.
    assert!(
        num(&v, "latency_p50_us") > 0.0 && num(&v, "latency_p99_us") >= num(&v, "latency_p50_us")
    );
    let frames = num(&v, "frames_rx");
    assert!(frames >= 70.0 * 120.0, "{frames} frames");
    assert!(num(&v, "setpoints_tx") >= 65.0 * 120.0);
    let log = mcap_in(&d).expect("a flight log in --log-dir");
    let name = log.file_name().unwrap().to_string_lossy().to_string();
    assert!(name.ends_with("-paper-lemniscate.mcap"), "{name}");
    let data = reader::read_file(&log).unwrap();
    assert!(data.is_complete(), "{}", data.describe());
    assert_eq!(data.count("/setpoint") as f64, num(&v, "setpoints_tx"));
    let _ = std::fs::remove_dir_all(&d);
}

/// The runtime's ArduPilot path (GUIDED_NOGPS, its thrust mapping and mode numbers), flown
/// end to end with the same config and mission: only `--autopilot` changes. The emulator's
/// ArduPilot personality refuses PX4's mode numbers, so a companion left on the PX4 profile
/// would never engage.
#[test]
fn osprey_sitl_flies_the_paper_lemniscate_against_the_ardupilot_personality() {
    let d = dir("ardupilot");
    let v = sitl_json(&["--autopilot", "ardupilot"], &d);
    assert_eq!(v["autopilot"], "emulated-ardupilot");
    assert_eq!(v["crashed"], false);
    assert_eq!(v["failsafes"], Value::Array(vec![]), "{v}");
    assert!(num(&v, "pos_rms_m") <= 0.03, "{v}");
    assert!(num(&v, "mass_step_settle_s") <= 3.0, "{v}");
    assert!(num(&v, "sim_s") >= 70.0);
    assert!(num(&v, "setpoints_tx") >= 65.0 * 120.0);
    let log = mcap_in(&d).expect("a flight log in --log-dir");
    let data = reader::read_file(&log).unwrap();
    assert!(data.is_complete(), "{}", data.describe());
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn osprey_sitl_refuses_an_unknown_autopilot_and_autopilot_in_fast_mode() {
    for args in [
        &["sitl", "--autopilot", "betaflight"][..],
        &["sitl", "--fast", "--autopilot", "px4"][..],
    ] {
        let o = Command::new(env!("CARGO_BIN_EXE_osprey"))
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("--autopilot"), "{args:?}: {err}");
    }
}

#[test]
fn a_wire_sitl_killed_mid_flight_leaves_a_log_that_reads_back_to_within_a_second() {
    // "Within a second" of the time it ran: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused(
        "a_wire_sitl_killed_mid_flight_leaves_a_log_that_reads_back_to_within_a_second",
        3,
        a_wire_sitl_killed_mid_flight_leaves_a_log_that_reads_back_to_within_a_second_once,
    );
}

fn a_wire_sitl_killed_mid_flight_leaves_a_log_that_reads_back_to_within_a_second_once() {
    let d = dir("kill");
    let mut child = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args([
            "sitl",
            "--realtime",
            "--scenario",
            "hover-payload-steps",
            "--log-dir",
        ])
        .arg(&d)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Killed once 3.3 s of flight (396 ticks at 120 Hz) has reached the disk, whatever the
    // machine's load did to the wall time that took. The kill then lands just after a
    // flush; the worst phase (mid-interval) is flight_log's
    // a_killed_writer_loses_at_most_the_last_second.
    let path = wait_for_log(&d, &mut child, "396 ticks on disk", |data| {
        data.count("/timing") >= 396
    });
    let kill_unix_ns = unix_now_ns();
    child.kill().unwrap(); // SIGKILL: no destructor, no flush, no footer
    child.wait().unwrap();
    let data = reader::read_file(&path).unwrap();
    assert!(
        matches!(data.completeness(), Completeness::Truncated { .. }),
        "{}",
        data.describe()
    );
    let last = data.last_log_time_ns.expect("ticks were read back");
    let lost_ms = (kill_unix_ns as i128 - last as i128) as f64 * 1e-6;
    let ticks = data.count("/timing");
    eprintln!(
        "killed wire SITL: {ticks} ticks read back, the last {lost_ms:.0} ms before the kill"
    );
    assert!(
        (0.0..=1000.0).contains(&lost_ms),
        "log ends {lost_ms:.0} ms before the kill"
    );
    assert!(ticks >= 120, "{ticks} ticks");
    for topic in [
        "/estimate",
        "/reference",
        "/control/errors",
        "/control/adaptive",
        "/mocap/vehicle",
    ] {
        assert_eq!(data.count(topic), ticks, "{topic}");
    }
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn given_a_wire_flight_when_sigterm_arrives_then_the_companion_lands_disarms_and_reports() {
    let d = dir("sigterm");
    let mut child = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args([
            "sitl",
            "--realtime",
            "--json",
            "--scenario",
            "hover-payload-steps",
            "--log-dir",
        ])
        .arg(&d)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    // Stopped in the hover, as the log on disk shows: the take-off to 1 m done, and past the
    // first pick at 10 s (1300 ticks at 120 Hz), so the scenario's pick-and-drop check has a
    // step to judge and the run can pass it.
    wait_for_log(&d, &mut child, "1300 ticks, hovering at 1 m", |data| {
        data.count("/timing") >= 1300 && data.estimate.iter().any(|e| e.msg.pos_w_m.z > 0.95)
    });
    // SAFETY: sending a signal to our own child by its pid.
    let rc = unsafe { libc::kill(child.id() as libc::pid_t, libc::SIGTERM) };
    assert_eq!(rc, 0);
    let o = child.wait_with_output().unwrap();
    assert!(o.status.success(), "{:?}", o.status);
    let v: Value = serde_json::from_str(String::from_utf8_lossy(&o.stdout).trim()).unwrap();
    assert_eq!(v["crashed"], false, "{v}");
    // Stopped well before the scenario's 50 s.
    assert!(num(&v, "sim_s") < 30.0, "{v}");
    let data = reader::read_file(&mcap_in(&d).unwrap()).unwrap();
    assert!(data.is_complete(), "{}", data.describe());
    let said = |text: &str| data.events.iter().any(|e| e.msg.message.contains(text));
    assert!(said("operator stop: landing"), "no operator-stop event");
    assert!(said("disarmed: mission done"), "no disarm");
    // It was flying when stopped, and ended on the ground.
    let z: Vec<f64> = data.estimate.iter().map(|e| e.msg.pos_w_m.z).collect();
    let top = z.iter().copied().fold(f64::MIN, f64::max);
    let last = *z.last().unwrap();
    assert!(top > 0.9, "top {top}");
    assert!(last < 0.45, "ended at z = {last}");
    let _ = std::fs::remove_dir_all(&d);
}

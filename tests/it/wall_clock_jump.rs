//! The wall clock jumping (issue 11), injected: the `osprey sitl` binary (wire mode: the
//! companion runtime and the emulators in one process) runs under libfaketime with the
//! monotonic clock left alone (`DONT_FAKE_MONOTONIC=1`) and its wall clock stepped mid-flight
//! by rewriting `FAKETIME_TIMESTAMP_FILE` (re-read on every call: `FAKETIME_NO_CACHE=1`),
//! with MAVLink 2 signing on both ends and required by both. Signing timestamps are wall
//! time; the companion's `Signer` keeps them strictly increasing, and the emulated
//! autopilot's signer (the mavlink crate's) keeps its own. Asserted: the flight completes
//! with its scorecard, no failsafe, no crash, and the log reads back complete with a tick
//! record for every tick the runtime ran.
//!
//! Needs libfaketime (Debian `libfaketime`; `.ci/run` installs it): without it the tests say
//! "skipped" — and fail when `CI=true`.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use osprey::log::reader;
use serde_json::Value;

const SCENARIO: &str = r#"
name = "clock-jump"
description = "hover at 1 m while the wall clock steps"
duration_s = DURATION
seed = 1

[takeoff]
height_m = 1.0
duration_s = 4.0

[figure]
kind = "hover"

[arm]
knots = [[0.0, 4.71, 0.0], [4.0, 4.95, 0.25]]
"#;

fn libfaketime() -> Option<PathBuf> {
    if let Ok(p) = std::env::var("OSPREY_LIBFAKETIME") {
        return Some(PathBuf::from(p)).filter(|p| p.exists());
    }
    [
        "/usr/lib/x86_64-linux-gnu/faketime/libfaketimeMT.so.1",
        "/usr/lib/aarch64-linux-gnu/faketime/libfaketimeMT.so.1",
        "/usr/lib/faketime/libfaketimeMT.so.1",
    ]
    .iter()
    .map(PathBuf::from)
    .find(|p| p.exists())
}

/// libfaketime, or `None` after saying "skipped" (a failure on CI, which installs it).
fn need_libfaketime(test: &str) -> Option<PathBuf> {
    let lib = libfaketime();
    if lib.is_none() {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "{test}: libfaketime is missing on CI (apt-get install libfaketime)"
        );
        eprintln!("{test}: skipped (no libfaketime; apt-get install libfaketime)");
    }
    lib
}

fn dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("osprey-clock-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Replace the offset file atomically (a reader must never see it empty).
fn set_offset(file: &Path, spec: &str) {
    let tmp = file.with_extension("tmp");
    std::fs::write(&tmp, format!("{spec}\n")).unwrap();
    std::fs::rename(&tmp, file).unwrap();
}

struct Setup {
    dir: PathBuf,
    offset: PathBuf,
    lib: PathBuf,
}

impl Setup {
    /// A flight of `duration_s` (mission time: take-off, hover, then the landing).
    fn new(tag: &str, lib: PathBuf, duration_s: f64) -> Self {
        use std::os::unix::fs::PermissionsExt;
        let dir = dir(tag);
        let key = dir.join("mavlink.key");
        std::fs::write(&key, format!("{}\n", "5a".repeat(32))).unwrap();
        std::fs::set_permissions(&key, std::fs::Permissions::from_mode(0o600)).unwrap();
        std::fs::write(
            dir.join("osprey.toml"),
            format!(
                "[autopilot]\nsigning_key_file = {:?}\nrequire_signing = true\n",
                key.display().to_string()
            ),
        )
        .unwrap();
        std::fs::write(
            dir.join("clock-jump.toml"),
            SCENARIO.replace("DURATION", &format!("{duration_s:.1}")),
        )
        .unwrap();
        let offset = dir.join("faketime.rc");
        set_offset(&offset, "+0");
        Self { dir, offset, lib }
    }

    fn command(&self, realtime: bool) -> Command {
        let mut c = Command::new(env!("CARGO_BIN_EXE_osprey"));
        c.arg("sitl")
            .arg("--json")
            .arg("--scenario")
            .arg(self.dir.join("clock-jump.toml"))
            .arg("--config")
            .arg(self.dir.join("osprey.toml"))
            .arg("--log-dir")
            .arg(self.dir.join("logs"));
        if realtime {
            c.arg("--realtime");
        }
        c.env("LD_PRELOAD", &self.lib)
            .env("FAKETIME_TIMESTAMP_FILE", &self.offset)
            .env("FAKETIME_NO_CACHE", "1")
            .env("DONT_FAKE_MONOTONIC", "1")
            .stdout(Stdio::piped())
            .stderr(Stdio::piped());
        c
    }

    fn log_bytes(&self) -> u64 {
        std::fs::read_dir(self.dir.join("logs"))
            .ok()
            .and_then(|r| {
                r.filter_map(Result::ok)
                    .find(|e| e.path().extension().is_some_and(|x| x == "mcap"))
            })
            .and_then(|e| e.metadata().ok())
            .map_or(0, |m| m.len())
    }

    fn log_path(&self) -> PathBuf {
        std::fs::read_dir(self.dir.join("logs"))
            .unwrap()
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .expect("a flight log")
    }
}

impl Drop for Setup {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

/// The child's wall clock really moves with the file: `date +%s` under the same preload.
fn check_faketime_works(s: &Setup) {
    let date = |spec: &str| {
        set_offset(&s.offset, spec);
        let o = Command::new("date")
            .arg("+%s")
            .env("LD_PRELOAD", &s.lib)
            .env("FAKETIME_TIMESTAMP_FILE", &s.offset)
            .env("FAKETIME_NO_CACHE", "1")
            .env("DONT_FAKE_MONOTONIC", "1")
            .output()
            .unwrap();
        String::from_utf8_lossy(&o.stdout)
            .trim()
            .parse::<i64>()
            .unwrap()
    };
    let (a, b) = (date("+0"), date("+3600"));
    assert!(
        (b - a - 3600).abs() <= 2,
        "libfaketime did not step: {a} → {b}"
    );
    set_offset(&s.offset, "+0");
}

struct Outcome {
    card: Value,
    /// Wall time the child ran after the step, s.
    after_step_s: f64,
    wall_s: f64,
    ticks_logged: u64,
    ticks_run: u64,
}

/// Run the flight; once its log has grown past `trigger_bytes` (it is flying), step the
/// wall clock to `spec`.
fn fly_and_step(s: &Setup, realtime: bool, trigger_bytes: u64, spec: &str) -> Outcome {
    let started = Instant::now();
    let mut child: Child = s.command(realtime).spawn().unwrap();
    let deadline = started + Duration::from_secs(if realtime { 120 } else { 90 });
    let mut stepped_at = None;
    while child.try_wait().unwrap().is_none() {
        assert!(Instant::now() < deadline, "the flight did not end");
        if stepped_at.is_none() && s.log_bytes() >= trigger_bytes {
            set_offset(&s.offset, spec);
            stepped_at = Some(Instant::now());
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    let ended = Instant::now();
    let o = child.wait_with_output().unwrap();
    let stdout = String::from_utf8_lossy(&o.stdout);
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{stdout}\n{stderr}");
    let stepped_at = stepped_at.expect("the flight ended before its log reached the trigger");
    let card: Value = serde_json::from_str(stdout.trim())
        .unwrap_or_else(|e| panic!("no scorecard ({e}): {stdout}\n{stderr}"));
    let log = reader::read_file(&s.log_path()).unwrap();
    assert!(log.is_complete(), "{}", log.describe());
    let end = log.end.clone().expect("the log's closing record");
    let ticks_run: u64 = end["run.ticks"].parse().unwrap();
    // The mission ran to its end and landed: the mission's own events say so.
    for want in ["mission complete: landing", "disarmed: mission done"] {
        assert!(
            log.events.iter().any(|e| e.msg.message.contains(want)),
            "no {want:?} in the log; scorecard {card}; events: {:?}",
            log.events
                .iter()
                .filter(|e| !e.msg.message.starts_with("arm Joints"))
                .map(|e| format!("{:.2} {}: {}", e.msg.t_s, e.msg.name, e.msg.message))
                .collect::<Vec<_>>()
        );
    }
    Outcome {
        card,
        after_step_s: ended.duration_since(stepped_at).as_secs_f64(),
        wall_s: ended.duration_since(started).as_secs_f64(),
        ticks_logged: log.count("/timing") as u64,
        ticks_run,
    }
}

fn check(o: &Outcome, what: &str, min_sim_s: f64) {
    let c = &o.card;
    eprintln!(
        "{what}: {:.1} s wall ({:.2} s after the step), {} / {} ticks, {c}",
        o.wall_s, o.after_step_s, o.ticks_logged, o.ticks_run
    );
    assert_eq!(c["crashed"], false, "{c}");
    assert_eq!(c["failsafes"], Value::Array(vec![]), "{what}: {c}");
    assert!(c["sim_s"].as_f64().unwrap() >= min_sim_s, "{c}");
    assert!(c["pos_max_m"].as_f64().unwrap() < 0.05, "{c}");
    // Every tick in the log, and the flight went on well past the step.
    assert_eq!(o.ticks_logged, o.ticks_run);
    // A tick on every frame received (120 Hz stream, 120 Hz loop), but the one the run
    // ended on (the mission was done).
    assert!(o.ticks_run as f64 + 1.0 >= c["frames_rx"].as_f64().unwrap());
    // Mid-flight: a good part of the run (take-off ≈ 5 % in, landing the last ≈ 15 %)
    // came after the step.
    assert!(
        o.after_step_s > 0.3 * o.wall_s,
        "stepped too late: {:.2} of {:.2} s",
        o.after_step_s,
        o.wall_s
    );
}

fn row(id: &str, fault: &str, o: &Outcome) {
    let Ok(dir) = std::env::var("OSPREY_CAMPAIGN_DIR") else {
        return;
    };
    let c = &o.card;
    let line = format!(
        "| {fault} | none needed: flight timing is on the monotonic/simulated clock; signing timestamps stay increasing | none | flew on; mission flown and landed; signed both ways, required both ways | – | {:.3} | – | – | {} / {} | {:.1} | {:.1} |\n",
        c["pos_max_m"].as_f64().unwrap_or(f64::NAN),
        o.ticks_logged,
        o.ticks_run,
        c["sim_s"].as_f64().unwrap_or(f64::NAN),
        o.wall_s,
    );
    let _ = std::fs::create_dir_all(&dir);
    let _ = std::fs::write(Path::new(&dir).join(format!("{id}.md")), line);
}

#[test]
fn given_the_companions_wall_clock_stepped_an_hour_forward_then_back_mid_flight_then_the_signed_flight_completes()
 {
    let Some(lib) = need_libfaketime("wall clock jump") else {
        return;
    };
    // Lockstep runs ~15× faster than the wall: 40 s of mission is ~3 s of wall, and the
    // log (flushed every 0.5 s) has its first chunks well before the middle.
    let s = Setup::new("lockstep", lib, 40.0);
    check_faketime_works(&s);
    // Forward: the companion's signing timestamps jump an hour ahead with the clock.
    let fwd = fly_and_step(&s, false, 100_000, "+3600");
    check(&fwd, "+1 h", 40.0);
    row(
        "15a",
        "companion wall clock +1 h mid-flight (libfaketime, lockstep)",
        &fwd,
    );
    // Backward: from an hour ahead to now, i.e. −1 h mid-flight; the signer must not go
    // back with it (the autopilot would drop every frame as a replay and the link would go
    // silent: heartbeat_lost and the autopilot's own setpoint-loss failsafe).
    set_offset(&s.offset, "+3600");
    let _ = std::fs::remove_dir_all(s.dir.join("logs"));
    let back = fly_and_step(&s, false, 100_000, "+0");
    check(&back, "−1 h", 40.0);
    row(
        "15b",
        "companion wall clock −1 h mid-flight (libfaketime, lockstep)",
        &back,
    );
}

#[test]
fn given_a_realtime_flight_when_the_wall_clock_steps_back_an_hour_then_it_completes() {
    let Some(lib) = need_libfaketime("wall clock jump, realtime") else {
        return;
    };
    // A real-time flight on the wall clock (its servo exchanges have a 250 ms bound): judged
    // on an attempt the host ran through (CI on 4342e28 failed it with a servo_fault).
    let o = osprey_sitl::host::unless_host_paused("wall_clock_jump realtime", 3, || {
        let s = Setup::new("realtime", lib.clone(), 8.0);
        set_offset(&s.offset, "+3600");
        // The log grows ~100 kB per second of flight: step a few seconds in.
        let o = fly_and_step(&s, true, 300_000, "+0");
        check(&o, "realtime −1 h", 8.0);
        o
    });
    row(
        "15c",
        "companion wall clock −1 h mid-flight (libfaketime, realtime)",
        &o,
    );
}

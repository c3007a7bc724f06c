//! `osprey fly` — the binary — against the wire world in real time, stopped by SIGTERM in
//! flight. The stop lands the vehicle, waits for the disarm at most
//! `guards.shutdown_disarm_wait_s` (and not at all once the autopilot is silent), then exits
//! with code 1 naming the signal and how the flight ended, its log closed and complete.
//! (The flight of the duplicated stream ran 157 s past its SIGTERM before it was killed.)

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use osprey::config::Config;
use osprey_sitl::fast::{GainSet, Scenario, companion_config};
use osprey_sitl::world::{Pacing, SimWorld, WorldConfig};

/// What the test can ask of the world's thread.
enum Ask {
    SilenceLink,
}

struct World {
    stop: Arc<AtomicBool>,
    /// Height above the start and armed, as the world last stepped.
    state: Arc<Mutex<(f64, bool)>>,
    ask: mpsc::Sender<Ask>,
    thread: Option<std::thread::JoinHandle<()>>,
    config: Config,
}

impl World {
    /// A real-time world stepping on its own thread, and the companion config for it.
    fn spawn() -> World {
        let scenario = Scenario::load("hover-payload-steps").unwrap();
        let mut wc = WorldConfig::new(scenario.clone());
        wc.pacing = Pacing::Realtime;
        wc.record_traffic = false;
        let mut world = SimWorld::spawn(wc).unwrap();
        let ep = world.endpoints().clone();
        let mut config = companion_config(&scenario, &Config::default(), GainSet::Default).unwrap();
        config.autopilot.connection = ep.mavlink.clone();
        config.mocap = osprey::config::MocapConfig {
            expected_rate_hz: scenario.mocap.rate_hz,
            ..ep.mocap.clone()
        };
        let stop = Arc::new(AtomicBool::new(false));
        let state = Arc::new(Mutex::new((0.0, false)));
        let (ask, asks) = mpsc::channel();
        let thread = {
            let (stop, state) = (stop.clone(), state.clone());
            std::thread::spawn(move || {
                let z0 = world.truth().state.pos_w_m.z;
                while !stop.load(Ordering::Relaxed) {
                    if world.step_mocap_period().is_err() {
                        break;
                    }
                    for a in asks.try_iter() {
                        match a {
                            Ask::SilenceLink => world
                                .flight_controller()
                                .expect("the emulator")
                                .set_link_silent(true),
                        }
                    }
                    let t = world.truth();
                    *state.lock().unwrap() = (t.state.pos_w_m.z - z0, t.armed);
                }
            })
        };
        World {
            stop,
            state,
            ask,
            thread: Some(thread),
            config,
        }
    }

    fn height_armed(&self) -> (f64, bool) {
        *self.state.lock().unwrap()
    }
}

impl Drop for World {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn dir(tag: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join(format!("cli_fly_stop_{tag}"));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

const MISSION: &str = r#"
name = "hover-stop"
description = "take off to 1 m and hover until stopped"
[preflight]
require_arm = false
min_mocap_rate_hz = 100.0
mocap_window_s = 0.5
[takeoff]
height_m = 1.0
duration_s = 3.0
[[trajectory]]
kind = "hover"
duration_s = 120.0
"#;

/// Start `osprey fly` on `cfg`, wait until it is airborne, SIGTERM it (after `before_stop`),
/// and wait for it to end. Returns (exit code, stderr, seconds from SIGTERM to exit, log).
fn fly_and_stop(
    w: &World,
    cfg: &Config,
    tag: &str,
    before_stop: impl FnOnce(),
) -> (Option<i32>, String, f64, PathBuf) {
    let d = dir(tag);
    let config = d.join("vehicle.toml");
    std::fs::write(&config, cfg.to_toml_string().unwrap()).unwrap();
    let mission = d.join("mission.toml");
    std::fs::write(&mission, MISSION).unwrap();
    let logs = d.join("flights");
    let mut child: Child = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(["fly", "--no-arm", "--config"])
        .arg(&config)
        .arg("--mission")
        .arg(&mission)
        .arg("--log-dir")
        .arg(&logs)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let reap = KillOnPanic(i32::try_from(child.id()).unwrap());
    // Stopped in the hover, not the climb: within 5 cm of the 1 m take-off height (the
    // preflight, engage and a 3 s climb).
    let until = Instant::now() + Duration::from_secs(30);
    while w.height_armed().0 < 0.95 {
        assert!(
            Instant::now() < until,
            "never reached the hover: {:?}",
            w.height_armed()
        );
        assert!(
            child.try_wait().unwrap().is_none(),
            "osprey fly ended early"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    before_stop();
    let pid = i32::try_from(child.id()).unwrap();
    // SAFETY: signalling our own child process.
    assert_eq!(unsafe { libc::kill(pid, libc::SIGTERM) }, 0);
    let sent = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if sent.elapsed() > Duration::from_secs(40) {
            let _ = child.kill();
            panic!("osprey fly still running 40 s after SIGTERM");
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    // Reaped: from here its pid is not ours to signal.
    std::mem::forget(reap);
    let took = sent.elapsed().as_secs_f64();
    let out = child.wait_with_output().unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    let log = std::fs::read_dir(&logs)
        .unwrap()
        .filter_map(|e| e.ok().map(|e| e.path()))
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a flight log");
    (status.code(), stderr, took, log)
}

/// A failed attempt leaves no `osprey fly` behind (it would fly on against a world that is
/// gone until its own guards end it).
struct KillOnPanic(i32);

impl Drop for KillOnPanic {
    fn drop(&mut self) {
        if std::thread::panicking() {
            // SAFETY: signalling our own child process (reaped or not, the pid is ours).
            unsafe { libc::kill(self.0, libc::SIGKILL) };
        }
    }
}

fn assert_log_complete(path: &Path) {
    let log = osprey::log::reader::read_file(path).unwrap();
    assert!(log.is_complete(), "{}", log.describe());
    assert!(
        log.count("/timing") > 100,
        "{} ticks logged",
        log.count("/timing")
    );
    assert!(
        log.events
            .iter()
            .any(|e| e.msg.message.contains("operator stop")),
        "no operator stop in the log"
    );
}

#[test]
fn given_sigterm_in_flight_when_it_lands_and_disarms_then_fly_exits_1_saying_so() {
    // A real-time flight with timing bounds: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused(
        "given_sigterm_in_flight_when_it_lands_and_disarms_then_fly_exits_1_saying_so",
        3,
        given_sigterm_in_flight_when_it_lands_and_disarms_then_fly_exits_1_saying_so_once,
    );
}

fn given_sigterm_in_flight_when_it_lands_and_disarms_then_fly_exits_1_saying_so_once() {
    let w = World::spawn();
    let (code, stderr, took, log) = fly_and_stop(&w, &w.config, "landed", || {});
    println!("{stderr}\nexit {code:?} {took:.1} s after SIGTERM");
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("flight stopped by SIGTERM: landed and disarmed"),
        "{stderr}"
    );
    // The emulated LAND: 1 m at 0.5 m/s, then the land detector; well inside the bound.
    assert!(took < 20.0, "{took:.1} s from SIGTERM to exit");
    assert!(!w.height_armed().1, "still armed");
    assert_log_complete(&log);
}

#[test]
fn given_sigterm_when_the_vehicle_is_still_armed_after_the_bound_then_fly_gives_up_and_says_why() {
    // A real-time flight with timing bounds: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused("given_sigterm_when_the_vehicle_is_still_armed_after_the_bound_then_fly_gives_up_and_says_why", 3, given_sigterm_when_the_vehicle_is_still_armed_after_the_bound_then_fly_gives_up_and_says_why_once);
}

fn given_sigterm_when_the_vehicle_is_still_armed_after_the_bound_then_fly_gives_up_and_says_why_once()
 {
    let w = World::spawn();
    let mut cfg = w.config.clone();
    cfg.guards.shutdown_disarm_wait_s = 1.0;
    let (code, stderr, took, log) = fly_and_stop(&w, &cfg, "bound", || {});
    println!("{stderr}\nexit {code:?} {took:.1} s after SIGTERM");
    assert_eq!(code, Some(1), "{stderr}");
    assert!(stderr.contains("flight stopped by SIGTERM"), "{stderr}");
    assert!(
        stderr.contains("still armed") && stderr.contains("shutdown_disarm_wait_s = 1 s"),
        "{stderr}"
    );
    // The 1 s bound, the LAND request's own exchange and the shutdown: a few seconds.
    assert!(took < 8.0, "{took:.1} s from SIGTERM to exit");
    assert_log_complete(&log);
}

#[test]
fn given_sigterm_when_the_autopilot_is_silent_then_fly_does_not_wait_for_a_disarm() {
    // A real-time flight with timing bounds: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused(
        "given_sigterm_when_the_autopilot_is_silent_then_fly_does_not_wait_for_a_disarm",
        3,
        given_sigterm_when_the_autopilot_is_silent_then_fly_does_not_wait_for_a_disarm_once,
    );
}

fn given_sigterm_when_the_autopilot_is_silent_then_fly_does_not_wait_for_a_disarm_once() {
    let w = World::spawn();
    let (code, stderr, took, log) = fly_and_stop(&w, &w.config, "silent", || {
        w.ask.send(Ask::SilenceLink).unwrap();
    });
    println!("{stderr}\nexit {code:?} {took:.1} s after SIGTERM");
    assert_eq!(code, Some(1), "{stderr}");
    assert!(
        stderr.contains("flight stopped by SIGTERM") && stderr.contains("silent"),
        "{stderr}"
    );
    // The heartbeat timeout (3 s) decides that it is silent; then no wait at all.
    assert!(took < 10.0, "{took:.1} s from SIGTERM to exit");
    assert_log_complete(&log);
}

//! Flight-log durability in wire mode (issue 11): a log directory that cannot take the log
//! is refused before anything is armed — before the autopilot link even opens — and a disk
//! that fills up in flight is flagged (`log_write_failed`, an error event) while the flight
//! goes on to its end. (SIGKILL mid-flight: `tests/it/sitl_wire.rs`.)
//!
//! A full disk is a real one: a small tmpfs mounted for the test, which needs root (CI runs as
//! root); elsewhere those tests print "skipped" and pass.

use std::io::Write as _;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::{Duration, Instant};

use osprey::config::Config;
use osprey::log::LogError;
use osprey::runtime::run::RunError;
use osprey_sitl::fast::Scenario;
use osprey_sitl::wire::{self, WireError, WireOptions};

fn scenario(tag: &str, mission_s: f64) -> Scenario {
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = format!("durability-{tag}");
    s.duration_s = mission_s;
    s.payload.clear();
    s
}

fn scratch(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("osprey-durability-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// A tmpfs of `kib` KiB mounted at a scratch directory, unmounted on drop.
struct Tmpfs {
    dir: PathBuf,
}

impl Tmpfs {
    fn mount(tag: &str, kib: u64) -> Option<Self> {
        let dir = scratch(tag);
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", &format!("size={kib}k"), "tmpfs"])
            .arg(&dir)
            .status()
            .is_ok_and(|s| s.success());
        if !ok {
            println!(
                "skipped: cannot mount a {kib} KiB tmpfs at {} (needs root)",
                dir.display()
            );
            let _ = std::fs::remove_dir_all(&dir);
            return None;
        }
        Some(Self { dir })
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.dir).status();
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn log_error(r: Result<wire::WireFlight, WireError>) -> LogError {
    match r {
        Err(WireError::Companion(RunError::Log(e))) => e,
        other => panic!("expected a flight-log refusal, got {other:?}"),
    }
}

fn mcap_in(d: &Path) -> Option<PathBuf> {
    std::fs::read_dir(d)
        .ok()?
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
}

#[test]
fn given_a_log_dir_that_cannot_be_a_directory_then_the_companion_refuses_before_the_link_opens() {
    let d = scratch("notadir");
    let file = d.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let started = Instant::now();
    let e = log_error(wire::run(
        &scenario("notadir", 10.0),
        &Config::default(),
        &WireOptions {
            log_dir: file.join("flights"),
            ..WireOptions::default()
        },
    ));
    let text = format!(
        "{e}: {}",
        std::error::Error::source(&e)
            .map(|s| s.to_string())
            .unwrap_or_default()
    );
    eprintln!("{text}");
    assert!(matches!(e, LogError::CreateDir { .. }), "{e:?}");
    assert!(
        text.contains("a-file/flights"),
        "names the directory: {text}"
    );
    // Refused up front: no heartbeat wait, no take-off (the world never stepped).
    assert!(started.elapsed() < Duration::from_secs(30));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn given_a_full_disk_then_the_companion_refuses_before_arming() {
    // 1 MiB: less than the 4 MiB the pre-flight check writes.
    let Some(fs) = Tmpfs::mount("full", 1024) else {
        return;
    };
    let e = log_error(wire::run(
        &scenario("full", 10.0),
        &Config::default(),
        &WireOptions {
            log_dir: fs.dir.clone(),
            ..WireOptions::default()
        },
    ));
    eprintln!("{e}");
    assert!(matches!(e, LogError::NoRoom { .. }), "{e:?}");
    assert!(e.to_string().contains("full disk"), "{e}");
    assert!(mcap_in(&fs.dir).is_none(), "no log started");
    // The probe does not stay behind.
    assert_eq!(std::fs::read_dir(&fs.dir).unwrap().count(), 0);
}

#[test]
fn given_the_disk_fills_in_flight_then_the_failure_is_flagged_and_the_flight_goes_on() {
    let Some(fs) = Tmpfs::mount("fills", 8 * 1024) else {
        return;
    };
    let dir = fs.dir.clone();
    let flight = std::thread::spawn(move || {
        wire::run(
            &scenario("fills", 20.0),
            &Config::default(),
            &WireOptions {
                log_dir: dir,
                ..WireOptions::default()
            },
        )
    });
    // Once the log is being written in flight, fill the disk. Not as soon as the file
    // exists: its opening (header, schemas, metadata) is written after the create, and a
    // disk that fills in between fails the log's creation, before any flight — a
    // different case. A log that has grown past its first flush is one the writer thread
    // is appending ticks to.
    let started = Instant::now();
    let size = |d: &Path| {
        mcap_in(d)
            .and_then(|p| std::fs::metadata(p).ok())
            .map_or(0, |m| m.len())
    };
    let mut first = 0;
    while started.elapsed() < Duration::from_secs(120) {
        let now = size(&fs.dir);
        if first == 0 {
            first = now;
        } else if now > first {
            break;
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    assert!(
        size(&fs.dir) > first && first > 0,
        "the log never grew past its opening ({first} bytes)"
    );
    let mut filler = std::fs::File::create(fs.dir.join("filler")).unwrap();
    let block = vec![0xa5u8; 64 << 10];
    let mut filled = 0u64;
    while filler
        .write_all(&block)
        .and_then(|()| filler.flush())
        .is_ok()
    {
        filled += block.len() as u64;
    }
    eprintln!("filled {} KiB", filled >> 10);
    let f = flight.join().unwrap().unwrap();
    let r = &f.report;
    eprintln!(
        "failsafes {:?}, errors {:?}, log {:?}",
        r.failsafes, r.errors, r.log
    );
    assert!(
        r.failsafes.iter().any(|x| x == "log_write_failed"),
        "{:?}",
        r.failsafes
    );
    assert!(
        r.errors
            .iter()
            .any(|e| e.contains("flight log: a write failed"))
    );
    assert!(r.log.as_ref().is_some_and(|l| l.flush_errors > 0));
    // The flight went on: no guard landed it, the mission ran to its end, it landed.
    assert!(!f.card.crashed);
    assert_eq!(r.final_phase, Some(osprey::runtime::mission::Phase::Done));
    assert!(
        f.card.sim_s > 20.0,
        "flew the whole mission: {} s",
        f.card.sim_s
    );
    let top = f.truth.iter().map(|t| t.pos_w_m.z).fold(f64::MIN, f64::max);
    let last = f.truth.last().unwrap().pos_w_m.z;
    assert!(
        top > 0.9 && (last - f.truth[0].pos_w_m.z).abs() < 0.05,
        "top {top}, last {last}"
    );
}

//! Real ArduPilot Copter SITL flying Osprey's coupled plant through its JSON physics
//! backend, with the companion on the `fly` code path (issue [firmware]). Needs
//! `OSPREY_ARDUPILOT_BIN` (ArduPilot's `build/sitl/bin/arducopter` inside its source tree,
//! built with `sitl/firmware/build-ardupilot.sh`); without it each test says it was skipped.

use std::path::PathBuf;

use osprey::config::Config;
use osprey_sitl::fast::Scenario;
use osprey_sitl::firmware::FirmwareSpec;
use osprey_sitl::wire::{self, WireOptions};

fn ardupilot_bin(test: &str) -> Option<PathBuf> {
    match std::env::var_os("OSPREY_ARDUPILOT_BIN") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            eprintln!(
                "{test}: SKIPPED: set OSPREY_ARDUPILOT_BIN to ArduPilot's build/sitl/bin/arducopter \
                 (sitl/firmware/README.md)"
            );
            None
        }
    }
}

/// The acceptance against real ArduPilot: GUIDED_NOGPS (ArduPilot's own pre-arm
/// checks, EKF3 on the companion's vision), take off, fly the paper's lemniscate, pick and
/// drop the payload, land in LAND and be disarmed by ArduPilot's land detector; lockstep,
/// faster than real time, pos RMS ≤ 5 cm, no failsafe.
#[test]
fn real_ardupilot_flies_the_paper_lemniscate_picks_drops_lands_and_disarms() {
    let Some(bin) =
        ardupilot_bin("real_ardupilot_flies_the_paper_lemniscate_picks_drops_lands_and_disarms")
    else {
        return;
    };
    let s = Scenario::load("paper-lemniscate").unwrap();
    let dir = std::env::temp_dir().join(format!("osprey-ardupilot-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let f = wire::run(
        &s,
        &Config::default(),
        &WireOptions {
            log_dir: dir.clone(),
            firmware: Some(FirmwareSpec::ArdupilotSitl(bin)),
            ..WireOptions::default()
        },
    )
    .unwrap();
    let c = &f.card;
    eprintln!("{}", serde_json::to_string(c).unwrap_or_default());
    assert_eq!(c.autopilot, "ardupilot-sitl");
    assert!(!c.crashed, "{c:?}");
    assert!(c.failsafes.is_empty(), "{:?}", c.failsafes);
    assert!(
        f.autopilot_failsafes.is_empty(),
        "{:?}",
        f.autopilot_failsafes
    );
    assert!(c.pos_rms_m <= 0.05, "pos_rms_m {}", c.pos_rms_m);
    assert!(c.pos_rms_pickdrop_m.is_some_and(|p| p <= 0.05), "{c:?}");
    // The mass estimate settles after each payload step (an EKF origin at 488 m once made
    // ArduPilot scale its thrust for thinner air: m̂ 7 % off, this 25.7 s).
    assert!(c.mass_step_settle_s.is_some_and(|s| s <= 3.0), "{c:?}");
    let ground = f.truth[0].pos_w_m.z;
    let top = f.truth.iter().map(|t| t.pos_w_m.z).fold(f64::MIN, f64::max);
    assert!(
        top > ground + 0.5,
        "never took off: top {top} m, ground {ground} m"
    );
    let last = f.truth.last().unwrap();
    assert!(
        (last.pos_w_m.z - ground).abs() < 0.05,
        "ended at z {}",
        last.pos_w_m.z
    );
    assert!(c.sim_s > s.duration_s, "{} s simulated", c.sim_s);
    assert!(
        c.wall_s < c.sim_s,
        "slower than real time: {} s wall",
        c.wall_s
    );
    // ArduPilot itself armed and disarmed (its STATUSTEXTs, in the companion's log).
    let log = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("the companion's log");
    let d = osprey::log::reader::read_file(&log).unwrap();
    let said = |what: &str| d.events.iter().any(|e| e.msg.message.contains(what));
    assert!(said("Arming motors"), "ArduPilot never said it armed");
    assert!(said("Disarming motors"), "ArduPilot never said it disarmed");
    assert!(
        said("is using external nav data"),
        "EKF3 never used the vision"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

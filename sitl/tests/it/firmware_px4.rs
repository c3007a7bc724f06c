//! Real PX4 SITL firmware flying Osprey's coupled plant, with the companion on the `fly`
//! code path (issue [firmware]). Needs `OSPREY_PX4_BIN` (PX4's `bin/px4`, built with
//! `sitl/firmware/build-px4.sh`); without it each test says it was skipped.

use std::path::PathBuf;

use osprey::config::Config;
use osprey_sitl::fast::Scenario;
use osprey_sitl::firmware::FirmwareSpec;
use osprey_sitl::wire::{self, WireOptions};

fn px4_bin(test: &str) -> Option<PathBuf> {
    match std::env::var_os("OSPREY_PX4_BIN") {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            eprintln!(
                "{test}: SKIPPED: set OSPREY_PX4_BIN to PX4's bin/px4 (sitl/firmware/README.md)"
            );
            None
        }
    }
}

/// The acceptance against real PX4: engage OFFBOARD (PX4's own arming checks, EKF2
/// fusing the companion's vision), take off, fly the paper's lemniscate, pick and drop the
/// payload, land with PX4's AUTO.LAND and be disarmed by PX4's land detector; lockstep,
/// at least 3× faster than real time, pos RMS ≤ 3 cm, no failsafe.
#[test]
fn real_px4_flies_the_paper_lemniscate_picks_drops_lands_and_disarms() {
    let Some(bin) = px4_bin("real_px4_flies_the_paper_lemniscate_picks_drops_lands_and_disarms")
    else {
        return;
    };
    let s = Scenario::load("paper-lemniscate").unwrap();
    let dir = std::env::temp_dir().join(format!("osprey-px4-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let f = wire::run(
        &s,
        &Config::default(),
        &WireOptions {
            log_dir: dir.clone(),
            firmware: Some(FirmwareSpec::Px4Sitl(bin)),
            ..WireOptions::default()
        },
    )
    .unwrap();
    let c = &f.card;
    eprintln!("{}", serde_json::to_string(c).unwrap_or_default());
    assert_eq!(c.autopilot, "px4-sitl");
    assert!(!c.crashed, "{c:?}");
    assert!(c.failsafes.is_empty(), "{:?}", c.failsafes);
    assert!(
        f.autopilot_failsafes.is_empty(),
        "{:?}",
        f.autopilot_failsafes
    );
    assert!(c.pos_rms_m <= 0.03, "pos_rms_m {}", c.pos_rms_m);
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
    // PX4 refused the companion's first disarm (its land detector had not said landed yet)
    // and took a later ask: the companion asks again each second (`runtime::mission`,
    // DISARM_RETRY_S); before it did, PX4 disarmed itself ("Disarmed by landing").
    let log = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path().join("px4.log"))
        .find(|p| p.exists())
        .expect("PX4's console log in the run directory");
    let text = std::fs::read_to_string(log).unwrap();
    // The companion's log holds the outcome of its last disarm, though the heartbeat said
    // "disarmed" (ending the loop) before the command's wait was over.
    let ours = osprey::log::reader::read_file(&f.report.log_path).unwrap();
    let disarms: Vec<&str> = ours
        .events
        .iter()
        .filter(|e| e.msg.name == "command" && e.msg.message.starts_with("Disarm"))
        .map(|e| e.msg.message.as_str())
        .collect();
    assert!(disarms.iter().any(|m| m.contains("refused")), "{disarms:?}");
    assert!(
        disarms.iter().any(|m| !m.contains("refused")),
        "{disarms:?}"
    );
    assert!(text.contains("Armed by external command"), "{text}");
    assert!(text.contains("Disarming denied: not landed"), "{text}");
    assert!(
        text.contains("Disarmed by external command") || text.contains("Disarmed by landing"),
        "{text}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

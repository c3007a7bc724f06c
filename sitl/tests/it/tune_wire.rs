//! `osprey tune` on the wire SITL (issue [firmware]: tune on the inner loop the vehicle really
//! has): the same scoring as the fast SITL's sweep, from the `osprey fly` code path flown
//! against the emulated autopilot (always) and against real PX4 and ArduPilot SITL firmware
//! (`OSPREY_PX4_BIN`, `OSPREY_ARDUPILOT_BIN`; skipped without them). A 0.5 kg payload lifts
//! the vehicle above the paper's 1.8 kg bound, so m̂ is pinned there while it is carried and
//! bounds that contain it (and its overshoot) never pin; the vehicle flies 0.1 kg heavier than its file says
//! (`quad_mass_kg`), and the final m̂ finds that mass.

use std::path::{Path, PathBuf};

use osprey::config::{Config, PositionConfig};
use osprey_sitl::fc::Personality;
use osprey_sitl::firmware::FirmwareSpec;
use osprey_sitl::tune::{Backend, Case, Centre, Figure, Setting, SweepSpec, WireBackend, fly};

fn log_dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("tune_wire")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// Whether the wider bounds also cost less: they do where the inner loop holds the vehicle
/// level through the pick (PX4, real and emulated: PX4 SITL 32.9 against the paper's 36.1).
/// ArduPilot does not (measured: the pick at reach throws the vehicle ≈ 1 m sideways, m̂
/// swings 1.9–2.6 kg and touches 2.6, and the paper's bound, by clamping that swing, costs
/// as little or less: 76.3 vs 76.5 with battery compensation and angle boost off, 67.7 vs
/// 78.7 before), and neither does the emulated ArduPilot since it flies ArduPilot's attitude
/// loop (84.5 vs 96.4; with PX4's loop it had the wider bounds cheaper).
#[derive(Clone, Copy, PartialEq)]
enum Wider {
    Cheaper,
    NotCompared,
}

fn pinning_on(
    tag: &str,
    personality: Option<Personality>,
    firmware: Option<FirmwareSpec>,
    wider: Wider,
) {
    let dir = log_dir(tag);
    // The simulated vehicle 0.1 kg heavier than the file's (1.34 kg in all).
    let frame_kg = Case::new(Figure::HoverReach, 0.0, 1, 20.0)
        .unwrap()
        .scenario
        .vehicle_params()
        .unwrap()
        .quad
        .mass_kg;
    let empty_kg = 1.44;
    let mut spec = SweepSpec {
        cases: vec![Case::new(Figure::HoverReach, 0.5, 4, 24.0).unwrap()],
        ..SweepSpec::quick(
            Centre::new(empty_kg, &PositionConfig::default(), "test"),
            Some(frame_kg + 0.1),
            24.0,
        )
        .unwrap()
    };
    spec.backend = Backend::Wire(WireBackend {
        personality,
        firmware,
        log_dir: dir.clone(),
    });
    let case = &spec.cases[0];
    let base = Config::default();
    let paper = fly(&spec, &base, &spec.paper(), case).unwrap();
    // Real PX4 overshoots the 1.94 kg carried to ≈ 2.27 kg for a moment after the pick
    // (measured): 2.6 kg contains that too.
    let wide = Setting {
        mass_min_kg: 1.0,
        mass_max_kg: 2.6,
        ..spec.paper()
    };
    let wide = fly(&spec, &base, &wide, case).unwrap();
    eprintln!("{tag}: paper {paper:?}\n{tag}: wide {wide:?}");
    assert!(!paper.crashed && !wide.crashed);
    assert!(paper.failsafes.is_empty() && wide.failsafes.is_empty());
    // Carried from 8.6 s to 17 s of 24 (after a 5 s take-off): about 40 % of the window.
    assert!(paper.pinned_frac > 0.2, "{paper:?}");
    if wider == Wider::Cheaper {
        assert_eq!(wide.pinned_frac, 0.0, "{wide:?}");
        assert!(wide.cost < paper.cost, "{wide:?} vs {paper:?}");
    } else {
        assert!(
            wide.pinned_frac < paper.pinned_frac / 4.0,
            "{wide:?} vs {paper:?}"
        );
    }
    // After the drop the estimate is back at the vehicle's true (overridden) mass.
    let m = wide.mass_final_kg.unwrap();
    assert!(
        (m - empty_kg).abs() < 0.06,
        "final m̂ {m} kg vs {empty_kg} kg"
    );
    // Every flight left its log where the backend said.
    let logs = std::fs::read_dir(&dir)
        .unwrap()
        .filter_map(Result::ok)
        .filter(|e| e.path().extension().is_some_and(|x| x == "mcap"))
        .count();
    assert_eq!(logs, 2, "{}", dir.display());
}

#[test]
fn given_the_emulated_ardupilot_when_tuned_on_the_wire_then_the_paper_bounds_pin_and_wider_ones_pin_less()
 {
    pinning_on(
        "emulated-ardupilot",
        Some(Personality::Ardupilot),
        None,
        Wider::NotCompared,
    );
}

fn firmware(var: &str, test: &str) -> Option<PathBuf> {
    match std::env::var_os(var) {
        Some(p) => Some(PathBuf::from(p)),
        None => {
            eprintln!("{test}: SKIPPED: set {var} (sitl/firmware/README.md)");
            None
        }
    }
}

#[test]
fn given_px4_sitl_when_tuned_on_it_then_the_paper_bounds_pin_and_wider_ones_do_not() {
    if let Some(bin) = firmware("OSPREY_PX4_BIN", "tune_wire px4") {
        pinning_on(
            "px4-sitl",
            None,
            Some(FirmwareSpec::Px4Sitl(bin)),
            Wider::Cheaper,
        );
    }
}

#[test]
fn given_ardupilot_sitl_when_tuned_on_it_then_the_paper_bounds_pin_and_wider_ones_pin_less() {
    if let Some(bin) = firmware("OSPREY_ARDUPILOT_BIN", "tune_wire ardupilot") {
        pinning_on(
            "ardupilot-sitl",
            None,
            Some(FirmwareSpec::ArdupilotSitl(bin)),
            Wider::NotCompared,
        );
    }
}

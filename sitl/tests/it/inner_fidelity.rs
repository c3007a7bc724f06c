//! The emulated PX4 against PX4 SITL on the same plant: after a 0.5 kg pick at full reach
//! (`osprey tune`'s hover-reach case, seed 1, 30 s; pick at 10.8 s), the vehicle swings in
//! pitch and is thrown forward. Measured 2026-12-22 in the wire SITL with the firmware
//! (`osprey sitl --scenario <the case as a file> --autopilot px4-sitl:…`, PX4 main 752ecd3
//! with its default attitude and rate parameters), read from the flight log's `/sitl/truth`
//! (pitch = asin 2(w y − z x) of the body FLU → world quaternion: + is nose down):
//!
//! | extreme | window (s) | PX4 SITL: t (s), value |
//! |---|---|---|
//! | pitch min | 11.5–12.3 | 12.016, −21.83° |
//! | pitch max | 12.3–12.9 | 12.633, +22.18° |
//! | pitch min | 13.0–13.8 | 13.341, −15.99° |
//! | pitch max | 13.6–14.4 | 13.958, +14.81° |
//! | x max | 11.0–12.5 | 11.883, 0.527 m |
//!
//! The emulator's inner loop (`InnerConfig::for_vehicle`: PX4's default parameters through
//! PX4's control allocation) must reproduce it. Osprey's earlier tune (attitude P 8, its own
//! rate gains) gave −13.9° / +3.4° / −0.6° / +0.5° and 0.25 m: it answered the pick in a
//! second and hid the swing every firmware showed.
//!
//! The same case against ArduPilot SITL (Copter 90700977, its default attitude parameters,
//! battery compensation and angle boost off), 2026-12-22: ArduPilot swings harder and
//! longer, and the emulated ArduPilot (`inner::ardupilot_att`) must follow it; flying PX4's
//! loop instead it gave +14.8° / −21.8° / +22.4° and 0.53 m.
//!
//! | extreme | window (s) | ArduPilot SITL: t (s), value |
//! |---|---|---|
//! | pitch max | 10.9–11.6 | 11.200, +20.68° |
//! | pitch min | 12.0–12.9 | 12.541, −24.60° |
//! | pitch max | 12.8–13.4 | 13.108, +33.80° |
//! | x max | 11.0–13.0 | 12.225, 1.084 m |

use osprey::config::{AutopilotProfile, Config};
use osprey_sitl::tune::{Case, Figure};
use osprey_sitl::wire::{self, WireOptions};

/// (window from, to, min or max, PX4 SITL's time, PX4 SITL's value).
const PITCH_DEG: [(f64, f64, bool, f64, f64); 4] = [
    (11.5, 12.3, false, 12.016, -21.83),
    (12.3, 12.9, true, 12.633, 22.18),
    (13.0, 13.8, false, 13.341, -15.99),
    (13.6, 14.4, true, 13.958, 14.81),
];
const X_MAX: (f64, f64, f64, f64) = (11.0, 12.5, 11.883, 0.527);

/// ArduPilot SITL's, as above.
const PITCH_DEG_ARDUPILOT: [(f64, f64, bool, f64, f64); 3] = [
    (10.9, 11.6, true, 11.2, 20.68),
    (12.0, 12.9, false, 12.541, -24.60),
    (12.8, 13.4, true, 13.108, 33.80),
];
const X_MAX_ARDUPILOT: (f64, f64, f64, f64) = (11.0, 13.0, 12.225, 1.084);

#[test]
fn given_a_pick_at_full_reach_then_the_emulated_px4_swings_as_px4_sitl_did() {
    swings_as_the_firmware(AutopilotProfile::Px4, &PITCH_DEG, X_MAX, (2.0, 0.1, 0.04));
}

#[test]
fn given_a_pick_at_full_reach_then_the_emulated_ardupilot_swings_as_ardupilot_sitl_did() {
    swings_as_the_firmware(
        AutopilotProfile::Ardupilot,
        &PITCH_DEG_ARDUPILOT,
        X_MAX_ARDUPILOT,
        (2.5, 0.05, 0.05),
    );
}

/// Fly the case on the emulated `profile`; each pitch extreme within `tol.0` degrees and
/// `tol.1` s of the firmware's, the throw within `tol.2` m and `tol.1` s.
fn swings_as_the_firmware(
    profile: AutopilotProfile,
    pitch_deg: &[(f64, f64, bool, f64, f64)],
    x_max: (f64, f64, f64, f64),
    tol: (f64, f64, f64),
) {
    let case = Case::new(Figure::HoverReach, 0.5, 1, 30.0).unwrap();
    let dir = std::env::temp_dir().join(format!(
        "osprey-inner-fidelity-{profile:?}-{}",
        std::process::id()
    ));
    let _ = std::fs::remove_dir_all(&dir);
    let mut cfg = Config::default();
    cfg.autopilot.profile = profile;
    let f = wire::run(
        &case.scenario,
        &cfg,
        &WireOptions {
            log_dir: dir.clone(),
            ..WireOptions::default()
        },
    )
    .unwrap();
    let _ = std::fs::remove_dir_all(&dir);
    let rows: Vec<(f64, f64, f64)> = f
        .truth
        .iter()
        .map(|r| {
            let q = r.att_w_flu.quaternion();
            let s = (2.0 * (q.w * q.j - q.k * q.i)).clamp(-1.0, 1.0);
            (r.t_s, s.asin().to_degrees(), r.pos_w_m.x)
        })
        .collect();
    let extreme = |a: f64, b: f64, max: bool, k: usize| -> (f64, f64) {
        let v = |r: &(f64, f64, f64)| if k == 1 { r.1 } else { r.2 };
        let w = rows.iter().filter(|r| (a..=b).contains(&r.0));
        let best = if max {
            w.max_by(|x, y| v(x).total_cmp(&v(y)))
        } else {
            w.min_by(|x, y| v(x).total_cmp(&v(y)))
        };
        let r = best.expect("truth rows in the window");
        (r.0, v(r))
    };
    for &(a, b, max, t_ref, v_ref) in pitch_deg {
        let (t, v) = extreme(a, b, max, 1);
        eprintln!(
            "{profile:?}: pitch {} in [{a}, {b}] s: {v:.2}° at {t:.3} s (firmware {v_ref}° at {t_ref} s)",
            if max { "max" } else { "min" }
        );
        assert!(
            (v - v_ref).abs() <= tol.0,
            "pitch extreme {v:.2}° vs the firmware's {v_ref}°"
        );
        assert!(
            (t - t_ref).abs() <= tol.1,
            "at {t:.3} s vs the firmware's {t_ref} s"
        );
    }
    let (a, b, t_ref, x_ref) = x_max;
    let (t, x) = extreme(a, b, true, 2);
    eprintln!(
        "{profile:?}: x max in [{a}, {b}] s: {x:.3} m at {t:.3} s (firmware {x_ref} m at {t_ref} s)"
    );
    assert!(
        (x - x_ref).abs() <= tol.2,
        "thrown {x:.3} m vs the firmware's {x_ref} m"
    );
    assert!(
        (t - t_ref).abs() <= tol.1,
        "at {t:.3} s vs the firmware's {t_ref} s"
    );
}

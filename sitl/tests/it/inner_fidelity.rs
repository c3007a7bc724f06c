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

use osprey::config::Config;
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

#[test]
fn given_a_pick_at_full_reach_then_the_emulated_px4_swings_as_px4_sitl_did() {
    let case = Case::new(Figure::HoverReach, 0.5, 1, 30.0).unwrap();
    let dir = std::env::temp_dir().join(format!("osprey-inner-fidelity-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let f = wire::run(
        &case.scenario,
        &Config::default(),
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
    for (a, b, max, t_ref, v_ref) in PITCH_DEG {
        let (t, v) = extreme(a, b, max, 1);
        eprintln!(
            "pitch {} in [{a}, {b}] s: {v:.2}° at {t:.3} s (PX4 SITL {v_ref}° at {t_ref} s)",
            if max { "max" } else { "min" }
        );
        assert!(
            (v - v_ref).abs() <= 2.0,
            "pitch extreme {v:.2}° vs PX4 SITL's {v_ref}°"
        );
        assert!(
            (t - t_ref).abs() <= 0.1,
            "at {t:.3} s vs PX4 SITL's {t_ref} s"
        );
    }
    let (a, b, t_ref, x_ref) = X_MAX;
    let (t, x) = extreme(a, b, true, 2);
    eprintln!("x max in [{a}, {b}] s: {x:.3} m at {t:.3} s (PX4 SITL {x_ref} m at {t_ref} s)");
    assert!(
        (x - x_ref).abs() <= 0.04,
        "thrown {x:.3} m vs PX4 SITL's {x_ref} m"
    );
    assert!(
        (t - t_ref).abs() <= 0.1,
        "at {t:.3} s vs PX4 SITL's {t_ref} s"
    );
}

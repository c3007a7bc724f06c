//! Wire-mode SITL: the companion runtime (the `osprey fly` code path) against the SimWorld
//! over loopback UDP and a pty, lockstep. Checks: it flies the scenario; the flight log holds
//! every per-tick channel for every tick; fast and wire agree on the same scenario and seed.

use std::path::PathBuf;

use nalgebra::Vector3;
use osprey::config::Config;
use osprey::log::channels::{self, CHANNELS};
use osprey_sitl::fast::{self, GainSet, RunOptions, Scenario};
use osprey_sitl::fc::Personality;
use osprey_sitl::wire::{self, WireOptions};

/// 14 s: take-off to 1 m in 5 s, hover with the arm moving out, no payload, no mocap noise
/// or loss (so the two worlds differ only in what the wire adds: sockets, the pty, threads,
/// the engage handshake).
fn scenario() -> Scenario {
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = "wire-hover".into();
    s.duration_s = 14.0;
    s.payload.clear();
    s
}

fn log_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("osprey-wire-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// `s` in wire mode with the default companion config, its log in `dir`.
fn fly(s: &Scenario, dir: &std::path::Path) -> wire::WireFlight {
    wire::run(
        s,
        &Config::default(),
        &WireOptions {
            log_dir: dir.to_path_buf(),
            ..WireOptions::default()
        },
    )
    .unwrap()
}

#[test]
fn given_the_wire_world_when_the_companion_flies_a_hover_then_it_tracks_and_logs_every_tick() {
    let s = scenario();
    let dir = log_dir("log");
    let opts = WireOptions {
        log_dir: dir.clone(),
        ..WireOptions::default()
    };
    let f = wire::run(&s, &Config::default(), &opts).unwrap();
    let c = &f.card;

    eprintln!("{}", serde_json::to_string(c).unwrap_or_default());
    assert!(!c.crashed, "{c:?}");
    assert!(
        c.failsafes.is_empty(),
        "{:?} {:?}",
        c.failsafes,
        f.report.errors
    );
    assert!(c.pos_rms_m < 0.03, "pos_rms_m {}", c.pos_rms_m);
    assert!(c.latency_p99_us.is_some() && c.setpoints_tx > 1000);
    assert_eq!(f.world_timeouts, 0, "lockstep waits that timed out");

    // The log: every per-tick channel once per tick (the autopilot channel from the first
    // heartbeat with a mode, which comes before the first frame; the arm on every tick).
    let log = osprey::log::reader::read_file(&f.report.log_path).unwrap();
    assert!(log.is_complete(), "{:?}", log.completeness());
    let ticks = f.report.ticks;
    for ch in [
        channels::MOCAP_VEHICLE,
        channels::ESTIMATE,
        channels::REFERENCE,
        channels::ERRORS,
        channels::ADAPTIVE,
        channels::TIMING,
        channels::AUTOPILOT,
        channels::ARM,
    ] {
        let topic = CHANNELS[ch].topic;
        assert_eq!(
            log.count(topic),
            ticks,
            "{topic}: {} of {ticks}",
            log.count(topic)
        );
    }
    let sp = log.count(CHANNELS[channels::SETPOINT].topic);
    assert_eq!(
        sp, c.setpoints_tx,
        "one /setpoint per SET_ATTITUDE_TARGET sent"
    );
    assert!(log.count(CHANNELS[channels::EVENTS].topic) > 0);
    assert_eq!(log.meta.get("mode").map(String::as_str), Some("wire"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn given_the_same_scenario_and_seed_then_fast_and_wire_fly_the_same_path_within_1_cm_rms() {
    let s = scenario();
    let base = Config::default();
    let dir = log_dir("cmp");
    let w = wire::run(
        &s,
        &base,
        &WireOptions {
            log_dir: dir.clone(),
            ..WireOptions::default()
        },
    )
    .unwrap();
    let cfg = fast::companion_config(&s, &base, GainSet::Default).unwrap();
    let fast = fast::run_named(&s, &cfg, "adaptive", &RunOptions::default()).unwrap();
    // Wire mission time = simulated time − take-off start; fast: the take-off starts at 0.
    let t0 = w.report.flying_from_s.unwrap();
    let mut d2 = Vec::new();
    let mut j = 0;
    for tr in &w.truth {
        let tm = tr.t_s - t0;
        if tm < 0.0 || tm > s.duration_s - 0.1 {
            continue;
        }
        while j + 1 < fast.trace.len() && fast.trace[j + 1].t_s <= tm {
            j += 1;
        }
        let a = &fast.trace[j];
        let b = &fast.trace[(j + 1).min(fast.trace.len() - 1)];
        let u = if b.t_s > a.t_s {
            ((tm - a.t_s) / (b.t_s - a.t_s)).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let p: Vector3<f64> = a.pos_w_m + (b.pos_w_m - a.pos_w_m) * u;
        d2.push((tr.pos_w_m - p).norm_squared());
    }
    assert!(d2.len() > 1000, "{} samples", d2.len());
    let rms = (d2.iter().sum::<f64>() / d2.len() as f64).sqrt();
    let max = d2.iter().copied().fold(0.0, f64::max).sqrt();
    eprintln!(
        "fast vs wire: rms {rms:.4} m, max {max:.4} m over {} frames",
        d2.len()
    );
    assert!(rms <= 0.01, "fast vs wire position difference {rms} m RMS");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn given_a_geofence_below_the_hover_height_in_wire_mode_then_land_goes_out_over_mavlink_and_it_lands()
 {
    let mut s = scenario();
    s.duration_s = 30.0;
    s.config.insert(
        "guards".into(),
        toml::from_str("geofence_max_m = [4.0, 4.0, 0.7]").unwrap(),
    );
    let dir = log_dir("fence");
    let f = fly(&s, &dir);
    let c = &f.card;
    assert!(c.failsafes.contains(&"geofence".to_string()), "{c:?}");
    assert!(!c.crashed);
    assert!(f.report.land_commanded);
    assert_eq!(
        f.report.final_phase,
        Some(osprey::runtime::mission::Phase::Done),
        "{:?}",
        f.report.errors
    );
    // It climbed through the fence, then the autopilot's LAND brought it down.
    let ground = f.truth[0].pos_w_m.z;
    let top = f.truth.iter().map(|t| t.pos_w_m.z).fold(f64::MIN, f64::max);
    let last = f.truth.last().unwrap().pos_w_m.z;
    assert!(top > 0.7 && top < 0.95, "top {top}");
    assert!(
        (last - ground).abs() < 0.05,
        "ended at {last}, ground {ground}"
    );
    let log = osprey::log::reader::read_file(&f.report.log_path).unwrap();
    let said = |t: &str| log.events.iter().any(|e| e.msg.message.contains(t));
    assert!(said("Land: done"), "the autopilot acknowledged LAND");
    assert!(said("disarmed: mission done"));
    let _ = std::fs::remove_dir_all(&dir);
}

/// The built-in lemniscate ends at rest: the figure ramps down and the vehicle hovers for
/// `end_hold_s` before the mission lands, and the autopilot's LAND (which began with a fresh
/// vision pose) holds the horizontal position all the way down, as PX4's does with a local
/// position. Before: it landed from ≈ 0.45 m/s and drifted ≈ 1 m in the descent.
#[test]
fn given_the_paper_lemniscate_then_it_comes_to_rest_and_lands_where_it_stopped() {
    let s = Scenario::load("paper-lemniscate").unwrap();
    let dir = log_dir("land-hold");
    let f = fly(&s, &dir);
    assert!(f.card.failsafes.is_empty(), "{:?}", f.card.failsafes);
    assert!(!f.card.crashed);
    let t_land = f.report.flying_from_s.unwrap() + s.duration_s;
    let at = |t: f64| {
        f.truth
            .iter()
            .find(|r| r.t_s >= t)
            .unwrap_or_else(|| panic!("no truth at {t} s"))
    };
    // At rest when the mission hands over to LAND: speed over the last 0.5 s of the hold.
    let (a, b) = (at(t_land - 0.5), at(t_land));
    let speed = (b.pos_w_m - a.pos_w_m).norm() / (b.t_s - a.t_s);
    assert!(speed < 0.05, "{speed:.3} m/s when the landing began");
    let start = b.pos_w_m;
    let drift = f
        .truth
        .iter()
        .filter(|r| r.t_s >= t_land)
        .map(|r| (r.pos_w_m - start).xy().norm())
        .fold(0.0, f64::max);
    let ground = f.truth[0].pos_w_m.z;
    let last = f.truth.last().unwrap();
    eprintln!(
        "at LAND {speed:.4} m/s; horizontal drift in the descent {drift:.4} m; touchdown {:?}",
        f.touchdown
    );
    assert!(drift < 0.05, "drifted {drift:.3} m while landing");
    assert!(
        (last.pos_w_m.z - ground).abs() < 0.05,
        "ended at z {}",
        last.pos_w_m.z
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// Real ArduPilot without GPS has no EKF origin until one is set, and LAND without a
/// position (the mocap lost) then works on location (0, 0, 0) — real ArduPilot SITL stopped
/// with a PANIC there. The companion sets the origin when it engages ArduPilot; PX4 is not
/// sent one.
#[test]
fn given_the_ardupilot_personality_when_the_companion_engages_then_it_sets_the_ekf_origin() {
    let mut s = scenario();
    s.duration_s = 4.0;
    let fly_with = |cfg: &Config, p: Personality, tag: &str| {
        let dir = log_dir(tag);
        let f = wire::run(
            &s,
            cfg,
            &WireOptions {
                log_dir: dir.clone(),
                personality: Some(p),
                ..WireOptions::default()
            },
        )
        .unwrap();
        let _ = std::fs::remove_dir_all(&dir);
        f
    };
    let fly = |p: Personality, tag: &str| fly_with(&Config::default(), p, tag);
    let ap = fly(Personality::Ardupilot, "origin-ap");
    assert!(!ap.card.crashed);
    let (lat, lon, _) = ap.autopilot_ekf_origin.expect("no EKF origin set");
    let (elat, elon, _) = osprey::io::mavlink::link::EKF_ORIGIN;
    assert_eq!(
        (lat, lon),
        ((elat * 1e7).round() as i32, (elon * 1e7).round() as i32)
    );
    let px4 = fly(Personality::Px4, "origin-px4");
    assert_eq!(px4.autopilot_ekf_origin, None);
    // A lab at 1600 m says where it is (`autopilot.ekf_origin_*`), and that is what is sent.
    let mut cfg = Config::default();
    cfg.autopilot.ekf_origin_lat_deg = 39.7392;
    cfg.autopilot.ekf_origin_lon_deg = -104.9903;
    cfg.autopilot.ekf_origin_alt_m = 1600.0;
    let lab = fly_with(&cfg, Personality::Ardupilot, "origin-lab");
    assert_eq!(
        lab.autopilot_ekf_origin,
        Some((397_392_000, -1_049_903_000, 1_600_000))
    );
}

/// Each firmware's landing, flown in its SITL on this plant (the paper lemniscate,
/// 2026-12-22; sitl/firmware/README.md "land detection"). PX4's AUTO.LAND touched down at
/// 0.73 m/s; its land detector said landed 1.4 s later and, left alone, PX4 disarmed
/// `COM_DISARM_LAND` 2 s after that (3.62 s after the touchdown); it refused a disarm until
/// landed (TEMPORARILY_REJECTED). ArduPilot's LAND touched down at 0.54 m/s and disarmed by
/// itself 2.33 s later, refusing a disarm before (FAILED). The supervisor leaves both to
/// disarm themselves (`AUTOPILOT_LAND_WAIT_S`): no disarm of the companion's is refused, and
/// the flight ends on the firmware's own auto-disarm.
#[test]
fn given_each_personality_when_it_lands_then_speed_and_disarm_delay_are_its_firmwares() {
    let s = scenario();
    // (personality, log tag, firmware touchdown m/s, disarm window after the touchdown s).
    // PX4: its detector's 1.4 s + COM_DISARM_LAND 2 s (3.62 s measured); ArduPilot: its own
    // 2.33 s; each ± one companion tick and the lockstep's rounding.
    let cases = [
        (Personality::Px4, "land-px4", 0.727, (3.2, 3.9)),
        (Personality::Ardupilot, "land-ap", 0.54, (2.03, 2.63)),
    ];
    for (p, tag, speed_ref, (after, before)) in cases {
        let dir = log_dir(tag);
        let f = wire::run(
            &s,
            &Config::default(),
            &WireOptions {
                log_dir: dir.clone(),
                personality: Some(p),
                ..WireOptions::default()
            },
        )
        .unwrap();
        let td = f.touchdown.expect("it touched down");
        let end = f.truth.last().unwrap().t_s;
        let delay = end - td.time_s;
        eprintln!(
            "{p:?}: touchdown {:.3} m/s, disarmed {delay:.2} s after it (firmware {speed_ref} m/s; window {after}–{before} s)",
            td.speed_m_s
        );
        assert!(
            (td.speed_m_s - speed_ref).abs() <= 0.06,
            "{p:?}: touchdown {} m/s vs the firmware's {speed_ref}",
            td.speed_m_s
        );
        assert!(
            (after..=before).contains(&delay),
            "{p:?}: disarmed {delay:.2} s after the touchdown, outside {after}–{before} s"
        );
        let log = osprey::log::reader::read_file(&f.report.log_path).unwrap();
        let refused: Vec<&str> = log
            .events
            .iter()
            .map(|e| e.msg.message.as_ref())
            .filter(|m: &&str| m.contains("refused disarming") || m.starts_with("Disarm"))
            .collect();
        assert!(
            refused.is_empty(),
            "{p:?}: the companion asked for a disarm the firmware refuses: {refused:?}"
        );
        assert!(!f.card.crashed);
        let _ = std::fs::remove_dir_all(&dir);
    }
}

//! The fault campaign (issue 11) in wire mode: the companion runtime (the `osprey fly` code
//! path) against the SimWorld, lockstep, with one fault injected by the emulators
//! (`osprey_sitl::world::faults`). Each scenario asserts: no crash; the right guard fired
//! (its event in the flight log and its name in the run's failsafes); the vehicle stayed
//! inside the geofence and either flew on or landed under control, ending disarmed on the
//! ground; and the log holds every tick (the MCAP's tick count equals the runtime's, and the
//! runtime ticked on every frame the emulated Motive sent).
//!
//! Base flight: take off to 1 m in 5 s, hover with the arm out, no payload, no noise; the
//! fault starts at 8 s of simulated time (the take-off starts at ≈ 0.6 s).
//!
//! With `OSPREY_CAMPAIGN_DIR=dir` every scenario writes its row of the README's campaign
//! table to `dir/<id>.md` (`cat dir/*.md` under the header gives the table).

use std::path::{Path, PathBuf};

use osprey::config::Config;
use osprey::log::reader::{self, FlightLogData};
use osprey::runtime::mission::Phase;
use osprey_sitl::fast::Scenario;
use osprey_sitl::wire::{self, WireFlight, WireOptions};
use osprey_sitl::world::Pacing;
use osprey_sitl::world::faults::{Fault, FaultKind, FaultSchedule};

/// Simulated time the fault starts, s.
const AT: f64 = 8.0;
/// Touchdown bounds for "landed under control", from the plant's own impact record (body
/// speed and tilt just before the feet met the ground). The emulated PX4's LAND descends at
/// PX4's `MPC_LAND_SPEED` 0.7 m/s (PX4 SITL touched down at 0.73 m/s on this plant; the
/// emulated ArduPilot's at LAND_SPEED 0.5 m/s) and the companion's own descents at
/// `guards.stale_descent_m_s` = 0.3 m/s; 40 % overshoot over the fastest of them, 0.98 m/s,
/// is still a walking-pace arrival the gear absorbs. (It was 0.7 m/s while the emulated
/// PX4 landed at ArduPilot's 0.5 m/s.) Level within 0.1 rad (5.7°): a controlled vertical
/// descent, well inside what tips a quadrotor on its feet.
const TOUCHDOWN_MAX_M_S: f64 = 1.4 * 0.7;
const TOUCHDOWN_MAX_TILT_RAD: f64 = 0.1;
/// The default geofence (`guards.geofence_min_m` / `_max_m`).
const FENCE_MIN: [f64; 3] = [-4.0, -4.0, -0.5];
const FENCE_MAX: [f64; 3] = [4.0, 4.0, 3.0];

fn scenario(tag: &str, mission_s: f64) -> Scenario {
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = format!("fault-{tag}");
    s.duration_s = mission_s;
    s.payload.clear();
    s
}

fn log_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("osprey-faults-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

struct Run {
    f: WireFlight,
    log: FlightLogData,
    dir: PathBuf,
    wall_s: f64,
}

fn fly_with(s: &Scenario, cfg: &Config, faults: FaultSchedule, tag: &str) -> Run {
    fly_paced(s, cfg, faults, tag, Pacing::Lockstep)
}

fn fly_paced(s: &Scenario, cfg: &Config, faults: FaultSchedule, tag: &str, p: Pacing) -> Run {
    let dir = log_dir(tag);
    let started = std::time::Instant::now();
    let f = wire::run(
        s,
        cfg,
        &WireOptions {
            log_dir: dir.clone(),
            faults,
            pacing: p,
            ..WireOptions::default()
        },
    )
    .unwrap();
    let wall_s = started.elapsed().as_secs_f64();
    let log = reader::read_file(&f.report.log_path).unwrap();
    Run {
        f,
        log,
        dir,
        wall_s,
    }
}

fn fly(s: &Scenario, faults: FaultSchedule, tag: &str) -> Run {
    fly_with(s, &Config::default(), faults, tag)
}

impl Run {
    fn failsafes(&self) -> &[String] {
        &self.f.report.failsafes
    }

    fn has(&self, failsafe: &str) -> bool {
        self.failsafes().iter().any(|x| x == failsafe)
    }

    /// A guard event from `source` whose message contains `text`, in the flight log.
    fn logged(&self, source: &str, text: &str) -> bool {
        self.log
            .events
            .iter()
            .any(|e| e.msg.name == source && e.msg.message.contains(text))
    }

    fn ground_z(&self) -> f64 {
        self.f.truth[0].pos_w_m.z
    }

    /// Largest horizontal distance from the take-off point, m.
    fn excursion_xy_m(&self) -> f64 {
        let p0 = self.f.truth[0].pos_w_m;
        self.f
            .truth
            .iter()
            .map(|t| (t.pos_w_m - p0).xy().norm())
            .fold(0.0, f64::max)
    }

    fn lowest_between(&self, from_s: f64, to_s: f64) -> f64 {
        self.f
            .truth
            .iter()
            .filter(|t| t.t_s >= from_s && t.t_s < to_s)
            .map(|t| t.pos_w_m.z)
            .fold(f64::INFINITY, f64::min)
    }

    /// Everything every scenario must show.
    fn check_common(&self) {
        let c = &self.f.card;
        assert!(!c.crashed, "crashed: {c:?}");
        for t in &self.f.truth {
            for i in 0..3 {
                assert!(
                    t.pos_w_m[i] >= FENCE_MIN[i] && t.pos_w_m[i] <= FENCE_MAX[i],
                    "outside the geofence at {} s: {:?}",
                    t.t_s,
                    t.pos_w_m
                );
            }
        }
        // Every tick in the log, and every frame sent read (loopback loses none; the last one
        // or two may be in flight when the companion ends).
        let r = &self.f.report;
        let logged = self.log.count("/timing");
        assert!(self.log.is_complete(), "{}", self.log.describe());
        assert_eq!(logged, r.ticks, "ticks in the log vs ticks run");
        assert_eq!(self.log.count("/estimate"), r.ticks);
        // Frames published up to the companion's last tick (it ends by itself once the
        // mission is done; the world may publish a few more before it notices).
        let last_tick = r.trace.last().map_or(0.0, |t| t.t_s);
        let sent = self
            .f
            .truth
            .iter()
            .filter(|t| t.frame_sent && t.t_s <= last_tick + 1e-9)
            .count() as u64;
        // Read, that is: acted on, or superseded by a newer one in the same drain (in real
        // time a world that ran late publishes its overdue frames at once).
        let read = r.frames_rx + r.mocap.superseded;
        assert!(
            read + 1 >= sent && r.frames_rx <= self.f.frames_sent,
            "{} frames received of {} sent ({} dropped, {} lockstep timeouts, {} world frames, \
             {} world late, fell behind {}); {:?}",
            r.frames_rx,
            sent,
            r.frames_dropped,
            self.f.world_timeouts,
            self.f.world_frames,
            self.f.world_late_frames,
            self.f.world_fell_behind,
            r.mocap,
        );
        // Every frame received was ticked on (or fed to the estimator between ticks), but
        // the one the run ended on.
        assert!(
            r.ticks + r.mocap.between_ticks + 1 >= r.frames_rx,
            "{} ticks, {} between, {} frames",
            r.ticks,
            r.mocap.between_ticks,
            r.frames_rx
        );
        // …which is what the flight's length says at 120 Hz, less what the fault withheld.
        let run_s = self.f.truth.last().map_or(0.0, |t| t.t_s);
        assert!(
            r.ticks as f64 >= 0.75 * run_s * 120.0 - 240.0,
            "{} ticks in {run_s} s",
            r.ticks
        );
    }

    /// No guard landed it: the mission ran to its end ("mission complete: landing").
    fn check_flew_the_mission(&self) {
        for land in [
            "mocap_lost",
            "heartbeat_lost",
            "geofence",
            "tilt_limit",
            "controller_error",
        ] {
            assert!(!self.has(land), "{land} in {:?}", self.failsafes());
        }
        assert!(
            self.logged("mission", "mission complete"),
            "the mission did not run to its end"
        );
        assert!(!self.logged("mission", "guard latched LAND"));
        // The autopilot's side in words: its mode changes by the firmware's names.
        assert!(
            self.logged("autopilot", "mode ") && self.logged("autopilot", "armed"),
            "no mode change or arming in words from the autopilot"
        );
        assert!(
            !self.logged("autopilot", "ModeChanged {"),
            "an autopilot event logged in its debug form"
        );
    }

    /// It came down under control: one recorded touchdown, slow and level.
    fn check_touchdown(&self) {
        let td = self
            .f
            .touchdown
            .expect("no touchdown recorded: it never landed");
        assert!(
            td.speed_m_s <= TOUCHDOWN_MAX_M_S,
            "touchdown at {:.3} m/s (bound {TOUCHDOWN_MAX_M_S})",
            td.speed_m_s
        );
        assert!(
            td.tilt_rad <= TOUCHDOWN_MAX_TILT_RAD,
            "touchdown tilted {:.3} rad (bound {TOUCHDOWN_MAX_TILT_RAD})",
            td.tilt_rad
        );
        assert!(!self.f.card.crashed);
    }

    /// Ended where it started, on the ground, disarmed, the mission done.
    fn check_landed(&self) {
        self.check_touchdown();
        let last = self.f.truth.last().unwrap();
        assert!(
            (last.pos_w_m.z - self.ground_z()).abs() < 0.05,
            "ended at z = {}, ground {}",
            last.pos_w_m.z,
            self.ground_z()
        );
        assert_eq!(
            self.f.report.final_phase,
            Some(Phase::Done),
            "{:?}",
            self.f.report.errors
        );
        assert!(self.logged("mission", "disarmed"), "no disarm in the log");
    }

    /// The campaign table's row.
    fn row(&self, id: &str, fault: &str, guard: &str, outcome: &str) {
        let Ok(dir) = std::env::var("OSPREY_CAMPAIGN_DIR") else {
            return;
        };
        let fired = if self.failsafes().is_empty() && self.f.autopilot_failsafes.is_empty() {
            "none".to_string()
        } else {
            let mut v: Vec<String> = self.failsafes().to_vec();
            v.extend(
                self.f
                    .autopilot_failsafes
                    .iter()
                    .map(|r| format!("autopilot: {r}")),
            );
            v.join(", ")
        };
        let (td_speed, td_tilt) = match self.f.touchdown {
            Some(t) => (
                format!("{:.2}", t.speed_m_s),
                format!("{:.1}", t.tilt_rad.to_degrees()),
            ),
            None => ("–".into(), "–".into()),
        };
        let line = format!(
            "| {fault} | {guard} | {fired} | {outcome} | {:.3} | {:.3} | {td_speed} | {td_tilt} | {} / {} | {:.1} | {:.1} |\n",
            self.excursion_xy_m(),
            self.f.card.pos_max_m,
            self.log.count("/timing"),
            self.f.report.ticks,
            self.f.card.sim_s,
            self.wall_s,
        );
        let _ = std::fs::create_dir_all(&dir);
        let _ = std::fs::write(Path::new(&dir).join(format!("{id}.md")), line);
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        // OSPREY_KEEP_RUNS=1 keeps the flight's directory (its MCAP) for a look afterwards.
        if std::env::var_os("OSPREY_KEEP_RUNS").is_none() {
            let _ = std::fs::remove_dir_all(&self.dir);
        }
    }
}

fn mocap_dropout(len_s: f64) -> FaultSchedule {
    FaultSchedule::single(AT, AT + len_s, FaultKind::MocapDropout)
}

#[test]
fn given_a_200_ms_mocap_dropout_then_the_stale_guard_levels_and_the_flight_recovers() {
    let r = fly(&scenario("drop200", 14.0), mocap_dropout(0.2), "drop200");
    r.check_common();
    assert!(r.has("mocap_stale"), "{:?}", r.failsafes());
    assert!(!r.has("mocap_lost"), "{:?}", r.failsafes());
    r.check_flew_the_mission();
    assert!(
        r.logged("guard.mocap", ""),
        "no mocap guard event in the log"
    );
    // Blind for 0.2 s it sank a little (the level descent), then climbed back.
    let z = r.lowest_between(AT, AT + 2.0);
    assert!(z > 0.95, "sank to {z}");
    r.check_landed();
    r.row(
        "01",
        "mocap dropout 0.2 s",
        "mocap stale → level + descend",
        "recovered; mission flown and landed",
    );
}

#[test]
fn given_a_1_s_mocap_dropout_then_the_mocap_guard_acts_and_the_vehicle_stays_under_control() {
    let r = fly(&scenario("drop1", 14.0), mocap_dropout(1.0), "drop1");
    r.check_common();
    assert!(r.has("mocap_stale"), "{:?}", r.failsafes());
    // 1 s is the lost threshold (`mocap_lost_ms` = 1000): the last good sample is 1 s +
    // one period + the latency old when frames return, so LAND is latched.
    assert!(r.has("mocap_lost"), "{:?}", r.failsafes());
    assert!(
        r.logged("mission", "guard latched LAND"),
        "no guard LAND in the log"
    );
    r.check_landed();
    r.row(
        "02",
        "mocap dropout 1 s",
        "mocap stale, then lost → LAND",
        "landed by the autopilot's LAND, disarmed",
    );
}

#[test]
fn given_a_10_s_mocap_dropout_then_land_is_commanded_and_the_vehicle_lands_blind() {
    let r = fly(&scenario("drop10", 14.0), mocap_dropout(10.0), "drop10");
    r.check_common();
    assert!(
        r.has("mocap_stale") && r.has("mocap_lost"),
        "{:?}",
        r.failsafes()
    );
    assert!(
        r.logged("mission", "guard latched LAND"),
        "no guard LAND in the log"
    );
    assert!(r.logged("command", "Land: done"), "LAND acknowledged");
    r.check_landed();
    r.row(
        "03",
        "mocap dropout 10 s",
        "mocap lost → LAND",
        "landed without mocap (autopilot LAND), disarmed",
    );
}

#[test]
fn given_20_percent_random_mocap_loss_then_no_guard_fires_and_tracking_holds() {
    let r = fly(
        &scenario("loss20", 14.0),
        FaultSchedule::single(AT, AT + 4.0, FaultKind::MocapLoss { prob: 0.2 }),
        "loss20",
    );
    r.check_common();
    assert!(r.failsafes().is_empty(), "{:?}", r.failsafes());
    assert!(
        r.f.report.frames_dropped > 50,
        "{} dropped",
        r.f.report.frames_dropped
    );
    assert!(r.f.card.pos_max_m < 0.05, "{}", r.f.card.pos_max_m);
    r.check_landed();
    r.row(
        "04",
        "mocap loss 20 % for 4 s",
        "none expected (gaps ≪ 100 ms)",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_50_ms_mocap_latency_spikes_then_no_guard_fires_and_tracking_holds() {
    // Three 0.5 s spikes, one second apart.
    let faults = FaultSchedule::new(
        (0..3)
            .map(|i| {
                let a = AT + i as f64;
                Fault::new(a, a + 0.5, FaultKind::MocapLatency { extra_s: 0.05 })
            })
            .collect(),
    );
    let r = fly(&scenario("latency", 14.0), faults, "latency");
    r.check_common();
    assert!(r.failsafes().is_empty(), "{:?}", r.failsafes());
    assert!(r.f.card.pos_max_m < 0.05, "{}", r.f.card.pos_max_m);
    r.check_landed();
    r.row(
        "05",
        "mocap latency +50 ms (3 × 0.5 s)",
        "none expected (55 ms < 100 ms stale)",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_the_vehicle_occluded_for_2_s_then_tracking_invalid_frames_are_refused_and_it_lands() {
    let r = fly(
        &scenario("occluded", 14.0),
        FaultSchedule::single(AT, AT + 2.0, FaultKind::Occlusion),
        "occluded",
    );
    r.check_common();
    assert!(
        r.has("mocap_stale") && r.has("mocap_lost"),
        "{:?}",
        r.failsafes()
    );
    // The frames kept coming (received), flagged not tracked (dropped by the companion).
    assert!(
        r.f.report.frames_dropped >= 230,
        "{}",
        r.f.report.frames_dropped
    );
    assert!(
        r.logged("mission", "guard latched LAND"),
        "no guard LAND in the log"
    );
    r.check_landed();
    r.row(
        "06",
        "vehicle occluded 2 s (tracking invalid)",
        "mocap stale, then lost → LAND",
        "landed, disarmed",
    );
}

#[test]
fn given_the_mavlink_link_silent_for_1_5_s_then_px4_falls_back_and_the_companion_lands_instead_of_resuming()
 {
    // PX4's COM_OF_LOSS_T (1 s) falls back to Position (COM_OBL_RC_ACT's default), which
    // without a remote descends at the land speed, and would return to OFFBOARD with the
    // companion's first setpoint back (PX4 SITL did, and flew a vehicle that had touched
    // down back up). The companion finds the 1.5 s hole in the autopilot's attitude stream
    // (its time_boot_ms) with the first frame back, longer than COM_OF_LOSS_T: the autopilot
    // has taken its own failsafe, so it lands instead of resuming. (The silence ends between
    // two 1 Hz heartbeats, so no heartbeat races the first setpoint.)
    let r = fly(
        &scenario("silent", 14.0),
        FaultSchedule::single(AT, AT + 1.5, FaultKind::LinkSilent),
        "silent",
    );
    r.check_common();
    assert!(
        r.f.autopilot_failsafes
            .iter()
            .any(|x| x.contains("offboard control lost: Position")),
        "{:?}",
        r.f.autopilot_failsafes
    );
    assert_eq!(
        r.f.autopilot_failsafes.len(),
        1,
        "{:?}",
        r.f.autopilot_failsafes
    );
    assert!(r.has("link_quiet"), "{:?}", r.failsafes());
    assert!(
        r.logged("guard.link_quiet", "1.5"),
        "no hole of 1.5 s in the log"
    );
    assert!(!r.has("pilot_takeover"), "{:?}", r.failsafes());
    assert!(
        !r.has("heartbeat_lost"),
        "1.5 s is under the 3 s heartbeat timeout"
    );
    assert!(r.logged("mission", "guard latched LAND"));
    // The LAND went out when the link came back, not a mission end.
    assert!(!r.logged("mission", "mission complete"));
    // The fallback's descent before the link came back: 0.5 s of it.
    let hover_z = r.lowest_between(AT - 1.0, AT);
    let dip = hover_z - r.lowest_between(AT, AT + 1.5);
    assert!(
        dip > 0.1 && dip < 0.5,
        "dipped {dip:.3} m before the link returned"
    );
    r.check_landed();
    r.check_touchdown();
    r.row(
        "07",
        "MAVLink link silent 1.5 s",
        "autopilot COM_OF_LOSS_T → Position (no remote: descends); companion: a 1.5 s hole in the autopilot's stream > COM_OF_LOSS_T → LAND, no resume",
        &format!("dipped {dip:.2} m in the silence; landed by the autopilot's LAND, disarmed"),
    );
}

#[test]
fn given_an_autopilot_that_refuses_the_mode_change_then_the_mission_aborts_on_the_ground() {
    let r = fly(
        &scenario("refuse", 14.0),
        FaultSchedule::single(0.0, 1e9, FaultKind::RefuseModeChanges),
        "refuse",
    );
    r.check_common();
    assert!(r.has("engage_refused"), "{:?}", r.failsafes());
    assert!(r.logged("mission", "mission aborted"));
    assert!(
        r.log
            .events
            .iter()
            .any(|e| e.msg.message.contains("EngageAndArm"))
    );
    // Never left the ground, never armed.
    let top =
        r.f.truth
            .iter()
            .map(|t| t.pos_w_m.z)
            .fold(f64::MIN, f64::max);
    assert!(top < r.ground_z() + 0.01, "rose to {top}");
    assert_eq!(r.f.report.final_phase, Some(Phase::Done));
    assert!(r.f.card.sim_s < 10.0, "aborted after the engage timeout");
    assert!(r.f.touchdown.is_none(), "{:?}", r.f.touchdown);
    r.row(
        "08",
        "autopilot refuses the mode change",
        "engage timeout (5 s) → abort",
        "never armed; mission aborted on the ground",
    );
}

#[test]
fn given_one_servo_silent_then_the_servo_guard_fires_and_the_vehicle_flies_on() {
    let r = fly(
        &scenario("servo-silent", 12.0),
        FaultSchedule::single(AT, AT + 0.5, FaultKind::ServoSilent { servo_id: 1 }),
        "servo-silent",
    );
    r.check_common();
    assert!(r.has("servo_fault"), "{:?}", r.failsafes());
    assert!(r.log.events.iter().any(|e| e.msg.name == "guard.servo"));
    r.check_flew_the_mission();
    r.check_landed();
    r.row(
        "09",
        "servo 1 silent 0.5 s",
        "servo timeout (200 ms) → hold, stow",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_a_servo_overload_error_then_the_arm_is_stowed_and_the_vehicle_flies_on() {
    let r = fly(
        &scenario("servo-overload", 12.0),
        FaultSchedule::single(AT, 1e9, FaultKind::ServoOverload { servo_id: 1 }),
        "servo-overload",
    );
    r.check_common();
    assert!(r.has("servo_fault"), "{:?}", r.failsafes());
    assert!(r.logged("guard.servo", ""));
    r.check_flew_the_mission();
    r.check_landed();
    r.row(
        "10",
        "servo 1 overload (error bit 5)",
        "servo hardware error → stow",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_a_05_kg_payload_beyond_the_mass_bound_then_the_pinned_warning_comes_and_it_flies_on() {
    // The experiment's projection bounds, [0.8, 1.8] kg (Sec. IV-B): vehicle and arm
    // (1.34 kg) plus 0.5 kg is beyond the upper one.
    let mut s = scenario("payload", 20.0);
    let pos = s
        .config
        .entry("position")
        .or_insert_with(|| toml::Value::Table(Default::default()));
    if let toml::Value::Table(t) = pos {
        t.insert("mass_max_kg".into(), toml::Value::Float(1.8));
    }
    let r = fly(
        &s,
        FaultSchedule::single(AT, 1e9, FaultKind::Payload { mass_kg: 0.5 }),
        "payload",
    );
    r.check_common();
    let cfg =
        osprey_sitl::fast::companion_config(&s, &Config::default(), Default::default()).unwrap();
    let with_payload = r.f.truth.last().unwrap().total_mass_kg;
    assert!(
        with_payload > cfg.position.mass_max_kg,
        "{with_payload} kg is inside the bound {}",
        cfg.position.mass_max_kg
    );
    assert!(r.has("mass_pinned"), "{:?}", r.failsafes());
    r.check_flew_the_mission();
    r.check_landed();
    r.row(
        "11",
        "0.5 kg payload (total above mass_max_kg)",
        "mass pinned at the projection bound (warning)",
        "flew on (robust term holds height); landed",
    );
}

#[test]
fn given_a_3_m_s_wind_gust_then_no_guard_fires_and_the_excursion_stays_small() {
    let r = fly(
        &scenario("gust", 14.0),
        FaultSchedule::single(
            AT,
            AT + 3.0,
            FaultKind::Wind {
                w_m_s: [3.0, 0.0, 0.0],
            },
        ),
        "gust",
    );
    r.check_common();
    assert!(r.failsafes().is_empty(), "{:?}", r.failsafes());
    assert!(r.f.card.pos_max_m < 0.3, "{}", r.f.card.pos_max_m);
    r.check_landed();
    r.row(
        "12",
        "wind gust 3 m/s for 3 s",
        "none expected",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_a_15_percent_thrust_loss_then_the_mass_estimate_absorbs_it_and_it_flies_on() {
    let r = fly(
        &scenario("sag", 16.0),
        FaultSchedule::single(AT, 1e9, FaultKind::ThrustLoss { fraction: 0.15 }),
        "sag",
    );
    r.check_common();
    r.check_flew_the_mission();
    // The adaptive law sees the lost thrust as mass: m̂ rises by ≈ 1/0.85.
    let m = |t: f64| {
        r.f.report
            .trace
            .iter()
            .find(|x| x.t_s >= t)
            .and_then(|x| x.mass_est_kg)
            .unwrap()
    };
    assert!(
        m(AT + 6.0) > m(AT - 0.1) * 1.05,
        "{} → {}",
        m(AT - 0.1),
        m(AT + 6.0)
    );
    r.check_landed();
    r.row(
        "13",
        "thrust loss 15 % (battery sag)",
        "none needed (m̂ absorbs it)",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_the_motive_clock_stepped_an_hour_and_back_then_the_straddling_frames_are_restamped_and_it_flies_on()
 {
    // The Motive PC's clock steps +1 h between one frame's exposure and its transmit (2 ms
    // into a mocap period, inside the 8 ms latency), then back a second later. Every tick and
    // the frame timestamp jump with it; the companion never reads Motive's absolute time, only
    // the tick difference transmit − mid-exposure, which is the step itself in the two
    // straddling frames (3600.008 s, then transmit an hour *before* mid-exposure).
    let step_at = AT + 0.002;
    let r = fly(
        &scenario("motive-clock", 14.0),
        FaultSchedule::single(
            step_at,
            step_at + 1.0,
            FaultKind::MocapClockStep { step_s: 3600.0 },
        ),
        "motive-clock",
    );
    r.check_common();
    // Exactly the two straddling frames had no plausible latency; each was stamped with the
    // last plausible one (so no frame was lost and none mis-stamped), counted and logged.
    assert_eq!(
        r.f.report.mocap_latency_implausible, 2,
        "{}",
        r.f.report.mocap_latency_implausible
    );
    assert!(
        r.logged("mocap", "implausible system latency"),
        "no event in the log"
    );
    assert!(r.failsafes().is_empty(), "{:?}", r.failsafes());
    // Nothing reached the estimator stamped an hour off: every accepted sample's stamp is
    // within a frame and the latency of its tick, so tracking is as without the fault.
    assert!(r.f.card.pos_max_m < 0.05, "{}", r.f.card.pos_max_m);
    assert_eq!(r.f.report.frames_dropped, 0, "no frame refused");
    r.check_flew_the_mission();
    r.check_landed();
    r.row(
        "16",
        "Motive PC clock stepped +1 h, back 1 s later",
        "none needed: the 2 straddling frames' latency is implausible (> 1 s or negative) → stamped with the last plausible one, counted",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_the_autopilot_heartbeat_lost_while_the_link_still_flows_then_the_heartbeat_guard_lands_it()
{
    // HEARTBEAT stops at 6 s; attitude, ACKs and STATUSTEXT keep coming, and the autopilot
    // keeps flying our setpoints (PX4 does not need its own heartbeat to be heard). The
    // guard's age is the fresher of the simulated and the wall-clock one (run.rs: a
    // descheduled receive thread must not look like a loss), so in lockstep, which runs
    // 10–20× faster than the wall, it would fire only after 3 s of *wall* time (≈ 80 s
    // simulated in a first run): this one scenario runs in real time.
    let at = 6.0;
    let mission_s = 18.0;
    let r = fly_paced(
        &scenario("heartbeat", mission_s),
        &Config::default(),
        FaultSchedule::single(at, 1e9, FaultKind::HeartbeatSilent),
        "heartbeat",
        Pacing::Realtime,
    );
    r.check_common();
    // Not a pilot take-over (no heartbeat says the mode changed), not the autopilot's own
    // failsafe (its setpoint stream never stopped): the companion's heartbeat guard.
    assert!(r.has("heartbeat_lost"), "{:?}", r.failsafes());
    assert!(!r.has("pilot_takeover"), "{:?}", r.failsafes());
    assert!(
        r.f.autopilot_failsafes.is_empty(),
        "{:?}",
        r.f.autopilot_failsafes
    );
    assert!(
        r.logged("mission", "guard latched LAND"),
        "no guard LAND in the log: {:?} {:?}",
        r.failsafes(),
        r.log
            .events
            .iter()
            .map(|e| format!("{} {}: {}", e.msg.t_s, e.msg.name, e.msg.message))
            .collect::<Vec<_>>()
    );
    assert!(!r.logged("mission", "mission complete"));
    // Landed and disarmed before the mission would have ended (the run itself goes on a
    // few seconds after, closing down).
    let done = r
        .log
        .events
        .iter()
        .find(|e| e.msg.name == "mission" && e.msg.message.contains("disarmed: mission done"))
        .map(|e| e.msg.t_s)
        .expect("no disarm in the log");
    assert!(
        done < mission_s,
        "disarmed at {done} s: the guard did not land it"
    );
    // LAND was accepted (ACKed) though no heartbeat could confirm it: no fallback descent.
    assert!(!r.has("land_refused"), "{:?}", r.failsafes());
    assert!(r.logged("command", "Land: accepted, not confirmed"));
    // The guard's 3 s timeout, then the autopilot's LAND: down a few seconds later, not at
    // the mission's end.
    // The last heartbeat came up to 1 s (its period) before `at`, so the guard's 3 s run
    // out from `at` + 2 s: level until then (here it fired at 8.53 s, and PX4's LAND goes
    // down at 0.7 m/s).
    let lowest_before = r.lowest_between(at, at + 2.0);
    assert!(
        lowest_before > 0.9,
        "sank before the timeout: {lowest_before}"
    );
    r.check_landed();
    r.row(
        "17",
        "autopilot heartbeat lost (the rest of the link flows)",
        "heartbeat guard (3 s) → LAND (ACKed, unconfirmed)",
        "landed by the autopilot's LAND; disarm ACKed, mission done",
    );
}

#[test]
fn given_the_autopilot_refusing_land_then_the_companion_retries_and_flies_the_descent_itself() {
    // The mission ends at 10 s and asks for LAND; the autopilot denies it (twice).
    let r = fly(
        &scenario("refuse-land", 10.0),
        FaultSchedule::single(0.0, 1e9, FaultKind::RefuseLand),
        "refuse-land",
    );
    r.check_common();
    assert!(r.has("land_refused"), "{:?}", r.failsafes());
    assert!(r.logged("guard.land", "retrying"), "no retry in the log");
    assert!(r.logged("guard.land", "the companion flies the descent"));
    assert!(
        r.f.autopilot_failsafes.is_empty(),
        "{:?}",
        r.f.autopilot_failsafes
    );
    // The descent: level and at the bounded rate (the truth's vertical speed while above the
    // last 5 cm never beyond the 0.3 m/s reference by more than the loop's transient).
    let ground = r.ground_z();
    let mut fastest = 0.0f64;
    for w in r.f.truth.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        if a.t_s > AT && a.pos_w_m.z > ground + 0.05 {
            let vz = (b.pos_w_m.z - a.pos_w_m.z) / (b.t_s - a.t_s);
            fastest = fastest.max(-vz);
        }
    }
    // Twice the 0.3 m/s reference at most (the law's transient as the reference starts to
    // sink at once), and a touchdown at about the reference rate.
    assert!(fastest < 0.6, "descended at up to {fastest:.3} m/s");
    let td = r.f.touchdown.unwrap();
    assert!(td.speed_m_s < 0.45, "touchdown at {:.3} m/s", td.speed_m_s);
    r.check_landed();
    r.row(
        "18",
        "autopilot refuses LAND (mission end)",
        "retry, then companion-driven descent (level, 0.3 m/s) → disarm",
        "landed by the companion, disarmed",
    );
}

#[test]
fn given_mocap_lost_and_the_autopilot_refusing_land_then_the_companion_descends_blind_and_disarms()
{
    // The case: mocap gone for good at 8 s, the mocap guard wants LAND, the
    // autopilot denies it. The companion flies the level descent open loop and, with no
    // height to see the ground by, disarms once the last fresh height says it must be down.
    let r = fly(
        &scenario("refuse-land-blind", 14.0),
        FaultSchedule::new(vec![
            Fault::new(AT, 1e9, FaultKind::MocapDropout),
            Fault::new(0.0, 1e9, FaultKind::RefuseLand),
        ]),
        "refuse-land-blind",
    );
    r.check_common();
    assert!(
        r.has("mocap_lost") && r.has("land_refused"),
        "{:?}",
        r.failsafes()
    );
    assert!(r.logged("guard.land", "the companion flies the descent"));
    assert!(r.logged("mission", "blind descent"), "no blind disarm");
    assert!(
        r.f.autopilot_failsafes.is_empty(),
        "{:?}",
        r.f.autopilot_failsafes
    );
    r.check_landed();
    r.row(
        "19",
        "mocap lost for good, then the autopilot refuses LAND",
        "mocap lost → LAND refused ×2 → blind level descent (0.3 m/s) → disarm when due",
        "landed by the companion without mocap, disarmed",
    );
}

#[test]
fn given_the_autopilot_ignoring_land_then_its_own_setpoint_loss_failsafe_lands_it() {
    // LAND dropped unanswered. The companion waits for the ACK (3 × 0.5 s per attempt, wall
    // time) and streams nothing meanwhile (a LAND means "stop commanding attitude"), so the
    // autopilot's COM_OF_LOSS_T (1 s) fires first: Position, which without a remote descends
    // at the land speed and disarms on the ground.
    let r = fly(
        &scenario("ignore-land", 10.0),
        FaultSchedule::single(0.0, 1e9, FaultKind::IgnoreLand),
        "ignore-land",
    );
    r.check_common();
    assert!(
        r.f.autopilot_failsafes
            .iter()
            .any(|x| x.contains("offboard control lost")),
        "{:?}",
        r.f.autopilot_failsafes
    );
    assert!(!r.has("land_refused"), "{:?}", r.failsafes());
    assert!(!r.has("pilot_takeover"), "{:?}", r.failsafes());
    r.check_landed();
    r.row(
        "20",
        "autopilot ignores LAND (no ACK, mission end)",
        "none of ours: setpoints stop while the ACK is awaited → the autopilot's COM_OF_LOSS_T → Position (no remote: descends)",
        "landed by the autopilot's fallback, disarmed",
    );
}

/// A model the companion must refuse before anything moves: `wire::run` fails with the
/// policy error, before the link opens (so nothing armed) and before a log was created.
fn assert_refused(tag: &str, onnx: &[u8], json: Option<String>, expect: &str) {
    let d = log_dir(tag);
    std::fs::create_dir_all(&d).unwrap();
    let path = d.join("p.onnx");
    if !onnx.is_empty() {
        std::fs::write(&path, onnx).unwrap();
    }
    if let Some(j) = json {
        std::fs::write(d.join("p.json"), j).unwrap();
    }
    let mut cfg = Config::default();
    cfg.arm.policy_onnx = Some(path.display().to_string());
    let logs = d.join("logs");
    let r = wire::run(
        &scenario(tag, 10.0),
        &cfg,
        &WireOptions {
            log_dir: logs.clone(),
            ..WireOptions::default()
        },
    );
    let e = match r {
        Err(wire::WireError::Companion(osprey::runtime::run::RunError::Policy(e))) => e.to_string(),
        other => panic!("{tag}: expected a policy refusal, got {other:?}"),
    };
    eprintln!("{tag}: {e}");
    assert!(e.contains(expect), "{tag}: {e}");
    assert!(!logs.exists(), "no log before the policy is accepted");
    let _ = std::fs::remove_dir_all(&d);
}

fn policy_spec(bytes: &[u8]) -> String {
    use osprey::arm::ObservationKind;
    use osprey::arm::spec::{JointLimitsSpec, PolicySpec, TrainingSpec, sha256_hex};
    PolicySpec::for_mlp(
        ObservationKind::Paper,
        JointLimitsSpec {
            min_rad: [3.15, -2.6],
            max_rad: [6.25, 2.6],
        },
        sha256_hex(bytes),
        TrainingSpec {
            command: "test".into(),
            seed: 1,
            episodes: 1,
            wall_s: 0.0,
            git_rev: "test".into(),
        },
    )
    .to_json()
}

fn mlp(n_in: usize, n_out: usize) -> Vec<u8> {
    use osprey::arm::onnx::{Activation, Dense, export_mlp};
    let layer = Dense {
        n_in,
        n_out,
        weight: vec![0.0; n_in * n_out],
        bias: vec![0.0; n_out],
    };
    export_mlp("obs", "action", &[(layer, Activation::Tanh)]).unwrap()
}

#[test]
fn given_a_missing_corrupt_or_wrong_shape_model_then_the_wire_companion_refuses_before_flying() {
    let good = mlp(7, 2);
    // Missing: no model (a spec next to where it should be), then no spec either.
    assert_refused("onnx-missing", &[], Some(policy_spec(&good)), "p.onnx");
    assert_refused("onnx-and-spec-missing", &[], None, "p.json");
    // Corrupted: the bytes on disk are not the ones the spec's sha256 names.
    let mut bad = good.clone();
    let n = bad.len() / 2;
    bad[n] ^= 0xff;
    assert_refused("onnx-corrupt", &bad, Some(policy_spec(&good)), "sha256");
    // Not an ONNX file at all, with a spec that matches its (garbage) bytes.
    let junk = b"this is not a model".to_vec();
    assert_refused("onnx-junk", &junk, Some(policy_spec(&junk)), "not a model");
    // Wrong shape: 7 → 3 where the spec (and the arm) want 7 → 2.
    let wide = mlp(7, 3);
    assert_refused("onnx-shape", &wide, Some(policy_spec(&wide)), "[-1, 3]");
    if let Ok(dir) = std::env::var("OSPREY_CAMPAIGN_DIR") {
        let _ = std::fs::write(
            Path::new(&dir).join("14.md"),
            "| ONNX model missing / corrupt (sha256) / not ONNX / 7→3 | start-up check (policy load) | refused | no flight: `wire::run` → policy error before the link opens, no log | – | – | – | – | – | – | – |\n",
        );
    }
}

/// The wall clock (`SystemTime`) never times anything in flight: the runtime, estimator,
/// guards, mission and log stamps run on the injected `Clock` (monotonic on the vehicle,
/// simulated here), and the log maps stamps to UTC through one epoch read at creation. So a
/// wall-clock jump (NTP step, GPS time, an operator's `date -s`) mid-flight changes nothing
/// but nothing could show it either — hence this check of the sources: the only reads of
/// `SystemTime::now` in the library are the log's epoch/file name helper, and no core module
/// reads `Instant::now` (the shells' uses are wall-time timeouts, which are monotonic). The
/// jump itself is injected in `tests/it/wall_clock_jump.rs` (libfaketime).
#[test]
fn given_the_flight_code_then_wall_clock_reads_are_confined_to_the_log_epoch() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../src");
    let mut system_now = Vec::new();
    let mut instant_in_core = Vec::new();
    let mut stack = vec![src.clone()];
    while let Some(d) = stack.pop() {
        for e in std::fs::read_dir(&d).unwrap() {
            let p = e.unwrap().path();
            if p.is_dir() {
                stack.push(p);
                continue;
            }
            if p.extension().is_none_or(|x| x != "rs") {
                continue;
            }
            let rel = p.strip_prefix(&src).unwrap().display().to_string();
            let text = std::fs::read_to_string(&p).unwrap();
            // Tests may do what they like.
            let code = text.split("#[cfg(test)]").next().unwrap_or("");
            if code.contains("SystemTime::now") {
                system_now.push(rel.clone());
            }
            let core = [
                "control/",
                "estimate/",
                "traj/",
                "runtime/guards",
                "runtime/tick.rs",
                "runtime/mission.rs",
                "frames.rs",
            ];
            if core.iter().any(|c| rel.starts_with(c)) && code.contains("Instant::now") {
                instant_in_core.push(rel);
            }
        }
    }
    system_now.sort();
    // cli/ may print UTC times for humans; the flight library reads it only for the log epoch.
    let lib: Vec<&String> = system_now
        .iter()
        .filter(|p| !p.starts_with("cli/"))
        .collect();
    // log/writer.rs: the log's UTC epoch and file name, read once at creation.
    // io/mavlink/signing.rs: MAVLink 2 signing timestamps are wall time by the spec; the
    //   Signer keeps them strictly increasing (max(now, last + 1)), so a backward jump cannot
    //   make the autopilot reject our frames as replays.
    // arm/ort_runtime.rs: a unique scratch-directory name when provisioning the runtime
    //   library (before any flight).
    assert_eq!(
        lib,
        [
            "arm/ort_runtime.rs",
            "io/mavlink/signing.rs",
            "log/writer.rs"
        ],
        "a new wall-clock read: {system_now:?}"
    );
    assert!(
        instant_in_core.is_empty(),
        "Instant::now in core code: {instant_in_core:?}"
    );
    // The injected jump (libfaketime on the `osprey sitl` child, signing on) is
    // `tests/it/wall_clock_jump.rs`; it writes the campaign table's rows 15a–c.
}

//! Every guard, triggered in a fast-SITL flight through the companion's own `tick`, and the
//! vehicle's response checked on the plant (not on the guard's word).
//!
//! Base flight: take off to 1 m in 5 s, hover, no payload; faults start at 8 s.

use osprey::config::Config;
use osprey::control::controller::PositionController;
use osprey::control::position::{PositionOutput, PositionSetpoint};
use osprey::control::registry;
use osprey::control::{ControlError, VehicleState};
use osprey::runtime::guards::{EventKind, GuardId};
use osprey_sitl::fast::{self, Faults, Flight, GainSet, RunOptions, Scenario};

const FAULT_S: f64 = 8.0;

fn hover(duration_s: f64, config: &str) -> Scenario {
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = "guard-hover".into();
    s.duration_s = duration_s;
    s.payload.clear();
    let extra: toml::Table = toml::from_str(config).unwrap();
    for (k, v) in extra {
        s.config.insert(k, v);
    }
    s
}

fn fly(s: &Scenario, faults: Faults) -> Flight {
    let cfg = fast::companion_config(s, &Config::default(), GainSet::Default).unwrap();
    let c = registry::build(registry::PRIMARY, &cfg).unwrap();
    let opts = RunOptions {
        faults,
        ..RunOptions::default()
    };
    fast::run(s, &cfg, c, &opts).unwrap()
}

fn kinds(f: &Flight, g: GuardId) -> Vec<EventKind> {
    f.guard_events
        .iter()
        .filter(|e| e.guard == g)
        .map(|e| e.kind)
        .collect()
}

fn first(f: &Flight, g: GuardId, k: EventKind) -> f64 {
    f.guard_events
        .iter()
        .find(|e| e.guard == g && e.kind == k)
        .map(|e| e.stamp.as_secs_f64())
        .unwrap_or_else(|| panic!("no {g:?} {k:?} in {:?}", f.guard_events))
}

/// Lowest height and the last height of the flight after `from_s`.
fn heights(f: &Flight, from_s: f64) -> (f64, f64) {
    let z: Vec<f64> = f
        .trace
        .iter()
        .filter(|s| s.t_s >= from_s)
        .map(|s| s.pos_w_m.z)
        .collect();
    (
        z.iter().copied().fold(f64::INFINITY, f64::min),
        *z.last().unwrap(),
    )
}

/// A LAND response: commanded within `(lo, hi)` s, the vehicle came down under the
/// autopilot's LAND without crashing, and the companion sent no setpoint after the command.
fn assert_landed(f: &Flight, lo: f64, hi: f64) {
    let at = f.land_commanded_s.expect("LAND commanded");
    assert!(
        at > lo && at < hi,
        "LAND at {at} s, expected in ({lo}, {hi})"
    );
    assert!(f.landed, "{:?}", f.card);
    assert!(!f.card.crashed);
    let ground = f.trace[0].pos_w_m.z;
    let last = f.trace.last().unwrap();
    assert!(
        (last.pos_w_m.z - ground).abs() < 0.05,
        "ended at z = {}, the ground is at {ground}",
        last.pos_w_m.z
    );
    assert!(f.card.sim_s < 30.0, "the flight ended at touchdown");
}

#[test]
fn given_a_short_mocap_gap_when_it_passes_100_ms_then_level_descend_and_recover() {
    let s = hover(14.0, "");
    let f = fly(
        &s,
        Faults {
            mocap_blackout_s: Some((FAULT_S, FAULT_S + 0.5)),
            ..Faults::default()
        },
    );
    assert_eq!(
        kinds(&f, GuardId::Mocap),
        [EventKind::Triggered, EventKind::Recovered]
    );
    let t = first(&f, GuardId::Mocap, EventKind::Triggered);
    assert!(t > FAULT_S + 0.09 && t < FAULT_S + 0.13, "stale at {t}");
    assert!(f.land_commanded_s.is_none() && !f.card.crashed);
    assert!(f.card.failsafes.contains(&"mocap_stale".to_string()));
    // Flying blind it sank (the open-loop descent), but not far; then it climbed back.
    let (zmin, zend) = heights(&f, FAULT_S);
    assert!(zmin < 0.99 && zmin > 0.6, "lowest {zmin}");
    assert!((zend - 1.0).abs() < 0.05, "back at {zend}");
}

#[test]
fn given_mocap_lost_for_over_a_second_then_land_is_commanded_and_the_vehicle_lands() {
    let s = hover(40.0, "");
    let f = fly(
        &s,
        Faults {
            mocap_blackout_s: Some((FAULT_S, 1e9)),
            ..Faults::default()
        },
    );
    assert_eq!(
        kinds(&f, GuardId::Mocap),
        [EventKind::Triggered, EventKind::Escalated]
    );
    assert_landed(&f, FAULT_S + 0.99, FAULT_S + 1.05);
    assert!(f.card.failsafes.contains(&"mocap_lost".to_string()));
}

#[test]
fn given_the_autopilot_heartbeat_stops_then_after_its_timeout_the_vehicle_lands() {
    let s = hover(40.0, "");
    let f = fly(
        &s,
        Faults {
            heartbeat_blackout_s: Some((FAULT_S, 1e9)),
            ..Faults::default()
        },
    );
    assert_eq!(kinds(&f, GuardId::Heartbeat), [EventKind::Triggered]);
    assert_landed(&f, FAULT_S + 2.99, FAULT_S + 3.05);
}

#[test]
fn given_a_geofence_below_the_hover_height_when_the_vehicle_climbs_through_it_then_it_lands() {
    let s = hover(40.0, "[guards]\ngeofence_max_m = [4.0, 4.0, 0.7]\n");
    let f = fly(&s, Faults::default());
    assert_eq!(kinds(&f, GuardId::Geofence)[0], EventKind::Triggered);
    let crossing = f
        .trace
        .iter()
        .find(|s| s.pos_w_m.z > 0.7)
        .map(|s| s.t_s)
        .unwrap();
    assert_landed(&f, crossing - 0.02, crossing + 0.05);
    let top = f.trace.iter().map(|s| s.pos_w_m.z).fold(0.0, f64::max);
    assert!(top < 0.9, "overshot the fence to {top}");
}

#[test]
fn given_a_tilt_limit_below_the_figure_eight_banking_then_the_tilt_guard_lands() {
    // The lemniscate banks the vehicle by several degrees; 0.03 rad for 100 ms is exceeded
    // once the figure has ramped up, never on the ground or in the climb.
    let mut s = Scenario::load("paper-lemniscate").unwrap();
    s.duration_s = 40.0;
    s.payload.clear();
    s.config.insert(
        "guards".into(),
        toml::from_str("tilt_max_rad = 0.03\ntilt_time_ms = 100.0").unwrap(),
    );
    let f = fly(&s, Faults::default());
    assert_eq!(kinds(&f, GuardId::Tilt)[0], EventKind::Triggered);
    let t = first(&f, GuardId::Tilt, EventKind::Triggered);
    assert!(t > s.takeoff.duration_s, "tilt guard at {t} s");
    assert_landed(&f, t - 0.01, t + 0.02);
}

#[test]
fn given_a_setpoint_tilt_limit_then_steep_setpoints_are_clamped_and_the_flight_goes_on() {
    let mut s = Scenario::load("paper-lemniscate").unwrap();
    s.duration_s = 20.0;
    s.payload.clear();
    let loose = fly(&s, Faults::default());
    s.config.insert(
        "guards".into(),
        toml::from_str("setpoint_tilt_max_rad = 0.02").unwrap(),
    );
    let tight = fly(&s, Faults::default());
    assert_eq!(
        kinds(&tight, GuardId::SetpointTilt)[0],
        EventKind::Triggered
    );
    assert!(kinds(&loose, GuardId::SetpointTilt).is_empty());
    assert!(!tight.card.crashed && tight.land_commanded_s.is_none());
    // A 0.02 rad tilt cannot follow the figure: the tracking error grows, but it flies.
    assert!(
        tight.card.pos_max_m > 2.0 * loose.card.pos_max_m,
        "{} vs {}",
        tight.card.pos_max_m,
        loose.card.pos_max_m
    );
}

#[test]
fn given_a_thrust_ceiling_below_hover_then_the_thrust_is_clamped_and_a_saturation_warning_comes() {
    let s = hover(10.0, "[guards]\nthrust_max_norm = 0.3\n");
    let f = fly(&s, Faults::default());
    assert_eq!(kinds(&f, GuardId::Thrust), [EventKind::Warning]);
    assert!(f.trace.iter().all(|s| s.thrust_norm <= 0.3 + 1e-12));
    let ground = f.trace[0].pos_w_m.z;
    let top = f.trace.iter().map(|s| s.pos_w_m.z).fold(0.0, f64::max);
    assert!(
        top < ground + 0.05,
        "climbed to {top} from {ground} on a capped thrust"
    );
    assert!(f.card.failsafes.contains(&"thrust_saturated".to_string()));
}

/// The adaptive law until `after` updates, then garbage.
#[derive(Clone)]
struct GoesBad {
    inner: Box<dyn PositionController>,
    after: u64,
    n: u64,
}

impl PositionController for GoesBad {
    fn name(&self) -> &str {
        "goes-bad"
    }
    fn update(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        self.n += 1;
        let mut out = self.inner.update(state, sp, dt_s)?;
        if self.n > self.after {
            out.thrust_norm = f64::NAN;
        }
        Ok(out)
    }
    fn mass_estimate_kg(&self) -> Option<f64> {
        self.inner.mass_estimate_kg()
    }
    fn reset(&mut self) {
        self.n = 0;
        self.inner.reset();
    }
}

#[test]
fn given_a_controller_that_outputs_nan_then_no_nan_is_sent_and_after_500_ms_it_lands() {
    let s = hover(40.0, "");
    let cfg = fast::companion_config(&s, &Config::default(), GainSet::Default).unwrap();
    let c = Box::new(GoesBad {
        inner: registry::build(registry::PRIMARY, &cfg).unwrap(),
        after: (FAULT_S * 120.0) as u64,
        n: 0,
    });
    let f = fast::run(&s, &cfg, c, &RunOptions::default()).unwrap();
    assert_eq!(
        kinds(&f, GuardId::NonFinite),
        [EventKind::Triggered, EventKind::Escalated]
    );
    assert!(f.trace.iter().all(|s| s.thrust_norm.is_finite()));
    let t = first(&f, GuardId::NonFinite, EventKind::Triggered);
    assert_landed(&f, t + 0.49, t + 0.52);
}

#[test]
fn given_a_servo_overload_then_the_arm_is_stowed_and_the_vehicle_keeps_flying() {
    let s = hover(16.0, "");
    let f = fly(
        &s,
        Faults {
            servo_error_from_s: Some((FAULT_S, 0x20)),
            ..Faults::default()
        },
    );
    assert_eq!(kinds(&f, GuardId::Servo), [EventKind::Triggered]);
    let before = f.trace.iter().find(|s| s.t_s >= FAULT_S - 0.1).unwrap();
    let last = f.trace.last().unwrap();
    let stow = osprey::runtime::tick::STOW_RAD;
    // The reference holds the arm forward (4.95, 0.25); the stow pose hangs it down.
    assert!(
        (before.eta_rad[0] - 4.95).abs() < 0.05,
        "{:?}",
        before.eta_rad
    );
    assert!(
        (last.eta_rad[0] - stow[0]).abs() < 0.05,
        "{:?}",
        last.eta_rad
    );
    assert!(
        (last.eta_rad[1] - stow[1]).abs() < 0.05,
        "{:?}",
        last.eta_rad
    );
    assert!(f.land_commanded_s.is_none() && !f.card.crashed);
    assert!((last.pos_w_m.z - 1.0).abs() < 0.05);
}

#[test]
fn given_mass_bounds_below_the_true_mass_then_the_pinned_estimate_raises_a_warning() {
    let s = hover(
        16.0,
        "[position]\nmass_max_kg = 1.1\nmass_initial_kg = 1.0\n",
    );
    let f = fly(&s, Faults::default());
    assert_eq!(kinds(&f, GuardId::MassPinned)[0], EventKind::Warning);
    let t = first(&f, GuardId::MassPinned, EventKind::Warning);
    let m = f
        .trace
        .iter()
        .find(|s| s.t_s >= t)
        .unwrap()
        .mass_est_kg
        .unwrap();
    assert!((m - 1.1).abs() < 0.006, "m̂ {m} at the warning");
    assert!(f.card.failsafes.contains(&"mass_pinned".to_string()));
}

#[test]
fn given_the_pilot_switches_mode_then_osprey_stops_commanding_and_logs_it() {
    let s = hover(14.0, "");
    let f = fly(
        &s,
        Faults {
            pilot_takeover_s: Some(FAULT_S),
            ..Faults::default()
        },
    );
    assert!(f.pilot_override);
    assert_eq!(f.other_events.len(), 1, "{:?}", f.other_events);
    assert!(f.other_events[0].message.contains("POSCTL"));
    let at = f.other_events[0].stamp.as_secs_f64();
    assert!((FAULT_S..FAULT_S + 0.02).contains(&at), "{at}");
    // Setpoints stop at the takeover: ≈ 120 per second before it, none after.
    let expected = (FAULT_S * 120.0) as u64;
    assert!(
        f.card.setpoints_tx <= expected + 3 && f.card.setpoints_tx + 3 >= expected,
        "{} setpoints",
        f.card.setpoints_tx
    );
    assert!(f.land_commanded_s.is_none() && !f.card.crashed);
}

use nalgebra::Vector3;
use proptest::prelude::*;

use super::*;

fn at(s: f64) -> Stamp {
    Stamp::from_secs_f64(s)
}

/// A scripted autopilot and vehicle, fed to a supervisor tick by tick.
struct Flight {
    s: Supervisor,
    heartbeats: u64,
    armed: bool,
    mode: Option<FlightMode>,
    z: Option<f64>,
    pos_age_s: f64,
    stop: bool,
    guard_landing: bool,
    pilot: bool,
    mission: Progress,
}

impl Flight {
    fn new() -> Self {
        Self::with(&Config::default())
    }

    fn with(cfg: &Config) -> Self {
        Self {
            s: Supervisor::new(cfg),
            heartbeats: 0,
            armed: false,
            mode: Some(FlightMode::Other(0)),
            z: Some(0.0),
            pos_age_s: 0.0,
            stop: false,
            guard_landing: false,
            pilot: false,
            mission: Progress::Ready {
                start_w_m: Vector3::zeros(),
            },
        }
    }

    fn report(&self) -> TickReport {
        TickReport {
            autopilot: AutopilotView {
                heartbeats: self.heartbeats,
                heartbeat_wall_age_s: Some(0.0),
                armed: self.armed,
                mode: self.mode,
            },
            pos_w_m: self.z.map(|z| Vector3::new(0.0, 0.0, z)),
            pos_age_s: self.pos_age_s,
            stop_requested: self.stop,
            guard_landing: self.guard_landing,
            pilot_took_over: self.pilot,
            mission: self.mission,
        }
    }

    fn tick(&mut self, t: f64) -> Orders {
        self.heartbeats += 1;
        let r = self.report();
        self.s.handle(at(t), &Input::Tick(r))
    }

    /// Preflight → Engage at 0 s, asked at 0.5 s, armed in the companion's mode at 1 s.
    fn airborne(z: f64) -> Self {
        let mut f = Self::new();
        f.tick(0.0);
        assert_eq!(f.tick(0.5).commands, vec![Command::EngageAndArm]);
        f.armed = true;
        f.mode = Some(FlightMode::External);
        f.z = Some(z);
        f.tick(1.0);
        assert_eq!(f.s.phase(), Phase::Flying);
        f
    }
}

#[test]
fn given_a_flight_then_it_goes_preflight_engage_flying_landing_done_disarmed() {
    let mut f = Flight::new();
    f.mission = Progress::NotReady;
    f.tick(0.0);
    assert_eq!(f.s.phase(), Phase::Preflight);
    f.mission = Progress::Ready {
        start_w_m: Vector3::zeros(),
    };
    let o = f.tick(0.1);
    assert_eq!(f.s.phase(), Phase::Engage);
    assert!(o.commands.is_empty());
    // The hold streams for ENGAGE_STREAM_S before the engage is asked, once.
    assert!(f.tick(0.5).commands.is_empty());
    assert_eq!(f.tick(0.6).commands, vec![Command::EngageAndArm]);
    assert!(f.tick(0.7).commands.is_empty());
    assert!(!f.s.engaged());
    f.armed = true;
    f.mode = Some(FlightMode::External);
    f.tick(1.0);
    assert!(f.s.engaged() && f.s.in_companion_mode());
    f.mission = Progress::Complete;
    assert_eq!(f.tick(11.0).commands, vec![Command::Land]);
    assert_eq!(f.s.phase(), Phase::Landing);
    assert!(f.s.landing() && !f.s.companion_descent());
    // In the LAND Osprey asked for: still its mode.
    f.mode = Some(FlightMode::Land);
    f.z = Some(0.5);
    assert!(f.tick(11.1).commands.is_empty());
    assert!(f.s.in_companion_mode());
    // Down: the autopilot's LAND disarms by itself; the supervisor asks only after
    // AUTOPILOT_LAND_WAIT_S (an earlier ask is refused by both firmwares).
    f.z = Some(0.02);
    assert!(f.tick(12.0).commands.is_empty());
    assert!(
        f.tick(12.0 + AUTOPILOT_LAND_WAIT_S - 0.01)
            .commands
            .is_empty()
    );
    assert_eq!(
        f.tick(12.0 + AUTOPILOT_LAND_WAIT_S).commands,
        vec![Command::Disarm]
    );
    f.armed = false;
    f.tick(17.0);
    assert_eq!(f.s.phase(), Phase::Done);
    assert_eq!(f.s.ending(), Some(&Ending::Disarmed));
    // Nothing after the end.
    f.guard_landing = true;
    assert!(f.tick(18.0).commands.is_empty());
    assert!(
        f.s.handle(at(18.1), &Input::ControlLand)
            .commands
            .is_empty()
    );
}

#[test]
fn given_an_autopilot_that_disarms_itself_on_landing_then_no_disarm_is_asked() {
    let mut f = Flight::airborne(1.0);
    f.mission = Progress::Complete;
    f.tick(2.0);
    f.mode = Some(FlightMode::Land);
    f.z = Some(0.0);
    let mut asked = 0;
    // Down from 3 s; ArduPilot's LAND disarms on its land detector, PX4's 2 s after its
    // own (3.4 s after the touchdown in PX4 SITL).
    for i in 0..34 {
        asked += f.tick(3.0 + 0.1 * f64::from(i)).commands.len();
    }
    f.armed = false;
    asked += f.tick(6.1).commands.len();
    assert_eq!(asked, 0);
    assert_eq!(f.s.ending(), Some(&Ending::Disarmed));
}

#[test]
fn given_a_refused_disarm_then_it_is_asked_again_each_second_at_most_five_times() {
    let mut f = Flight::airborne(0.0);
    f.mission = Progress::Complete;
    f.tick(11.0);
    // Down from 11.0 s: asked at 11 + AUTOPILOT_LAND_WAIT_S; still armed (refused): again
    // every second, five in all.
    let asks: Vec<f64> = (1..400)
        .map(|i| 11.0 + 0.05 * f64::from(i))
        .filter(|&t| f.tick(t).commands.contains(&Command::Disarm))
        .collect();
    assert_eq!(asks.len(), DISARM_ASKS_MAX as usize, "{asks:?}");
    assert!(
        (asks[0] - 11.0 - AUTOPILOT_LAND_WAIT_S).abs() < 0.051,
        "{asks:?}"
    );
    for w in asks.windows(2) {
        assert!((w[1] - w[0] - DISARM_RETRY_S).abs() < 0.051, "{asks:?}");
    }
    // Once the autopilot disarms, done, and nothing more is asked.
    f.armed = false;
    assert!(f.tick(40.0).commands.is_empty());
    assert_eq!(f.s.phase(), Phase::Done);
}

#[test]
fn given_an_autopilot_that_never_engages_then_after_the_timeout_the_flight_aborts() {
    let mut f = Flight::new();
    f.tick(0.0);
    assert_eq!(f.tick(0.6).commands, vec![Command::EngageAndArm]);
    // Refused: never engaged, never armed. Still waiting just before the timeout…
    let t_abort = 0.6 + ENGAGE_TIMEOUT_S;
    f.tick(t_abort - 0.01);
    assert_eq!(f.s.phase(), Phase::Engage);
    assert!(!f.s.engage_failed());
    // …then it gives up, on the ground and disarmed: done, with an error event.
    let o = f.tick(t_abort);
    assert_eq!(f.s.phase(), Phase::Done);
    assert!(f.s.engage_failed());
    assert_eq!(o.failsafes, vec!["engage_refused"]);
    assert!(
        o.events
            .iter()
            .any(|(l, _, t)| *l == Level::Error && t.contains("aborted"))
    );
    assert!(o.commands.is_empty());
    assert_eq!(f.s.ending(), Some(&Ending::NotArmed));

    // Armed but the mode refused: it lands (and then disarms) instead.
    let mut f = Flight::new();
    f.tick(0.0);
    f.tick(0.6);
    f.armed = true;
    assert_eq!(f.tick(t_abort).commands, vec![Command::Land]);
    assert_eq!(f.s.phase(), Phase::Landing);
}

#[test]
fn given_landing_without_a_position_when_the_autopilot_disarms_itself_then_the_flight_ends() {
    let mut f = Flight::airborne(1.0);
    f.guard_landing = true;
    f.z = None; // mocap lost
    assert_eq!(f.tick(2.0).commands, vec![Command::Land]);
    // The tick's own LAND (the guard's) is not sent twice.
    assert!(f.s.handle(at(2.0), &Input::ControlLand).commands.is_empty());
    f.tick(3.0);
    assert_eq!(f.s.phase(), Phase::Landing);
    f.armed = false;
    f.tick(6.0);
    assert_eq!(f.s.phase(), Phase::Done);
}

#[test]
fn given_land_refused_twice_then_the_companion_flies_the_descent_and_disarms_on_the_ground() {
    let mut f = Flight::airborne(1.0);
    f.guard_landing = true;
    assert_eq!(f.tick(2.0).commands, vec![Command::Land]);
    let refused = Input::Outcome {
        command: Command::Land,
        ok: false,
    };
    let o = f.s.handle(at(2.1), &refused);
    assert_eq!(o.commands, vec![Command::Land]);
    assert!(!f.s.companion_descent());
    let o = f.s.handle(at(2.2), &refused);
    assert!(o.commands.is_empty());
    assert_eq!(o.failsafes, vec!["land_refused"]);
    assert!(f.s.companion_descent() && f.s.landing());
    // More refusals change nothing: LAND is asked LAND_ATTEMPTS times in all.
    assert!(f.s.handle(at(2.3), &refused).commands.is_empty());
    // On the ground for DOWN_FOR_S: disarm, then done once the autopilot says so.
    f.z = Some(0.01);
    f.tick(20.0);
    assert!(f.tick(20.99).commands.is_empty());
    assert_eq!(f.tick(21.0).commands, vec![Command::Disarm]);
    // The ACK is enough, whatever the heartbeat still says.
    f.s.handle(
        at(21.05),
        &Input::Outcome {
            command: Command::Disarm,
            ok: true,
        },
    );
    assert!(!f.s.armed());
    f.tick(21.1);
    assert_eq!(f.s.ending(), Some(&Ending::Disarmed));
}

#[test]
fn given_land_refused_while_the_autopilot_lands_anyway_then_its_landing_is_left_alone() {
    let mut f = Flight::airborne(1.0);
    f.guard_landing = true;
    f.tick(2.0);
    // Its own failsafe got there first: the heartbeat shows LAND.
    f.mode = Some(FlightMode::Land);
    f.tick(2.05);
    for _ in 0..3 {
        let o = f.s.handle(
            at(2.1),
            &Input::Outcome {
                command: Command::Land,
                ok: false,
            },
        );
        assert!(o.commands.is_empty() && o.failsafes.is_empty());
    }
    assert!(!f.s.companion_descent());
}

#[test]
fn given_land_refused_and_mocap_lost_then_the_blind_descent_disarms_once_it_must_be_down() {
    let cfg = Config::default();
    let v = cfg.guards.stale_descent_m_s;
    let mut f = Flight::airborne(0.9);
    // Last fresh height 0.9 m at 2 s; then mocap is stale, a guard lands, LAND refused.
    f.tick(2.0);
    f.pos_age_s = 5.0;
    f.guard_landing = true;
    f.tick(2.2);
    for _ in 0..LAND_ATTEMPTS {
        f.s.handle(
            at(2.3),
            &Input::Outcome {
                command: Command::Land,
                ok: false,
            },
        );
    }
    assert!(f.s.companion_descent());
    let due = 2.0 + 0.9 / v + BLIND_TOUCHDOWN_MARGIN_S;
    // A stale estimate is not taken for the ground, however low it reads.
    f.z = Some(0.0);
    assert!(f.tick(due - 0.05).commands.is_empty());
    let o = f.tick(due + 0.01);
    assert_eq!(o.commands, vec![Command::Disarm]);
    assert!(o.events.iter().any(|(_, _, e)| e.contains("blind descent")));
    f.armed = false;
    f.tick(due + 0.1);
    assert_eq!(f.s.phase(), Phase::Done);
}

#[test]
fn given_an_operator_stop_while_flying_then_it_lands() {
    let mut f = Flight::airborne(1.0);
    f.stop = true;
    assert_eq!(f.tick(2.0).commands, vec![Command::Land]);
    assert_eq!(f.s.phase(), Phase::Landing);
}

#[test]
fn given_an_operator_stop_before_take_off_then_it_ends_unarmed() {
    let mut f = Flight::new();
    f.mission = Progress::NotReady;
    f.stop = true;
    assert!(f.tick(0.0).commands.is_empty());
    assert_eq!(f.s.ending(), Some(&Ending::NotArmed));
}

/// The flight of the duplicated stream: SIGTERM while the autopilot's LAND never completes.
/// The supervisor waits `shutdown_disarm_wait_s`, then ends, saying why.
#[test]
fn given_an_operator_stop_when_the_vehicle_never_disarms_then_the_wait_is_bounded() {
    let cfg = Config::default();
    let wait = cfg.guards.shutdown_disarm_wait_s;
    let mut f = Flight::airborne(1.0);
    f.stop = true;
    assert_eq!(f.tick(240.0).commands, vec![Command::Land]);
    // Still armed and up: it keeps waiting until the bound…
    f.tick(240.0 + wait - 0.01);
    assert_eq!(f.s.phase(), Phase::Landing);
    assert_eq!(f.s.stop_outcome(), None);
    // …then ends, naming why.
    let o = f.tick(240.0 + wait);
    assert_eq!(f.s.phase(), Phase::Done);
    let Some(StopOutcome::Abandoned(why)) = f.s.stop_outcome() else {
        panic!("{:?}", f.s.stop_outcome())
    };
    assert!(
        why.contains("still armed") && why.contains("shutdown_disarm_wait_s"),
        "{why}"
    );
    assert!(
        o.events
            .iter()
            .any(|(l, _, e)| *l == Level::Error && e.contains("still armed"))
    );
    assert!(matches!(f.s.ending(), Some(Ending::LeftToAutopilot(_))));
}

#[test]
fn given_an_operator_stop_when_the_autopilot_is_silent_then_it_ends_at_once() {
    let mut f = Flight::airborne(1.0);
    f.stop = true;
    // No heartbeat since 1.0 s, on either clock.
    let silent = |f: &mut Flight, t: f64| {
        let mut r = f.report();
        r.autopilot.heartbeat_wall_age_s = Some(t - 1.0);
        f.s.handle(at(t), &Input::Tick(r))
    };
    assert_eq!(silent(&mut f, 5.0).commands, vec![Command::Land]);
    silent(&mut f, 5.01);
    assert_eq!(f.s.phase(), Phase::Done);
    let Some(StopOutcome::Abandoned(why)) = f.s.stop_outcome() else {
        panic!("{:?}", f.s.stop_outcome())
    };
    assert!(why.contains("silent"), "{why}");
}

#[test]
fn given_an_operator_stop_when_it_lands_and_disarms_then_the_outcome_says_so() {
    let mut f = Flight::airborne(1.0);
    f.stop = true;
    f.tick(2.0);
    f.armed = false;
    f.tick(8.0);
    assert_eq!(f.s.phase(), Phase::Done);
    assert_eq!(f.s.stop_outcome(), Some(&StopOutcome::Disarmed));
}

#[test]
fn given_the_pilot_takes_over_then_nothing_is_commanded_and_the_run_ends_when_disarmed() {
    let mut f = Flight::airborne(1.0);
    f.pilot = true;
    f.mode = Some(FlightMode::Other(7));
    let o = f.tick(2.0);
    assert_eq!(o.failsafes, vec!["pilot_takeover"]);
    assert!(f.s.handed_over());
    // Mission end, guards, LAND refusals: nothing goes out any more.
    f.mission = Progress::Complete;
    f.guard_landing = true;
    f.z = Some(0.0);
    for i in 0..100 {
        assert!(f.tick(3.0 + 0.1 * f64::from(i)).commands.is_empty());
    }
    assert!(
        f.s.handle(at(13.0), &Input::ControlLand)
            .commands
            .is_empty()
    );
    assert_eq!(f.s.ending(), None);
    f.armed = false;
    f.tick(14.0);
    assert_eq!(f.s.ending(), Some(&Ending::Pilot));
}

#[test]
fn given_a_simulated_clock_either_heartbeat_clock_keeps_the_autopilot_heard() {
    let mut s = Supervisor::new(&Config::default());
    let report = |heartbeats, wall_age| TickReport {
        autopilot: AutopilotView {
            heartbeats,
            heartbeat_wall_age_s: wall_age,
            armed: false,
            mode: None,
        },
        pos_w_m: None,
        pos_age_s: f64::INFINITY,
        stop_requested: false,
        guard_landing: false,
        pilot_took_over: false,
        mission: Progress::NotReady,
    };
    // A new heartbeat counts as heard now, however old its wall receipt.
    s.handle(at(10.0), &Input::Tick(report(1, Some(50.0))));
    assert_eq!(s.heartbeat_at(), Some(at(10.0)));
    // No new one for 20 simulated s, but the wall says 0.2 s ago: heard 0.2 s ago.
    s.handle(at(30.0), &Input::Tick(report(1, Some(0.2))));
    let heard = s.heartbeat_at().map(Stamp::as_secs_f64).unwrap_or(0.0);
    assert!((heard - 29.8).abs() < 1e-6, "{heard}");
    assert!(!s.autopilot_silent(at(30.0)));
    // Both old: silent.
    s.handle(at(40.0), &Input::Tick(report(1, Some(10.2))));
    assert!(s.autopilot_silent(at(40.0)));
    assert!(Supervisor::new(&Config::default()).autopilot_silent(at(0.0)));
}

#[test]
fn given_the_autopilot_in_land_then_it_is_osprey_s_mode_only_after_osprey_asked_for_it() {
    let mut f = Flight::airborne(1.0);
    f.mode = Some(FlightMode::Land);
    // Not asked (its own failsafe): not our mode — the tick's pilot rule takes it.
    f.tick(2.0);
    assert!(!f.s.in_companion_mode());
    let mut g = Flight::airborne(1.0);
    g.stop = true;
    g.tick(2.0);
    g.mode = Some(FlightMode::Land);
    g.tick(2.1);
    assert!(g.s.in_companion_mode());
}

// Property tests: random flights. Each step either advances the clock with a random
// autopilot, vehicle, operator and guards, or answers one of the supervisor's outstanding
// commands (ACKed or refused), in any order — as the command thread does.

#[derive(Debug, Clone)]
enum Step {
    Tick {
        dt_s: f64,
        armed: bool,
        mode: u8,
        z: Option<f64>,
        stale: bool,
        heartbeat: bool,
        stop: bool,
        guard_landing: bool,
        pilot: bool,
        mission: u8,
    },
    Answer {
        ok: bool,
    },
    ControlLand,
}

fn step() -> impl Strategy<Value = Step> {
    prop_oneof![
        6 => (
            0.0..2.0f64,
            any::<bool>(),
            0u8..4,
            prop::option::weighted(0.9, -0.1..2.0f64),
            prop::bool::weighted(0.1),
            prop::bool::weighted(0.9),
            prop::bool::weighted(0.02),
            prop::bool::weighted(0.02),
            prop::bool::weighted(0.02),
            0u8..4,
        )
            .prop_map(
                |(dt_s, armed, mode, z, stale, heartbeat, stop, guard_landing, pilot, mission)| {
                    Step::Tick {
                        dt_s,
                        armed,
                        mode,
                        z,
                        stale,
                        heartbeat,
                        stop,
                        guard_landing,
                        pilot,
                        mission,
                    }
                }
            ),
        2 => any::<bool>().prop_map(|ok| Step::Answer { ok }),
        1 => Just(Step::ControlLand),
    ]
}

fn mode(m: u8) -> Option<FlightMode> {
    match m {
        0 => Some(FlightMode::External),
        1 => Some(FlightMode::Land),
        2 => Some(FlightMode::Other(3)),
        _ => None,
    }
}

fn progress(m: u8) -> Progress {
    match m {
        0 => Progress::NotReady,
        1 => Progress::Invalid,
        2 => Progress::Complete,
        _ => Progress::Ready {
            start_w_m: Vector3::zeros(),
        },
    }
}

/// Everything a random flight commanded.
#[derive(Debug, Default)]
struct Tally {
    engage: u32,
    land: u32,
    disarm: u32,
    after_hand_over: u32,
    after_end: u32,
    /// The supervisor's view of the arming when the run ended.
    armed_at_end: Option<bool>,
}

/// Fly `steps`; then, when `stop_after`, an operator stop with the autopilot alive for
/// `shutdown_disarm_wait_s` and more. Returns the supervisor, the tally and the last armed
/// state the autopilot reported.
fn fly(steps: &[Step], stop_after: bool) -> (Supervisor, Tally, bool) {
    let cfg = Config::default();
    let mut s = Supervisor::new(&cfg);
    let mut t = 0.0;
    let mut heartbeats = 0u64;
    let mut outstanding: Vec<Command> = Vec::new();
    let mut tally = Tally::default();
    let mut last_armed = false;
    let tail =
        (0..((cfg.guards.shutdown_disarm_wait_s + 5.0) / 0.1) as usize).map(|_| Step::Tick {
            dt_s: 0.1,
            armed: true,
            mode: 0,
            z: Some(1.0),
            stale: false,
            heartbeat: true,
            stop: true,
            guard_landing: false,
            pilot: false,
            mission: 3,
        });
    let all: Vec<Step> = if stop_after {
        steps.iter().cloned().chain(tail).collect()
    } else {
        steps.to_vec()
    };
    for st in &all {
        let (handed, ended) = (s.handed_over(), s.ending().is_some());
        let o = match st {
            Step::Tick {
                dt_s,
                armed,
                mode: m,
                z,
                stale,
                heartbeat,
                stop,
                guard_landing,
                pilot,
                mission,
            } => {
                t += dt_s;
                heartbeats += u64::from(*heartbeat);
                last_armed = *armed;
                let r = TickReport {
                    autopilot: AutopilotView {
                        heartbeats,
                        heartbeat_wall_age_s: None,
                        armed: *armed,
                        mode: mode(*m),
                    },
                    pos_w_m: z.map(|z| Vector3::new(0.0, 0.0, z)),
                    pos_age_s: if *stale { 5.0 } else { 0.0 },
                    stop_requested: *stop,
                    guard_landing: *guard_landing,
                    pilot_took_over: *pilot,
                    mission: progress(*mission),
                };
                s.handle(at(t), &Input::Tick(r))
            }
            Step::Answer { ok } => {
                if outstanding.is_empty() {
                    continue;
                }
                let command = outstanding.remove(0);
                s.handle(at(t), &Input::Outcome { command, ok: *ok })
            }
            Step::ControlLand => s.handle(at(t), &Input::ControlLand),
        };
        if handed {
            tally.after_hand_over += o.commands.len() as u32;
        }
        if ended {
            tally.after_end += o.commands.len() as u32;
        }
        for c in &o.commands {
            match c {
                Command::EngageAndArm => tally.engage += 1,
                Command::Land => tally.land += 1,
                Command::Disarm => tally.disarm += 1,
            }
        }
        outstanding.extend(o.commands);
        if !ended && s.ending().is_some() {
            tally.armed_at_end = Some(s.armed());
        }
    }
    (s, tally, last_armed)
}

proptest! {
    #![proptest_config(ProptestConfig::with_cases(400))]

    #[test]
    fn it_never_asks_to_arm_twice_and_bounds_land_and_disarm(
        steps in prop::collection::vec(step(), 0..400)
    ) {
        let (_, t, _) = fly(&steps, false);
        prop_assert!(t.engage <= 1, "{t:?}");
        prop_assert!(t.land <= LAND_ATTEMPTS, "{t:?}");
        prop_assert!(t.disarm <= DISARM_ASKS_MAX, "{t:?}");
    }

    #[test]
    fn no_command_follows_a_hand_over_or_the_end(
        steps in prop::collection::vec(step(), 0..400)
    ) {
        let (_, t, _) = fly(&steps, true);
        prop_assert_eq!(t.after_hand_over, 0, "{:?}", t);
        prop_assert_eq!(t.after_end, 0, "{:?}", t);
    }

    /// However the flight went, an operator stop (with the autopilot alive and armed
    /// throughout) ends it within `shutdown_disarm_wait_s`: disarmed, with the pilot, or
    /// left to the autopilot's failsafes — never a run that hangs on.
    #[test]
    fn every_stopped_run_ends_disarmed_or_handed_over(
        steps in prop::collection::vec(step(), 0..300)
    ) {
        let (s, t, _) = fly(&steps, true);
        let ending = s.ending().cloned();
        prop_assert!(ending.is_some(), "{:?}", s);
        match ending {
            Some(Ending::Disarmed) | Some(Ending::NotArmed) => {
                prop_assert_eq!(t.armed_at_end, Some(false));
            }
            Some(Ending::Pilot) => prop_assert!(s.handed_over()),
            Some(Ending::LeftToAutopilot(_)) | None => {}
        }
        prop_assert_eq!(s.phase() == Phase::Done, !s.handed_over());
    }
}

//! The flight supervisor: who has the vehicle, in which phase, and which MAVLink exchange the
//! shell must start — one pure state machine (DESIGN.md principles 1–3).
//!
//! It reads no clock and touches no device. The shell (`runtime::run`) hands it stamped
//! [`Input`]s — once per control tick what the autopilot, the estimate, the operator, the
//! guards and the mission report ([`Input::Tick`]); the control tick's own LAND
//! ([`Input::ControlLand`]); the command thread's answers ([`Input::Outcome`]) — and carries
//! out the [`Command`]s it returns. The mission ([`super::mission`]) says *what* to fly (the
//! reference, the arm's goals); the guards ([`super::guards`]) decide per tick whether a
//! setpoint may go out; the supervisor decides *whether the flight goes on* and how it ends.
//!
//! | state | input | next | command / effect |
//! |---|---|---|---|
//! | Preflight | mission ready (the first estimate: the take-off point) | Engage | — |
//! | Preflight | mission invalid at the take-off point | Done (not armed) | — |
//! | Preflight | operator stop | Done (not armed) | — |
//! | Engage | [`ENGAGE_STREAM_S`] of hold setpoints streamed | Engage | `EngageAndArm`, once per flight |
//! | Engage | armed in the companion's mode | Flying | — |
//! | Engage | not engaged [`ENGAGE_TIMEOUT_S`] after asking | Landing if armed, else Done | failsafe `engage_refused` |
//! | Engage, Flying | operator stop, or a guard latched LAND | Landing if armed, else Done | — |
//! | Flying | mission complete | Landing | — |
//! | Flying | the pilot left the companion's mode (the tick's pilot rule) | Handed over | failsafe `pilot_takeover`; no command from now on |
//! | Handed over | disarmed, or an operator stop | Done (pilot) | — |
//! | Landing (entry), any state | the control tick commands LAND | — | `Land`, once |
//! | Landing | LAND refused, fewer than [`LAND_ATTEMPTS`] | Landing | `Land` again |
//! | Landing | LAND refused [`LAND_ATTEMPTS`] times (and the autopilot is not landing on its own) | Landing, companion descent | failsafe `land_refused`: the companion flies the descent |
//! | Landing | down ([`DOWN_M`]) for [`DOWN_FOR_S`] (companion descent) or [`AUTOPILOT_LAND_WAIT_S`] (the autopilot's LAND, which disarms by itself) | Landing | `Disarm`, again every [`DISARM_RETRY_S`] while armed, at most [`DISARM_ASKS_MAX`] |
//! | Landing | blind companion descent, down by now at the descent rate + [`BLIND_TOUCHDOWN_MARGIN_S`] | Landing | `Disarm` (as above) |
//! | Landing | disarmed (heartbeat, or the disarm ACKed) | Done (disarmed) | — |
//! | Landing after a stop | still armed `guards.shutdown_disarm_wait_s` after it, or the autopilot silent | Done (left to the autopilot) | — |
//! //!
//! Besides, on every tick, the supervisor is the one place that answers "is the autopilot in
//! Osprey's mode" (OFFBOARD / GUIDED_NOGPS, or the LAND Osprey asked for) and "when was it
//! last heard" (the two-clock heartbeat rule, [`Supervisor::heartbeat_at`]).
//!
//! Its invariants are property-tested over random input sequences (`tests.rs`): it never
//! asks to arm twice; LAND is asked at most [`LAND_ATTEMPTS`] times and a disarm at most
//! [`DISARM_ASKS_MAX`]; no command follows a hand-over or the end; and a flight the operator
//! stops always ends — disarmed, with the pilot, or left to the autopilot's failsafes.

#[cfg(test)]
mod tests;

use nalgebra::Vector3;

use crate::config::Config;
use crate::io::mavlink::FlightMode;
use crate::log::Level;
use crate::time::Stamp;

/// Where the flight is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// Waiting for the first vehicle estimate (the take-off point).
    Preflight,
    /// Streaming the hold setpoint; the shell switches the mode and arms.
    Engage,
    Flying,
    Landing,
    Done,
}

/// A MAVLink exchange the shell's command thread carries out (each waits for its ACK).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Command {
    /// Switch to the companion's mode (OFFBOARD / GUIDED_NOGPS), then arm.
    EngageAndArm,
    /// Switch to the autopilot's LAND.
    Land,
    Disarm,
}

/// How a flight the operator stopped ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum StopOutcome {
    /// Landed and disarmed within `guards.shutdown_disarm_wait_s`.
    Disarmed,
    /// Left to the autopilot's own failsafes: still armed when the wait ran out, or the
    /// autopilot went silent. The text says which, for the operator.
    Abandoned(String),
}

/// How the run ended (the shell stops once there is one).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum Ending {
    /// Never armed (a mission that could not start, an operator stop or a refused engage
    /// on the ground).
    NotArmed,
    /// Landed and disarmed.
    Disarmed,
    /// The pilot took the vehicle and has disarmed it.
    Pilot,
    /// Left to the autopilot's own failsafes (after an operator stop), for the reason given.
    LeftToAutopilot(String),
}

/// The autopilot as its link sees it this tick.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct AutopilotView {
    /// HEARTBEATs the link has received so far.
    pub heartbeats: u64,
    /// Wall-clock age of the newest, s (the link's receipt instant).
    pub heartbeat_wall_age_s: Option<f64>,
    pub armed: bool,
    /// The mode, once heard.
    pub mode: Option<FlightMode>,
}

/// How far the mission is.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Progress {
    /// No take-off point yet (no estimate).
    NotReady,
    /// The trajectory cannot be built from the take-off point.
    Invalid,
    /// The trajectory is built from this take-off point.
    Ready { start_w_m: Vector3<f64> },
    /// The trajectory has been flown to its end.
    Complete,
}

/// What one control tick reports to the supervisor.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TickReport {
    pub autopilot: AutopilotView,
    /// The vehicle's estimated position, and its age (now − its newest mocap sample), s.
    pub pos_w_m: Option<Vector3<f64>>,
    pub pos_age_s: f64,
    /// The operator asked to stop (Ctrl-C / SIGTERM): land now.
    pub stop_requested: bool,
    /// A guard has latched LAND (`Companion::landing`).
    pub guard_landing: bool,
    /// The tick's pilot rule has seen the autopilot leave the companion's mode while engaged.
    pub pilot_took_over: bool,
    pub mission: Progress,
}

/// A stamped input.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Input {
    /// Once per control tick, before the control law runs.
    Tick(TickReport),
    /// The control tick commanded LAND (a guard latched it, or the supervisor asked).
    ControlLand,
    /// The command thread's answer: ACKed ACCEPTED (`ok`), or denied / unanswered.
    Outcome { command: Command, ok: bool },
}

/// What the supervisor asks of the shell after one input.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Orders {
    pub commands: Vec<Command>,
    /// (level, source, text) for the flight log.
    pub events: Vec<(Level, &'static str, String)>,
    /// Failsafes that fired (names as in `RunReport::failsafes`).
    pub failsafes: Vec<&'static str>,
}

impl Orders {
    fn event(&mut self, level: Level, source: &'static str, text: impl Into<String>) {
        self.events.push((level, source, text.into()));
    }
}

/// Setpoints stream this long (the hold at the take-off point) before the supervisor asks to
/// engage: PX4 accepts OFFBOARD only with a stream already running.
pub const ENGAGE_STREAM_S: f64 = 0.5;

/// Longest wait for the autopilot to be armed in the companion's mode after asking. The
/// exchange (mode, then arm, each with ACK retries) takes well under a second; an autopilot
/// that refuses the mode or the arming (a failing pre-flight check, a denied mode) would
/// otherwise leave the vehicle streaming a hold on the ground for ever. After this the
/// flight aborts: disarmed it ends, armed it lands and disarms.
pub const ENGAGE_TIMEOUT_S: f64 = 5.0;

/// LAND requests (the first and its retries, each with the link's own ACK retries) the
/// autopilot may deny or leave unanswered before the companion flies the descent itself.
pub const LAND_ATTEMPTS: u32 = 2;

/// Height above the take-off point under which a landing vehicle counts as down, m.
pub const DOWN_M: f64 = 0.08;
/// …for this long before the companion asks to disarm, when it flies the descent itself, s.
pub const DOWN_FOR_S: f64 = 1.0;
/// …and for this long when the autopilot flies its own LAND, s. Both firmwares disarm by
/// themselves there (ArduPilot's LAND on its land detector, PX4 `COM_DISARM_LAND` = 2 s
/// after its detector, which in PX4 SITL said landed 1.4 s after the touchdown), and both
/// refuse a disarm until their detector says landed: asking earlier only earns a refusal.
/// The ask remains for an autopilot whose auto-disarm is off.
pub const AUTOPILOT_LAND_WAIT_S: f64 = 4.0;
/// A disarm the autopilot refused is asked again this often, s…
pub const DISARM_RETRY_S: f64 = 1.0;
/// …at most this many times in all (the autopilot's own auto-disarm covers the rest: PX4
/// `COM_DISARM_LAND`, ArduPilot's LAND).
pub const DISARM_ASKS_MAX: u32 = 5;
/// A blind companion-driven descent disarms this long after the last fresh height says the
/// vehicle reached the ground at the descent rate, s: at 0.3 m/s, 0.6 m of margin for a
/// descent slower than commanded (the open-loop level descent has no height feedback).
pub const BLIND_TOUCHDOWN_MARGIN_S: f64 = 2.0;
/// A position older than this is not used to see the ground, s (`guards.mocap_stale_ms`).
const FRESH_S: f64 = 0.1;

/// The supervisor's state between inputs.
#[derive(Debug, Clone)]
pub struct Supervisor {
    phase: Phase,
    start_w_m: Vector3<f64>,
    // The autopilot as last seen.
    heartbeats_seen: u64,
    heartbeat_last: Option<Stamp>,
    heartbeat_at: Option<Stamp>,
    armed: bool,
    mode: Option<FlightMode>,
    ever_armed: bool,
    // Engage.
    engage_from: Option<Stamp>,
    engage_asked_at: Option<Stamp>,
    engage_failed: bool,
    // Land.
    landing: bool,
    land_sent: bool,
    land_refusals: u32,
    companion_descent: bool,
    // Disarm.
    disarm_accepted: bool,
    disarm_asked_at: Option<Stamp>,
    disarm_asks: u32,
    down_since: Option<Stamp>,
    /// The last fresh height, and when: a blind companion descent disarms once the vehicle
    /// must be down.
    descent_seen: Option<(Stamp, f64)>,
    // Operator and pilot.
    stop_at: Option<Stamp>,
    stop_outcome: Option<StopOutcome>,
    handed_over: bool,
    ending: Option<Ending>,
    // Thresholds.
    descent_m_s: f64,
    shutdown_wait_s: f64,
    heartbeat_timeout_s: f64,
}

impl Supervisor {
    pub fn new(cfg: &Config) -> Self {
        Self {
            phase: Phase::Preflight,
            start_w_m: Vector3::zeros(),
            heartbeats_seen: 0,
            heartbeat_last: None,
            heartbeat_at: None,
            armed: false,
            mode: None,
            ever_armed: false,
            engage_from: None,
            engage_asked_at: None,
            engage_failed: false,
            landing: false,
            land_sent: false,
            land_refusals: 0,
            companion_descent: false,
            disarm_accepted: false,
            disarm_asked_at: None,
            disarm_asks: 0,
            down_since: None,
            descent_seen: None,
            stop_at: None,
            stop_outcome: None,
            handed_over: false,
            ending: None,
            descent_m_s: cfg.guards.stale_descent_m_s.max(0.05),
            shutdown_wait_s: cfg.guards.shutdown_disarm_wait_s.max(0.0),
            heartbeat_timeout_s: cfg.guards.heartbeat_timeout_ms * 1e-3,
        }
    }

    pub fn phase(&self) -> Phase {
        self.phase
    }

    /// Osprey has the vehicle: armed in its mode and flying the mission (the tick's pilot
    /// rule applies from now on).
    pub fn engaged(&self) -> bool {
        self.phase == Phase::Flying
    }

    /// The companion must land (the tick latches LAND).
    pub fn landing(&self) -> bool {
        self.landing
    }

    /// LAND was refused: the companion flies the descent itself.
    pub fn companion_descent(&self) -> bool {
        self.companion_descent
    }

    /// The pilot has the vehicle: no command of any kind from now on.
    pub fn handed_over(&self) -> bool {
        self.handed_over
    }

    /// The run is over; the shell stops.
    pub fn ending(&self) -> Option<&Ending> {
        self.ending.as_ref()
    }

    /// Armed as far as the companion knows: the heartbeat says so and no disarm was ACKed.
    pub fn armed(&self) -> bool {
        self.armed
    }

    /// The autopilot is in the mode Osprey flies it in, or in the LAND Osprey asked for.
    pub fn in_companion_mode(&self) -> bool {
        self.mode == Some(FlightMode::External)
            || (self.mode == Some(FlightMode::Land) && (self.land_sent || self.landing))
    }

    /// When the autopilot was last heard, on the run's clock. Heartbeats are timed on the
    /// run's clock (a new one seen = heard now) and on the wall clock (the link's receipt
    /// instant), and the fresher counts. On the vehicle the two are one clock. On a simulated
    /// clock running faster than the wall (lockstep), the link's receive thread may be
    /// descheduled for a few simulated seconds: the wall age stays small. Running slower,
    /// heartbeats (1 Hz simulated) come less than 1 Hz wall: the simulated age stays small. A
    /// real loss grows both.
    pub fn heartbeat_at(&self) -> Option<Stamp> {
        self.heartbeat_at
    }

    /// No heartbeat for `guards.heartbeat_timeout_ms`.
    pub fn autopilot_silent(&self, now: Stamp) -> bool {
        self.heartbeat_at
            .is_none_or(|h| now.secs_since(h) > self.heartbeat_timeout_s)
    }

    /// The autopilot did not engage within [`ENGAGE_TIMEOUT_S`]: the flight was aborted.
    pub fn engage_failed(&self) -> bool {
        self.engage_failed
    }

    /// LAND was sent (by the supervisor or on a guard's LAND).
    pub fn land_commanded(&self) -> bool {
        self.land_sent
    }

    /// After an operator stop, once the flight is done: how it ended.
    pub fn stop_outcome(&self) -> Option<&StopOutcome> {
        self.stop_outcome.as_ref()
    }

    /// Take one input at `now`.
    pub fn handle(&mut self, now: Stamp, input: &Input) -> Orders {
        let mut o = Orders::default();
        match input {
            Input::Tick(r) => self.tick(now, r, &mut o),
            Input::ControlLand => self.send_land(&mut o),
            Input::Outcome { command, ok } => self.outcome(now, *command, *ok, &mut o),
        }
        // Nothing is commanded once the pilot has the vehicle or the run is over.
        if self.handed_over || self.ending.is_some() {
            o.commands.clear();
        }
        o
    }

    fn tick(&mut self, now: Stamp, r: &TickReport, o: &mut Orders) {
        self.see_autopilot(now, &r.autopilot);
        if self.ending.is_some() {
            return;
        }
        if self.handed_over || (r.pilot_took_over && self.phase == Phase::Flying) {
            // (The tick's pilot rule has logged the mode it saw.)
            if !self.handed_over {
                self.handed_over = true;
                o.failsafes.push("pilot_takeover");
            }
            // The companion logs on while the pilot flies; the run ends when the pilot
            // disarms, or at once on an operator stop (the pilot has the vehicle).
            if !r.autopilot.armed || r.stop_requested {
                self.ending = Some(Ending::Pilot);
            }
            return;
        }
        if let Some(p) = r.pos_w_m.filter(|_| r.pos_age_s <= FRESH_S) {
            self.descent_seen = Some((now, p.z));
        }
        self.operator_and_guards(now, r, o);
        self.advance(now, r, o);
        if self.phase == Phase::Landing {
            self.land(now, r, o);
        }
        if self.phase == Phase::Done && self.ending.is_none() {
            self.ending = Some(
                if let Some(StopOutcome::Abandoned(why)) = &self.stop_outcome {
                    Ending::LeftToAutopilot(why.clone())
                } else if self.ever_armed && !self.armed {
                    Ending::Disarmed
                } else if self.armed {
                    Ending::LeftToAutopilot("armed when the flight was aborted".into())
                } else {
                    Ending::NotArmed
                },
            );
        }
    }

    fn see_autopilot(&mut self, now: Stamp, a: &AutopilotView) {
        if a.heartbeats != self.heartbeats_seen {
            self.heartbeats_seen = a.heartbeats;
            self.heartbeat_last = Some(now);
        }
        let wall = a
            .heartbeat_wall_age_s
            .map(|age| Stamp::from_secs_f64((now.as_secs_f64() - age).max(0.0)));
        self.heartbeat_at = self.heartbeat_last.max(wall);
        // The autopilot ACKed the disarm: disarmed, even if no heartbeat says so.
        self.armed = a.armed && !self.disarm_accepted;
        self.ever_armed |= self.armed;
        self.mode = a.mode;
    }

    /// An operator stop or a guard's LAND ends the mission; a stop is bounded.
    fn operator_and_guards(&mut self, now: Stamp, r: &TickReport, o: &mut Orders) {
        if (r.stop_requested || r.guard_landing)
            && matches!(self.phase, Phase::Engage | Phase::Flying)
        {
            let why = if r.stop_requested {
                "operator stop: landing"
            } else {
                "guard latched LAND"
            };
            o.event(Level::Warning, "mission", why);
            self.phase = if self.armed {
                Phase::Landing
            } else {
                Phase::Done
            };
        }
        if r.stop_requested && self.phase == Phase::Preflight {
            self.phase = Phase::Done;
        }
        if r.stop_requested && self.stop_at.is_none() {
            self.stop_at = Some(now);
        }
        // An operator stop is bounded: land, wait for the disarm so long, then hand the
        // vehicle to the autopilot's failsafes rather than hang on (its LAND may never
        // complete on a corrupted estimate, and a silent autopilot will never say).
        // (LAND is always asked first: a link that lost its heartbeats may still carry it.)
        if let (Some(at), Phase::Landing, true) = (self.stop_at, self.phase, self.land_sent) {
            let waited = now.secs_since(at);
            let why = if self.autopilot_silent(now) {
                Some(format!(
                    "the autopilot is silent ({waited:.1} s after the stop): left to its \
                     own failsafes"
                ))
            } else if waited >= self.shutdown_wait_s && self.armed {
                Some(format!(
                    "still armed {waited:.1} s after the stop \
                     (guards.shutdown_disarm_wait_s = {} s): left to the autopilot's own \
                     failsafes",
                    self.shutdown_wait_s
                ))
            } else {
                None
            };
            if let Some(why) = why {
                o.event(Level::Error, "mission", format!("operator stop: {why}"));
                self.stop_outcome = Some(StopOutcome::Abandoned(why));
                self.phase = Phase::Done;
            }
        }
    }

    /// Preflight → Engage → Flying → Landing.
    fn advance(&mut self, now: Stamp, r: &TickReport, o: &mut Orders) {
        match self.phase {
            Phase::Preflight => match r.mission {
                Progress::Ready { start_w_m: p } => {
                    self.start_w_m = p;
                    self.phase = Phase::Engage;
                    // The hold streams from now on.
                    self.engage_from = Some(now);
                    o.event(
                        Level::Info,
                        "mission",
                        format!(
                            "take-off point ({:.2}, {:.2}, {:.2}); engaging",
                            p.x, p.y, p.z
                        ),
                    );
                }
                // (The mission logs why.)
                Progress::Invalid => self.phase = Phase::Done,
                Progress::NotReady | Progress::Complete => {}
            },
            Phase::Engage => {
                let streamed_s = self.engage_from.map_or(0.0, |f| now.secs_since(f));
                let engaged = self.mode == Some(FlightMode::External);
                if engaged && self.armed {
                    self.phase = Phase::Flying;
                    o.event(
                        Level::Info,
                        "mission",
                        "armed in the companion's mode: take-off",
                    );
                } else if self.engage_asked_at.is_none() && streamed_s >= ENGAGE_STREAM_S {
                    self.engage_asked_at = Some(now);
                    o.commands.push(Command::EngageAndArm);
                } else if let Some(asked) = self.engage_asked_at
                    && now.secs_since(asked) >= ENGAGE_TIMEOUT_S
                {
                    self.engage_failed = true;
                    o.failsafes.push("engage_refused");
                    o.event(
                        Level::Error,
                        "mission",
                        format!(
                            "the autopilot did not engage (mode {}, armed {}) within \
                             {ENGAGE_TIMEOUT_S} s: mission aborted",
                            if engaged { "ours" } else { "not ours" },
                            self.armed
                        ),
                    );
                    self.phase = if self.armed {
                        Phase::Landing
                    } else {
                        Phase::Done
                    };
                }
            }
            Phase::Flying => {
                if r.mission == Progress::Complete {
                    self.phase = Phase::Landing;
                    o.event(Level::Info, "mission", "mission complete: landing");
                }
            }
            Phase::Landing | Phase::Done => {}
        }
    }

    fn send_land(&mut self, o: &mut Orders) {
        self.landing = true;
        if !self.land_sent {
            self.land_sent = true;
            o.commands.push(Command::Land);
        }
    }

    /// Landing: LAND once, then watch for the ground and the disarm.
    fn land(&mut self, now: Stamp, r: &TickReport, o: &mut Orders) {
        self.send_land(o);
        let fresh = r.pos_w_m.filter(|_| r.pos_age_s <= FRESH_S);
        if let (None, true, Some((seen, z))) = (fresh, self.companion_descent, self.descent_seen) {
            // Flying the descent blind: no height to see the ground by. Down by now at the
            // descent rate, with a margin: disarm.
            let due = (z - self.start_w_m.z).max(0.0) / self.descent_m_s + BLIND_TOUCHDOWN_MARGIN_S;
            if now.secs_since(seen) >= due && self.may_ask_disarm(now) {
                if self.disarm_asks == 0 {
                    o.event(
                        Level::Warning,
                        "mission",
                        format!(
                            "blind descent: {:.2} m at {:.2} m/s was down \
                             {BLIND_TOUCHDOWN_MARGIN_S} s ago: disarming",
                            z - self.start_w_m.z,
                            self.descent_m_s
                        ),
                    );
                }
                self.ask_disarm(now, o);
            }
        } else if let Some(p) = fresh.or(r.pos_w_m.filter(|_| !self.companion_descent)) {
            if p.z - self.start_w_m.z < DOWN_M {
                let since = *self.down_since.get_or_insert(now);
                let wait = if self.companion_descent {
                    DOWN_FOR_S
                } else {
                    AUTOPILOT_LAND_WAIT_S
                };
                if now.secs_since(since) >= wait && self.may_ask_disarm(now) {
                    self.ask_disarm(now, o);
                }
            } else {
                self.down_since = None;
            }
        }
        // Disarmed after our LAND — by our request, or by the autopilot's land detector
        // (which also covers a landing without mocap, when our height is not known).
        if self.ever_armed && !self.armed {
            self.phase = Phase::Done;
            o.event(Level::Info, "mission", "disarmed: mission done");
            if self.stop_at.is_some() {
                self.stop_outcome = Some(StopOutcome::Disarmed);
            }
        }
    }

    /// A disarm may be asked: never asked yet, or the last ask was refused (still armed
    /// [`DISARM_RETRY_S`] later) and fewer than [`DISARM_ASKS_MAX`] were made.
    fn may_ask_disarm(&self, now: Stamp) -> bool {
        self.armed
            && self.disarm_asks < DISARM_ASKS_MAX
            && self
                .disarm_asked_at
                .is_none_or(|at| now.secs_since(at) >= DISARM_RETRY_S)
    }

    fn ask_disarm(&mut self, now: Stamp, o: &mut Orders) {
        self.disarm_asked_at = Some(now);
        self.disarm_asks += 1;
        o.commands.push(Command::Disarm);
    }

    fn outcome(&mut self, _now: Stamp, command: Command, ok: bool, o: &mut Orders) {
        match (command, ok) {
            (Command::Disarm, true) => {
                self.disarm_accepted = true;
                self.armed = false;
            }
            // LAND denied or unanswered: ask again, then land without the autopilot's help
            // rather than go quiet (silence would leave the vehicle to the autopilot's
            // setpoint-loss failsafe, whatever that is configured to do) — unless the
            // heartbeat already shows the autopilot landing: its own failsafe may have got
            // there first while our request went unanswered.
            (Command::Land, false)
                if !self.companion_descent && self.mode != Some(FlightMode::Land) =>
            {
                self.land_refusals += 1;
                if self.land_refusals < LAND_ATTEMPTS {
                    o.event(
                        Level::Warning,
                        "guard.land",
                        format!(
                            "LAND refused ({} of {LAND_ATTEMPTS}): retrying",
                            self.land_refusals
                        ),
                    );
                    o.commands.push(Command::Land);
                } else {
                    self.landing = true;
                    self.companion_descent = true;
                    o.failsafes.push("land_refused");
                    o.event(
                        Level::Error,
                        "guard.land",
                        format!(
                            "LAND refused {} times: the companion flies the descent (level, \
                             ≤ {:.2} m/s) and disarms on the ground",
                            self.land_refusals, self.descent_m_s
                        ),
                    );
                }
            }
            _ => {}
        }
    }
}

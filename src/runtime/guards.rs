//! Guards: failsafe detectors kept apart from the controllers (DESIGN.md principle 6, the
//! Agilicious `Guard` pattern). Each guard is a small pure state machine: it is fed samples
//! with their stamps (`now` is always passed in, never read), and returns a typed action and
//! at most one [`GuardEvent`] per update — on a transition, never every tick.
//!
//! | guard | fires when | action |
//! |---|---|---|
//! | [`mocap::MocapGuard`] | vehicle mocap older than `mocap_stale_ms` / `mocap_lost_ms` | level + descend, then LAND |
//! | [`heartbeat::HeartbeatGuard`] | no autopilot HEARTBEAT for `heartbeat_timeout_ms` | LAND (sent once the link is back) |
//! | [`link_quiet::LinkQuietGuard`] | nothing from the autopilot, in Osprey's mode, for `link_quiet_ms` (at most PX4's `COM_OF_LOSS_T`): it has failsafed by itself | LAND (sent once the link is back; no resume) |
//! | [`geofence::GeofenceGuard`] | position outside the box (or not finite) | LAND |
//! | [`tilt::TiltGuard`] | measured tilt > `tilt_max_rad` for `tilt_time_ms` | LAND |
//! | [`tilt::SetpointTiltLimit`] | setpoint tilt > `setpoint_tilt_max_rad` | clamp (event on start/stop) |
//! | [`thrust::ThrustLimit`] | thrust outside `[thrust_min_norm, thrust_max_norm]`; pinned at max for `thrust_saturated_ms` | clamp; warning |
//! | [`finite::FiniteOutputGuard`] | non-finite controller output | substitute level + hover, descend; LAND after `nonfinite_land_ms` |
//! | [`servo::ServoGuard`] | no good servo read for `servo_timeout_ms`; hardware error or overheat | hold the arm; stow it |
//! | [`policy::PolicyGuard`] | policy error or non-finite action | shield this tick; latched after `policy_failures_to_latch` in a row |
//! | [`mass::MassPinnedGuard`] | m̂ within `mass_pinned_tol_kg` of a projection bound for `mass_pinned_s` | warning |
//! | [`stall::LoopStallGuard`] | two ticks more than `loop_stall_ms` apart (the loop itself stalled) | warning; LAND after `loop_stalls_to_land` within 10 s |
//!
//! A LAND, once decided, is latched: the guard that chose it may report recovery (mocap back,
//! link back), but the vehicle keeps landing. Softer actions end when their cause does.
//! [`Guards`] runs them all for one tick and combines the actions (the most severe wins).

pub mod finite;
pub mod geofence;
pub mod heartbeat;
pub mod link_quiet;
pub mod mass;
pub mod mocap;
pub mod policy;
pub mod servo;
pub mod stall;
pub mod thrust;
pub mod tilt;

use std::borrow::Cow;

use nalgebra::{UnitQuaternion, Vector3};

use crate::config::Config;
use crate::log::{Event, Level};
use crate::time::Stamp;

/// Which guard spoke.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum GuardId {
    Mocap,
    Heartbeat,
    Geofence,
    Tilt,
    SetpointTilt,
    Thrust,
    NonFinite,
    Servo,
    Policy,
    MassPinned,
    LoopStall,
    LinkQuiet,
}

impl GuardId {
    /// The event source name in the flight log.
    pub fn name(self) -> &'static str {
        match self {
            GuardId::Mocap => "guard.mocap",
            GuardId::Heartbeat => "guard.heartbeat",
            GuardId::Geofence => "guard.geofence",
            GuardId::Tilt => "guard.tilt",
            GuardId::SetpointTilt => "guard.setpoint_tilt",
            GuardId::Thrust => "guard.thrust",
            GuardId::NonFinite => "guard.nonfinite",
            GuardId::Servo => "guard.servo",
            GuardId::Policy => "guard.policy",
            GuardId::MassPinned => "guard.mass_pinned",
            GuardId::LoopStall => "guard.loop_stall",
            GuardId::LinkQuiet => "guard.link_quiet",
        }
    }
}

/// What the vehicle should do, least to most severe (`max` combines guards).
#[derive(Debug, Clone, Copy, PartialEq, PartialOrd)]
pub enum FlightAction {
    Continue,
    /// Level attitude (current yaw) and descend at this rate: flying without fresh mocap.
    LevelDescend {
        descent_m_s: f64,
    },
    /// Command LAND through MAVLink and stop commanding attitude. Latched.
    Land,
}

impl FlightAction {
    fn rank(self) -> u8 {
        match self {
            FlightAction::Continue => 0,
            FlightAction::LevelDescend { .. } => 1,
            FlightAction::Land => 2,
        }
    }

    /// What a guard whose only action is a latched LAND asks for.
    pub fn land_if(latched: bool) -> FlightAction {
        if latched {
            FlightAction::Land
        } else {
            FlightAction::Continue
        }
    }

    /// The more severe of two actions.
    pub fn max(self, other: FlightAction) -> FlightAction {
        if other.rank() > self.rank() {
            other
        } else {
            self
        }
    }
}

/// What the arm should do, least to most severe.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum ArmAction {
    Continue,
    /// Stop sending new goals; keep the servos where they are.
    Hold,
    /// Move to the stow pose (slowly) and stay there. Latched.
    Stow,
}

/// Who drives the arm this tick.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum PolicyAction {
    UsePolicy,
    /// Use the shield's fallback action instead of the policy's.
    Shield,
}

/// What kind of transition an event reports.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum EventKind {
    /// The guard started acting.
    Triggered,
    /// It moved to a harder action (stale → lost).
    Escalated,
    /// Its cause is gone (a latched LAND stays).
    Recovered,
    /// Something to know, no action.
    Warning,
}

/// One guard transition.
#[derive(Debug, Clone, PartialEq)]
pub struct GuardEvent {
    pub stamp: Stamp,
    pub guard: GuardId,
    pub kind: EventKind,
    pub message: Cow<'static, str>,
}

impl GuardEvent {
    pub(crate) fn new(
        stamp: Stamp,
        guard: GuardId,
        kind: EventKind,
        message: impl Into<Cow<'static, str>>,
    ) -> Self {
        Self {
            stamp,
            guard,
            kind,
            message: message.into(),
        }
    }

    /// As a flight-log event.
    pub fn to_log_event(&self) -> Event {
        let level = match self.kind {
            EventKind::Triggered | EventKind::Escalated => Level::Error,
            EventKind::Warning => Level::Warning,
            EventKind::Recovered => Level::Info,
        };
        Event {
            stamp: self.stamp,
            level,
            source: self.guard.name(),
            message: self.message.clone(),
        }
    }
}

/// A guard's answer to one update.
#[derive(Debug, Clone, PartialEq)]
pub struct Verdict<A> {
    pub action: A,
    pub event: Option<GuardEvent>,
}

impl<A> Verdict<A> {
    pub(crate) fn quiet(action: A) -> Self {
        Self {
            action,
            event: None,
        }
    }
}

/// A duration threshold in whole nanoseconds, so "older than 100 ms" is decided on the
/// integer stamps exactly, with no floating-point edge at the boundary.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub ns: u64,
}

impl Window {
    pub fn from_ms(ms: f64) -> Self {
        Self::from_secs(ms * 1e-3)
    }

    pub fn from_secs(s: f64) -> Self {
        Self {
            ns: (s.max(0.0) * 1e9).round() as u64,
        }
    }

    /// More than the window has passed from `since` to `now` (a `since` in the future counts
    /// as no time).
    pub fn exceeded(self, since: Stamp, now: Stamp) -> bool {
        now.ns.saturating_sub(since.ns) > self.ns
    }

    /// At least the window has passed.
    pub fn reached(self, since: Stamp, now: Stamp) -> bool {
        now.ns.saturating_sub(since.ns) >= self.ns
    }
}

/// The samples one tick gives the guards.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GuardInputs {
    /// Time of validity of the newest good vehicle mocap sample.
    pub mocap_last: Option<Stamp>,
    /// Receipt time of the newest autopilot HEARTBEAT.
    pub heartbeat_last: Option<Stamp>,
    /// A hole in the autopilot's attitude stream heard of this tick, s of its clock.
    pub stream_hole_s: Option<f64>,
    /// The autopilot was, when last heard, in Osprey's mode.
    pub in_companion_mode: bool,
    pub pos_w_m: Vector3<f64>,
    /// Measured attitude, body FLU → world.
    pub att_w_flu: UnitQuaternion<f64>,
    /// m̂, kg.
    pub mass_est_kg: f64,
    /// Normalised thrust that holds a hover at m̂ (the substitute for a non-finite output).
    pub hover_thrust_norm: f64,
    /// This tick's servo read, if the arm is in use.
    pub servo: Option<servo::ServoSample>,
    /// This tick's policy outcome, if the policy ran.
    pub policy: Option<policy::PolicyOutcome>,
}

/// The controller output the guards may rewrite before it is sent.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SetpointCandidate {
    /// Body FLU → world; may hold NaN if the controller misbehaved.
    pub att_w_flu: UnitQuaternion<f64>,
    pub thrust_norm: f64,
}

/// The combined decision for one tick.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Decision {
    pub flight: FlightAction,
    pub arm: ArmAction,
    pub policy: PolicyAction,
}

/// All guards, run together.
#[derive(Debug, Clone)]
pub struct Guards {
    pub mocap: mocap::MocapGuard,
    pub heartbeat: heartbeat::HeartbeatGuard,
    pub link_quiet: link_quiet::LinkQuietGuard,
    pub geofence: geofence::GeofenceGuard,
    pub tilt: tilt::TiltGuard,
    pub setpoint_tilt: tilt::SetpointTiltLimit,
    pub thrust: thrust::ThrustLimit,
    pub finite: finite::FiniteOutputGuard,
    pub servo: servo::ServoGuard,
    pub policy: policy::PolicyGuard,
    pub mass: mass::MassPinnedGuard,
    pub stall: stall::LoopStallGuard,
}

impl Guards {
    /// Guards with the thresholds of `cfg.guards` (and the mass bounds of `cfg.position`,
    /// the servo limits of `cfg.arm`), armed at `start`: a source that never reports is
    /// timed from there.
    pub fn new(cfg: &Config, start: Stamp) -> Self {
        let g = &cfg.guards;
        Self {
            mocap: mocap::MocapGuard::new(g, start),
            heartbeat: heartbeat::HeartbeatGuard::new(g, start),
            link_quiet: link_quiet::LinkQuietGuard::new(g),
            geofence: geofence::GeofenceGuard::new(g),
            tilt: tilt::TiltGuard::new(g),
            setpoint_tilt: tilt::SetpointTiltLimit::new(g),
            thrust: thrust::ThrustLimit::new(g),
            finite: finite::FiniteOutputGuard::new(g),
            servo: servo::ServoGuard::new(g, &cfg.arm, start),
            policy: policy::PolicyGuard::new(g),
            mass: mass::MassPinnedGuard::new(g, &cfg.position),
            stall: stall::LoopStallGuard::new(g),
        }
    }

    /// Run every guard for one tick: rewrite `sp` where a limit or the non-finite guard says
    /// so, push the transitions into `events` (kept by the caller to avoid an allocation per
    /// tick), and return the combined decision.
    pub fn step(
        &mut self,
        now: Stamp,
        input: &GuardInputs,
        sp: &mut SetpointCandidate,
        events: &mut Vec<GuardEvent>,
    ) -> Decision {
        let mut flight = FlightAction::Continue;
        let mut take = |v: Verdict<FlightAction>, events: &mut Vec<GuardEvent>| {
            flight = flight.max(v.action);
            events.extend(v.event);
        };
        take(self.stall.update(now), events);
        take(self.mocap.update(now, input.mocap_last), events);
        take(self.heartbeat.update(now, input.heartbeat_last), events);
        take(
            self.link_quiet
                .update(now, input.stream_hole_s, input.in_companion_mode),
            events,
        );
        take(self.geofence.update(now, &input.pos_w_m), events);
        take(self.tilt.update(now, &input.att_w_flu), events);
        let fin = self
            .finite
            .update(now, sp, &input.att_w_flu, input.hover_thrust_norm);
        take(fin, events);
        // Limits apply to what will be sent, after any substitution.
        let v = self.setpoint_tilt.apply(now, sp);
        events.extend(v.event);
        let v = self.thrust.apply(now, sp);
        events.extend(v.event);
        events.extend(self.mass.update(now, input.mass_est_kg).event);

        let mut arm = ArmAction::Continue;
        if let Some(s) = &input.servo {
            let v = self.servo.update(now, s);
            arm = v.action;
            events.extend(v.event);
        } else {
            arm = arm.max(self.servo.action());
        }
        let mut policy = PolicyAction::UsePolicy;
        if let Some(p) = &input.policy {
            let v = self.policy.update(now, p);
            policy = v.action;
            events.extend(v.event);
        } else if self.policy.latched() {
            policy = PolicyAction::Shield;
        }
        Decision {
            flight,
            arm,
            policy,
        }
    }
}

#[cfg(test)]
pub(crate) mod test_util {
    use crate::time::Stamp;

    pub fn t(s: f64) -> Stamp {
        Stamp::from_secs_f64(s)
    }
}

#[cfg(test)]
mod tests {
    use super::test_util::t;
    use super::*;

    fn nominal(now: f64) -> GuardInputs {
        GuardInputs {
            mocap_last: Some(t(now - 0.008)),
            heartbeat_last: Some(t(now - 0.3)),
            stream_hole_s: None,
            in_companion_mode: true,
            pos_w_m: Vector3::new(0.0, 0.0, 1.0),
            att_w_flu: UnitQuaternion::identity(),
            mass_est_kg: 1.6,
            hover_thrust_norm: 0.47,
            servo: Some(servo::ServoSample::healthy(t(now))),
            policy: Some(policy::PolicyOutcome::Action([0.1, -0.2])),
        }
    }

    fn level(thrust_norm: f64) -> SetpointCandidate {
        SetpointCandidate {
            att_w_flu: UnitQuaternion::identity(),
            thrust_norm,
        }
    }

    #[test]
    fn a_nominal_flight_of_ten_seconds_raises_nothing() {
        let cfg = Config::default();
        let mut g = Guards::new(&cfg, t(0.0));
        let mut events = Vec::new();
        for i in 1..1200 {
            let now = 1.0 + f64::from(i) / 120.0;
            let mut sp = level(0.47);
            let d = g.step(t(now), &nominal(now), &mut sp, &mut events);
            assert_eq!(
                d,
                Decision {
                    flight: FlightAction::Continue,
                    arm: ArmAction::Continue,
                    policy: PolicyAction::UsePolicy
                }
            );
            assert_eq!(sp, level(0.47), "nominal setpoints pass unchanged");
        }
        assert!(events.is_empty(), "{events:?}");
    }

    /// Escalation and recovery ordering, through the combined step: mocap stops → stale
    /// (level + descend) after 100 ms → lost (LAND) after 1 s; mocap returns → the stale
    /// state ends (a Recovered event) but the LAND stays.
    #[test]
    fn mocap_stale_then_lost_then_recovered_keeps_landing() {
        let cfg = Config::default();
        let mut g = Guards::new(&cfg, t(0.0));
        let mut events = Vec::new();
        let last_frame = 2.0;
        let mut kinds = Vec::new();
        let mut actions = Vec::new();
        for i in 0..=480 {
            let now = last_frame + f64::from(i) / 120.0; // 4 s at 120 Hz
            let mut input = nominal(now);
            // Frames stop at 2.0 s and come back at 4.0 s.
            input.mocap_last = Some(t(if now < 4.0 { last_frame } else { now }));
            let mut sp = level(0.47);
            let before = events.len();
            let d = g.step(t(now), &input, &mut sp, &mut events);
            for e in events.get(before..).unwrap() {
                kinds.push((e.guard, e.kind, (e.stamp.as_secs_f64() * 1000.0).round()));
            }
            actions.push((now, d.flight));
        }
        assert_eq!(
            kinds,
            vec![
                (GuardId::Mocap, EventKind::Triggered, 2108.0),
                (GuardId::Mocap, EventKind::Escalated, 3008.0),
                (GuardId::Mocap, EventKind::Recovered, 4000.0),
            ]
        );
        let at = |s: f64| {
            actions
                .iter()
                .find(|(now, _)| *now >= s)
                .map(|(_, a)| *a)
                .unwrap()
        };
        assert_eq!(at(2.05), FlightAction::Continue);
        assert_eq!(at(2.5), FlightAction::LevelDescend { descent_m_s: 0.3 });
        assert_eq!(at(3.5), FlightAction::Land);
        assert_eq!(
            at(4.0),
            FlightAction::Land,
            "recovered mocap does not undo LAND"
        );
        assert_eq!(actions.last().unwrap().1, FlightAction::Land);
    }

    #[test]
    fn stale_mocap_that_returns_in_time_recovers_fully() {
        let cfg = Config::default();
        let mut g = Guards::new(&cfg, t(0.0));
        let mut events = Vec::new();
        let mut sp = level(0.47);
        let mut input = nominal(2.3);
        input.mocap_last = Some(t(2.0));
        let d = g.step(t(2.3), &input, &mut sp, &mut events);
        assert_eq!(d.flight, FlightAction::LevelDescend { descent_m_s: 0.3 });
        let d = g.step(t(2.31), &nominal(2.31), &mut sp, &mut events);
        assert_eq!(d.flight, FlightAction::Continue);
        let kinds: Vec<_> = events.iter().map(|e| e.kind).collect();
        assert_eq!(kinds, [EventKind::Triggered, EventKind::Recovered]);
    }

    #[test]
    fn the_most_severe_action_wins_and_nonfinite_output_never_leaves() {
        let cfg = Config::default();
        let mut g = Guards::new(&cfg, t(0.0));
        let mut events = Vec::new();
        let mut input = nominal(3.0);
        input.pos_w_m.x = 10.0; // outside the geofence: LAND
        let mut sp = SetpointCandidate {
            att_w_flu: UnitQuaternion::new_unchecked(nalgebra::Quaternion::new(
                f64::NAN,
                0.0,
                0.0,
                0.0,
            )),
            thrust_norm: f64::NAN,
        };
        let d = g.step(t(3.0), &input, &mut sp, &mut events);
        assert_eq!(d.flight, FlightAction::Land);
        assert!(sp.thrust_norm.is_finite() && sp.att_w_flu.coords.iter().all(|c| c.is_finite()));
        let who: Vec<_> = events.iter().map(|e| e.guard).collect();
        assert_eq!(who, [GuardId::Geofence, GuardId::NonFinite]);
        assert_eq!(events[0].to_log_event().level, Level::Error);
        assert_eq!(events[0].to_log_event().source, "guard.geofence");
    }
}

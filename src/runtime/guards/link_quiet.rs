//! Autopilot link silent for longer than the autopilot's own offboard-loss timeout
//! (`COM_OF_LOSS_T`, `GUID_TIMEOUT`) while it flies in Osprey's mode: a hole that long in its
//! attitude stream (50 Hz), measured on the autopilot's own clock (consecutive
//! ATTITUDE_QUATERNION `time_boot_ms`), found when the link returns.
//!
//! Why: a silence short of the heartbeat timeout still outlasts the autopilot's own timeout,
//! and the autopilot acts on its own. PX4 SITL, the link silent 3 s: Position fallback, a
//! descent at the land speed, a touchdown, and 0.8 s later OFFBOARD again by itself with the
//! companion's first setpoint back, which flew the vehicle back up; the companion heard none
//! of it (sitl/firmware/README.md). So Osprey does not resume: it latches LAND.
//!
//! Why the autopilot's clock: the companion's clocks cannot tell a silent link from its own
//! receive thread descheduled (lockstep SITL runs 5-10x faster than the wall), but a frame
//! queued in the socket keeps its `time_boot_ms`. The window is `guards.link_quiet_ms`,
//! lowered to PX4's `COM_OF_LOSS_T` once the link has read it. Only in Osprey's mode (the
//! attitude stream may not run before).

use super::{EventKind, FlightAction, GuardEvent, GuardId, Verdict};
use crate::config::GuardsConfig;
use crate::time::Stamp;

#[derive(Debug, Clone)]
pub struct LinkQuietGuard {
    window_s: f64,
    land: bool,
}

impl LinkQuietGuard {
    pub fn new(cfg: &GuardsConfig) -> Self {
        Self {
            window_s: cfg.link_quiet_ms * 1e-3,
            land: false,
        }
    }

    /// The autopilot's own offboard-loss timeout, once known: the window is never longer.
    pub fn limit_to_s(&mut self, timeout_s: f64) {
        if timeout_s.is_finite() && timeout_s > 0.0 && timeout_s < self.window_s {
            self.window_s = timeout_s;
        }
    }

    pub fn window_s(&self) -> f64 {
        self.window_s
    }

    /// `hole_s`: a hole in the autopilot's stream heard of this tick (s of its clock);
    /// `in_mode`: the autopilot was, when last heard, in Osprey's mode.
    pub fn update(
        &mut self,
        now: Stamp,
        hole_s: Option<f64>,
        in_mode: bool,
    ) -> Verdict<FlightAction> {
        let event = match hole_s {
            Some(h) if in_mode && !self.land && h > self.window_s => {
                self.land = true;
                Some(GuardEvent::new(
                    now,
                    GuardId::LinkQuiet,
                    EventKind::Triggered,
                    format!(
                        "the autopilot's stream had a {h:.2} s hole (its clock), longer than its offboard-loss timeout {:.2} s: it has taken its own failsafe; LAND, no resume",
                        self.window_s
                    ),
                ))
            }
            _ => None,
        };
        Verdict {
            action: FlightAction::land_if(self.land),
            event,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::t;
    use super::*;

    fn guard() -> LinkQuietGuard {
        LinkQuietGuard::new(&GuardsConfig::default())
    }

    #[test]
    fn holes_within_the_window_keep_it_quiet() {
        let mut g = guard();
        assert_eq!(g.window_s(), 1.0);
        for h in [None, Some(0.25), Some(1.0)] {
            assert_eq!(
                g.update(t(5.0), h, true),
                Verdict::quiet(FlightAction::Continue)
            );
        }
    }

    #[test]
    fn a_hole_past_the_window_latches_land_once() {
        let mut g = guard();
        let v = g.update(t(11.5), Some(1.51), true);
        assert_eq!(v.action, FlightAction::Land);
        let e = v.event.unwrap();
        assert_eq!(
            (e.guard, e.kind),
            (GuardId::LinkQuiet, EventKind::Triggered)
        );
        assert!(e.message.contains("1.51 s hole"), "{}", e.message);
        // Latched: later ticks keep LAND, without a second event.
        assert_eq!(
            g.update(t(11.6), None, true),
            Verdict::quiet(FlightAction::Land)
        );
        assert_eq!(
            g.update(t(12.0), Some(3.0), true),
            Verdict::quiet(FlightAction::Land)
        );
    }

    #[test]
    fn px4s_shorter_com_of_loss_t_lowers_the_window_and_a_longer_one_does_not_raise_it() {
        let mut g = guard();
        g.limit_to_s(0.5);
        assert_eq!(g.window_s(), 0.5);
        g.limit_to_s(2.0);
        g.limit_to_s(f64::NAN);
        g.limit_to_s(-1.0);
        assert_eq!(g.window_s(), 0.5);
        assert_eq!(g.update(t(3.0), Some(0.6), true).action, FlightAction::Land);
    }

    #[test]
    fn out_of_osprey_s_mode_a_hole_is_not_acted_on() {
        let mut g = guard();
        assert_eq!(
            g.update(t(5.0), Some(2.0), false),
            Verdict::quiet(FlightAction::Continue)
        );
    }
}

//! Autopilot link: no HEARTBEAT for `heartbeat_timeout_ms` means the setpoints are not
//! arriving either. The autopilot's own offboard-loss failsafe (`COM_OF_LOSS_T`,
//! `GUID_TIMEOUT`) takes the vehicle meanwhile; Osprey decides LAND and sends it as soon as
//! the link is back, and never resumes the mission on its own.

use super::{EventKind, FlightAction, GuardEvent, GuardId, Verdict, Window};
use crate::config::GuardsConfig;
use crate::time::Stamp;

#[derive(Debug, Clone)]
pub struct HeartbeatGuard {
    timeout: Window,
    start: Stamp,
    lost: bool,
    land: bool,
}

impl HeartbeatGuard {
    pub fn new(cfg: &GuardsConfig, start: Stamp) -> Self {
        Self {
            timeout: Window::from_ms(cfg.heartbeat_timeout_ms),
            start,
            lost: false,
            land: false,
        }
    }

    pub fn is_lost(&self) -> bool {
        self.lost
    }

    /// `last` is the receipt time of the newest HEARTBEAT from the autopilot.
    pub fn update(&mut self, now: Stamp, last: Option<Stamp>) -> Verdict<FlightAction> {
        let since = last.unwrap_or(self.start);
        let lost = self.timeout.exceeded(since, now);
        let event = match (self.lost, lost) {
            (false, true) => {
                self.land = true;
                Some(GuardEvent::new(
                    now,
                    GuardId::Heartbeat,
                    EventKind::Triggered,
                    format!(
                        "no autopilot heartbeat for {:.1} s: link lost, LAND when it returns",
                        now.secs_since(since)
                    ),
                ))
            }
            (true, false) => Some(GuardEvent::new(
                now,
                GuardId::Heartbeat,
                EventKind::Recovered,
                "autopilot heartbeat back; sending LAND",
            )),
            _ => None,
        };
        self.lost = lost;
        Verdict {
            action: self.action(),
            event,
        }
    }

    pub fn action(&self) -> FlightAction {
        FlightAction::land_if(self.land)
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::t;
    use super::*;

    #[test]
    fn one_hz_heartbeats_keep_it_quiet() {
        let mut g = HeartbeatGuard::new(&GuardsConfig::default(), t(0.0));
        for i in 0..600 {
            let now = f64::from(i) / 60.0;
            let v = g.update(t(now), Some(t(now.floor())));
            assert_eq!(v, Verdict::quiet(FlightAction::Continue));
        }
    }

    #[test]
    fn silence_past_the_timeout_lands_and_the_return_does_not_undo_it() {
        let mut g = HeartbeatGuard::new(&GuardsConfig::default(), t(0.0));
        assert_eq!(
            g.update(t(3.9), Some(t(1.0))).action,
            FlightAction::Continue
        );
        let v = g.update(t(4.1), Some(t(1.0)));
        assert_eq!(v.action, FlightAction::Land);
        assert_eq!(v.event.unwrap().kind, EventKind::Triggered);
        assert!(g.is_lost());
        let v = g.update(t(5.0), Some(t(4.9)));
        assert_eq!(v.action, FlightAction::Land);
        assert_eq!(v.event.unwrap().kind, EventKind::Recovered);
        assert!(!g.is_lost());
    }
}

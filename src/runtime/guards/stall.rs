//! The control loop itself stalled: two ticks more than `loop_stall_ms` apart. Between them
//! the autopilot flew the last setpoint, computed from data that grew that old, and no mocap
//! guard could see it (each tick finds the newest frame fresh). A starved onboard computer
//! (CPU quota, a runaway process, thermal throttling) looks exactly like this. Each stall is
//! a warning; `loop_stalls_to_land` of them within [`STALL_WINDOW_S`] mean the companion
//! cannot keep its loop, and it lands (latched).

use std::collections::VecDeque;

use super::{EventKind, FlightAction, GuardEvent, GuardId, Verdict, Window};
use crate::config::GuardsConfig;
use crate::time::Stamp;

/// Stalls are counted over this window, s.
pub const STALL_WINDOW_S: f64 = 10.0;

#[derive(Debug, Clone)]
pub struct LoopStallGuard {
    stall: Window,
    to_land: u32,
    window: Window,
    last_tick: Option<Stamp>,
    recent: VecDeque<Stamp>,
    stalls: u64,
    land: bool,
}

impl LoopStallGuard {
    pub fn new(cfg: &GuardsConfig) -> Self {
        Self {
            stall: Window::from_ms(cfg.loop_stall_ms),
            to_land: cfg.loop_stalls_to_land.max(1),
            window: Window::from_secs(STALL_WINDOW_S),
            last_tick: None,
            recent: VecDeque::new(),
            stalls: 0,
            land: false,
        }
    }

    /// Stalls seen so far.
    pub fn stalls(&self) -> u64 {
        self.stalls
    }

    /// One tick at `now`.
    pub fn update(&mut self, now: Stamp) -> Verdict<FlightAction> {
        let prev = self.last_tick.replace(now);
        let Some(prev) = prev.filter(|p| self.stall.exceeded(*p, now)) else {
            return Verdict::quiet(self.action());
        };
        let gap_ms = now.secs_since(prev) * 1e3;
        self.stalls += 1;
        self.recent.push_back(now);
        while self
            .recent
            .front()
            .is_some_and(|t| self.window.exceeded(*t, now))
        {
            self.recent.pop_front();
        }
        let n = self.recent.len();
        let event = if !self.land && n >= self.to_land as usize {
            self.land = true;
            GuardEvent::new(
                now,
                GuardId::LoopStall,
                EventKind::Triggered,
                format!(
                    "control loop stalled {gap_ms:.0} ms, {n} stalls in {STALL_WINDOW_S} s: \
                     the companion cannot keep its loop (starved of CPU?): LAND"
                ),
            )
        } else {
            GuardEvent::new(
                now,
                GuardId::LoopStall,
                EventKind::Warning,
                format!(
                    "control loop stalled {gap_ms:.0} ms: the autopilot flew a setpoint from \
                     data that old ({n} stall(s) in {STALL_WINDOW_S} s)"
                ),
            )
        };
        Verdict {
            action: self.action(),
            event: Some(event),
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

    fn guard() -> LoopStallGuard {
        LoopStallGuard::new(&GuardsConfig::default())
    }

    #[test]
    fn given_ticks_at_120_hz_with_jitter_then_nothing_is_said() {
        let mut g = guard();
        for i in 0..1200 {
            // Up to 5 periods late now and then (a host pause of 40 ms).
            let late = if i % 97 == 0 { 0.04 } else { 0.0 };
            let v = g.update(t(f64::from(i) / 120.0 + late));
            assert_eq!(v, Verdict::quiet(FlightAction::Continue));
        }
    }

    /// Ticks at 120 Hz over [from, to): none of them a stall.
    fn run(g: &mut LoopStallGuard, from: f64, to: f64) {
        let mut now = from;
        while now < to {
            assert!(g.update(t(now)).event.is_none(), "at {now}");
            now += 1.0 / 120.0;
        }
    }

    #[test]
    fn given_a_stall_then_a_warning_and_three_within_ten_seconds_land() {
        let mut g = guard();
        g.update(t(1.0));
        // Exactly 100 ms: not a stall; 1 ns more is.
        assert!(g.update(t(1.1)).event.is_none());
        let v = g.update(Stamp {
            ns: t(1.1).ns + 100_000_001,
        });
        let e = v.event.unwrap();
        assert_eq!((e.guard, e.kind), (GuardId::LoopStall, EventKind::Warning));
        assert!(e.message.contains("stalled 100 ms"), "{}", e.message);
        assert_eq!(v.action, FlightAction::Continue);
        run(&mut g, 1.21, 2.0);
        assert_eq!(g.update(t(2.3)).action, FlightAction::Continue);
        run(&mut g, 2.31, 3.0);
        let v = g.update(t(3.3));
        assert_eq!(v.action, FlightAction::Land);
        assert_eq!(v.event.unwrap().kind, EventKind::Triggered);
        // Latched, whatever the loop does next.
        assert_eq!(g.update(t(3.31)).action, FlightAction::Land);
        assert_eq!(g.stalls(), 3);
    }

    #[test]
    fn given_stalls_far_apart_then_it_only_warns() {
        let mut g = guard();
        let mut now = 0.0;
        for _ in 0..5 {
            run(&mut g, now, now + 6.0);
            now += 6.0 + 0.2;
            let v = g.update(t(now));
            assert_eq!(v.action, FlightAction::Continue);
            assert_eq!(v.event.unwrap().kind, EventKind::Warning);
            now += 0.01;
        }
        assert_eq!(g.stalls(), 5);
    }
}

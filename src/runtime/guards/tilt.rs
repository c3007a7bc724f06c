//! Tilt: the measured attitude tipping past `tilt_max_rad` for longer than `tilt_time_ms`
//! (a flip, a motor out) lands; an attitude setpoint steeper than `setpoint_tilt_max_rad`
//! is clamped to it with its heading kept, before it is sent.

use nalgebra::{UnitQuaternion, Vector3};

use super::{EventKind, FlightAction, GuardEvent, GuardId, SetpointCandidate, Verdict, Window};
use crate::config::GuardsConfig;
use crate::control::position::{attitude_from_thrust_dir, limit_tilt};
use crate::frames::{EulerZxy, tilt_rad};
use crate::time::Stamp;

/// Measured tilt too large for too long.
#[derive(Debug, Clone)]
pub struct TiltGuard {
    max_rad: f64,
    time: Window,
    over_since: Option<Stamp>,
    land: bool,
}

impl TiltGuard {
    pub fn new(cfg: &GuardsConfig) -> Self {
        Self {
            max_rad: cfg.tilt_max_rad,
            time: Window::from_ms(cfg.tilt_time_ms),
            over_since: None,
            land: false,
        }
    }

    pub fn update(&mut self, now: Stamp, att_w_flu: &UnitQuaternion<f64>) -> Verdict<FlightAction> {
        let tilt = tilt_rad(att_w_flu);
        // NaN attitude counts as over the limit.
        if tilt.is_nan() || tilt > self.max_rad {
            let since = *self.over_since.get_or_insert(now);
            if !self.land && self.time.reached(since, now) {
                self.land = true;
                return Verdict {
                    action: FlightAction::Land,
                    event: Some(GuardEvent::new(
                        now,
                        GuardId::Tilt,
                        EventKind::Triggered,
                        format!(
                            "tilt {:.2} rad above {:.2} rad for {:.0} ms: LAND",
                            tilt,
                            self.max_rad,
                            now.secs_since(since) * 1e3
                        ),
                    )),
                };
            }
        } else {
            self.over_since = None;
        }
        Verdict::quiet(self.action())
    }

    pub fn action(&self) -> FlightAction {
        FlightAction::land_if(self.land)
    }
}

/// Clamp the attitude setpoint's tilt.
#[derive(Debug, Clone)]
pub struct SetpointTiltLimit {
    max_rad: f64,
    clamping: bool,
}

impl SetpointTiltLimit {
    pub fn new(cfg: &GuardsConfig) -> Self {
        Self {
            max_rad: cfg.setpoint_tilt_max_rad,
            clamping: false,
        }
    }

    /// Clamp `sp.att_w_flu` in place; reports when clamping starts and stops.
    pub fn apply(&mut self, now: Stamp, sp: &mut SetpointCandidate) -> Verdict<bool> {
        let tilt = tilt_rad(&sp.att_w_flu);
        let over = tilt > self.max_rad;
        if over {
            let b3 = sp.att_w_flu * Vector3::z();
            let (b3, _) = limit_tilt(&b3, self.max_rad);
            let yaw = EulerZxy::from_quaternion(&sp.att_w_flu).yaw_rad;
            sp.att_w_flu = attitude_from_thrust_dir(&b3, yaw);
        }
        let event = match (self.clamping, over) {
            (false, true) => Some(GuardEvent::new(
                now,
                GuardId::SetpointTilt,
                EventKind::Triggered,
                format!(
                    "attitude setpoint tilt {tilt:.2} rad clamped to {:.2} rad",
                    self.max_rad
                ),
            )),
            (true, false) => Some(GuardEvent::new(
                now,
                GuardId::SetpointTilt,
                EventKind::Recovered,
                "attitude setpoint within the tilt limit again",
            )),
            _ => None,
        };
        self.clamping = over;
        Verdict {
            action: over,
            event,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::t;
    use super::*;

    fn tilted(roll: f64, pitch: f64, yaw: f64) -> UnitQuaternion<f64> {
        EulerZxy::new(roll, pitch, yaw).to_quaternion()
    }

    #[test]
    fn manoeuvring_below_the_limit_is_quiet() {
        let mut g = TiltGuard::new(&GuardsConfig::default());
        for i in 0..600 {
            let a = f64::from(i) / 120.0;
            let q = tilted(0.5 * a.sin(), 0.5 * a.cos(), a);
            assert_eq!(g.update(t(a), &q), Verdict::quiet(FlightAction::Continue));
        }
    }

    #[test]
    fn a_short_excursion_is_forgiven_a_sustained_one_lands() {
        let mut g = TiltGuard::new(&GuardsConfig::default());
        let over = tilted(1.2, 0.0, 0.0);
        // 200 ms over, then back: no action.
        for i in 0..24 {
            assert_eq!(
                g.update(t(1.0 + f64::from(i) / 120.0), &over).action,
                FlightAction::Continue
            );
        }
        g.update(t(1.2), &UnitQuaternion::identity());
        // 300 ms over: LAND at the first tick at or past 300 ms.
        let mut landed_at = None;
        for i in 0..60 {
            let now = 2.0 + f64::from(i) / 120.0;
            let v = g.update(t(now), &over);
            if let Some(e) = v.event {
                assert_eq!(e.kind, EventKind::Triggered);
                landed_at = Some(now);
            }
        }
        let at = landed_at.expect("tilt guard never fired");
        assert!((at - 2.3).abs() < 1.0 / 120.0, "fired at {at}");
        assert_eq!(g.action(), FlightAction::Land);
    }

    #[test]
    fn steep_setpoints_are_clamped_with_heading_kept() {
        let mut g = SetpointTiltLimit::new(&GuardsConfig::default());
        let mut sp = SetpointCandidate {
            att_w_flu: tilted(0.0, 0.9, 0.7),
            thrust_norm: 0.5,
        };
        let v = g.apply(t(1.0), &mut sp);
        assert!(v.action);
        assert_eq!(v.event.unwrap().kind, EventKind::Triggered);
        assert!((tilt_rad(&sp.att_w_flu) - 0.6).abs() < 1e-9);
        // Heading: the body x axis still points along yaw 0.7 in the horizontal plane.
        let x = sp.att_w_flu * Vector3::x();
        assert!((x.y.atan2(x.x) - 0.7).abs() < 1e-6, "{x:?}");
        // A level setpoint passes untouched and ends the clamping.
        let mut level = SetpointCandidate {
            att_w_flu: tilted(0.1, -0.2, 0.3),
            thrust_norm: 0.5,
        };
        let before = level;
        let v = g.apply(t(1.1), &mut level);
        assert!(!v.action);
        assert_eq!(v.event.unwrap().kind, EventKind::Recovered);
        assert_eq!(level, before);
    }
}

//! Non-finite controller output: a NaN or infinite attitude or thrust must never reach the
//! autopilot. The guard substitutes a level attitude at the measured heading and the hover
//! thrust, and asks for level-and-descend; if the controller keeps producing garbage for
//! `nonfinite_land_ms`, it lands.

use nalgebra::{UnitQuaternion, Vector3};

use super::{EventKind, FlightAction, GuardEvent, GuardId, SetpointCandidate, Verdict, Window};
use crate::config::GuardsConfig;
use crate::control::position::attitude_from_thrust_dir;
use crate::frames::EulerZxy;
use crate::time::Stamp;

#[derive(Debug, Clone)]
pub struct FiniteOutputGuard {
    land_after: Window,
    descent_m_s: f64,
    bad_since: Option<Stamp>,
    land: bool,
    substitutions: u64,
}

impl FiniteOutputGuard {
    pub fn new(cfg: &GuardsConfig) -> Self {
        Self {
            land_after: Window::from_ms(cfg.nonfinite_land_ms),
            descent_m_s: cfg.stale_descent_m_s,
            bad_since: None,
            land: false,
            substitutions: 0,
        }
    }

    /// Setpoints replaced so far.
    pub fn substitutions(&self) -> u64 {
        self.substitutions
    }

    pub fn update(
        &mut self,
        now: Stamp,
        sp: &mut SetpointCandidate,
        measured: &UnitQuaternion<f64>,
        hover_thrust_norm: f64,
    ) -> Verdict<FlightAction> {
        let finite =
            sp.thrust_norm.is_finite() && sp.att_w_flu.coords.iter().all(|c| c.is_finite());
        if finite {
            let event = self.bad_since.take().map(|_| {
                GuardEvent::new(
                    now,
                    GuardId::NonFinite,
                    EventKind::Recovered,
                    if self.land {
                        "controller output finite again; LAND stays"
                    } else {
                        "controller output finite again"
                    },
                )
            });
            return Verdict {
                action: self.action(),
                event,
            };
        }
        self.substitutions += 1;
        let yaw = EulerZxy::from_quaternion(measured).yaw_rad;
        let yaw = if yaw.is_finite() { yaw } else { 0.0 };
        sp.att_w_flu = attitude_from_thrust_dir(&Vector3::z(), yaw);
        sp.thrust_norm = if hover_thrust_norm.is_finite() {
            hover_thrust_norm
        } else {
            0.0
        };
        let event = match self.bad_since {
            None => {
                self.bad_since = Some(now);
                Some(GuardEvent::new(
                    now,
                    GuardId::NonFinite,
                    EventKind::Triggered,
                    "non-finite controller output replaced by level attitude and hover thrust; descending",
                ))
            }
            Some(since) if !self.land && self.land_after.reached(since, now) => {
                self.land = true;
                Some(GuardEvent::new(
                    now,
                    GuardId::NonFinite,
                    EventKind::Escalated,
                    format!(
                        "controller output non-finite for {:.0} ms: LAND",
                        now.secs_since(since) * 1e3
                    ),
                ))
            }
            Some(_) => None,
        };
        Verdict {
            action: self.action().max(FlightAction::LevelDescend {
                descent_m_s: self.descent_m_s,
            }),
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
    use crate::frames::tilt_rad;
    use nalgebra::Quaternion;

    fn nan_att() -> UnitQuaternion<f64> {
        UnitQuaternion::new_unchecked(Quaternion::new(f64::NAN, 0.0, 0.0, 0.0))
    }

    #[test]
    fn finite_output_passes_untouched() {
        let mut g = FiniteOutputGuard::new(&GuardsConfig::default());
        let q = EulerZxy::new(0.1, 0.2, 0.3).to_quaternion();
        for i in 0..500 {
            let mut sp = SetpointCandidate {
                att_w_flu: q,
                thrust_norm: 0.5,
            };
            let v = g.update(t(f64::from(i) / 120.0), &mut sp, &q, 0.47);
            assert_eq!(v, Verdict::quiet(FlightAction::Continue));
            assert_eq!(sp.att_w_flu, q);
        }
        assert_eq!(g.substitutions(), 0);
    }

    #[test]
    fn nan_is_replaced_by_level_hover_then_persistent_nan_lands() {
        let mut g = FiniteOutputGuard::new(&GuardsConfig::default());
        let measured = EulerZxy::new(0.2, 0.0, 1.0).to_quaternion();
        let mut kinds = Vec::new();
        for i in 0..=70 {
            let now = 1.0 + f64::from(i) / 120.0;
            let mut sp = SetpointCandidate {
                att_w_flu: if i % 2 == 0 {
                    nan_att()
                } else {
                    UnitQuaternion::identity()
                },
                thrust_norm: if i % 2 == 0 { 0.5 } else { f64::INFINITY },
            };
            let v = g.update(t(now), &mut sp, &measured, 0.47);
            assert!(tilt_rad(&sp.att_w_flu) < 1e-9, "substitute is level");
            let yaw = EulerZxy::from_quaternion(&sp.att_w_flu).yaw_rad;
            assert!((yaw - 1.0).abs() < 1e-9, "keeps the measured heading");
            assert_eq!(sp.thrust_norm, 0.47);
            if now < 1.5 {
                assert_eq!(v.action, FlightAction::LevelDescend { descent_m_s: 0.3 });
            }
            kinds.extend(v.event.map(|e| (e.kind, (now * 1000.0).round())));
        }
        assert_eq!(
            kinds,
            [
                (EventKind::Triggered, 1000.0),
                (EventKind::Escalated, 1500.0)
            ]
        );
        assert_eq!(g.action(), FlightAction::Land);
        let mut ok = SetpointCandidate {
            att_w_flu: UnitQuaternion::identity(),
            thrust_norm: 0.5,
        };
        let v = g.update(t(2.0), &mut ok, &measured, 0.47);
        assert_eq!(v.action, FlightAction::Land, "LAND stays");
        assert_eq!(v.event.unwrap().kind, EventKind::Recovered);
    }
}

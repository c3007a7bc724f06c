//! Geofence: an axis-aligned box in the world frame (z up). Leaving it — or a position that
//! is not a number — lands. Latched: flying back in does not resume.

use nalgebra::Vector3;

use super::{EventKind, FlightAction, GuardEvent, GuardId, Verdict};
use crate::config::GuardsConfig;
use crate::time::Stamp;

#[derive(Debug, Clone)]
pub struct GeofenceGuard {
    min_m: Vector3<f64>,
    max_m: Vector3<f64>,
    land: bool,
}

impl GeofenceGuard {
    pub fn new(cfg: &GuardsConfig) -> Self {
        Self {
            min_m: Vector3::from(cfg.geofence_min_m),
            max_m: Vector3::from(cfg.geofence_max_m),
            land: false,
        }
    }

    /// Inside the box (NaN is never inside).
    pub fn contains(&self, p: &Vector3<f64>) -> bool {
        p.iter()
            .zip(self.min_m.iter().zip(self.max_m.iter()))
            .all(|(x, (lo, hi))| *lo <= *x && *x <= *hi)
    }

    pub fn update(&mut self, now: Stamp, pos_w_m: &Vector3<f64>) -> Verdict<FlightAction> {
        if self.land || self.contains(pos_w_m) {
            return Verdict::quiet(self.action());
        }
        self.land = true;
        Verdict {
            action: FlightAction::Land,
            event: Some(GuardEvent::new(
                now,
                GuardId::Geofence,
                EventKind::Triggered,
                format!(
                    "position ({:.2}, {:.2}, {:.2}) m outside the geofence [{:?}, {:?}]: LAND",
                    pos_w_m.x,
                    pos_w_m.y,
                    pos_w_m.z,
                    self.min_m.as_slice(),
                    self.max_m.as_slice()
                ),
            )),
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
    fn flying_inside_the_box_is_quiet() {
        let mut g = GeofenceGuard::new(&GuardsConfig::default());
        for i in 0..400 {
            let a = f64::from(i) * 0.05;
            let p = Vector3::new(3.5 * a.cos(), 3.5 * a.sin(), 1.0 + 1.5 * (a * 0.3).sin());
            assert_eq!(g.update(t(a), &p), Verdict::quiet(FlightAction::Continue));
        }
    }

    #[test]
    fn leaving_any_face_lands_once_and_stays_landed() {
        for p in [
            Vector3::new(4.01, 0.0, 1.0),
            Vector3::new(0.0, -4.01, 1.0),
            Vector3::new(0.0, 0.0, 3.01),
            Vector3::new(0.0, 0.0, -0.51),
            Vector3::new(f64::NAN, 0.0, 1.0),
        ] {
            let mut g = GeofenceGuard::new(&GuardsConfig::default());
            let v = g.update(t(1.0), &p);
            assert_eq!(v.action, FlightAction::Land, "{p:?}");
            assert_eq!(v.event.unwrap().kind, EventKind::Triggered);
            let back = g.update(t(1.1), &Vector3::new(0.0, 0.0, 1.0));
            assert_eq!(back, Verdict::quiet(FlightAction::Land));
        }
    }
}

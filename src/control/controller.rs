//! The interface every position controller offers the loop, so the fast SITL, the runtime
//! and the scorecard can fly the paper's law and the baselines through the same code.

use super::position::{PositionLaw, PositionOutput, PositionSetpoint};
use super::{ControlError, VehicleState};

/// A position controller: state + setpoint in, attitude + collective thrust out. Every one
/// is `Clone` (through [`CloneController`]), so a loop that flies one can be copied whole —
/// training starts each episode from a copy of one settled hover.
pub trait PositionController: Send + CloneController {
    /// Short name used in scorecards and logs (`adaptive`, `backstepping`, `px4-cascade`, …).
    fn name(&self) -> &str;

    /// One step of `dt_s` seconds; errors leave the controller's internal state untouched.
    fn update(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError>;

    /// The controller's current belief of the total mass, kg, if it has one.
    fn mass_estimate_kg(&self) -> Option<f64>;

    /// Back to the initial estimates (before a new take-off).
    fn reset(&mut self);
}

/// A boxed copy of a controller: what makes `Box<dyn PositionController>` `Clone`. Given to
/// every `Clone` controller by the blanket impl; nobody implements it by hand.
pub trait CloneController {
    fn clone_box(&self) -> Box<dyn PositionController>;
}

impl<T: PositionController + Clone + 'static> CloneController for T {
    fn clone_box(&self) -> Box<dyn PositionController> {
        Box::new(self.clone())
    }
}

impl Clone for Box<dyn PositionController> {
    fn clone(&self) -> Self {
        self.clone_box()
    }
}

impl PositionController for PositionLaw {
    fn name(&self) -> &str {
        "adaptive"
    }

    fn update(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        PositionLaw::update(self, state, sp, dt_s)
    }

    fn mass_estimate_kg(&self) -> Option<f64> {
        Some(PositionLaw::mass_estimate_kg(self))
    }

    fn reset(&mut self) {
        PositionLaw::reset(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::PositionConfig;
    use nalgebra::Vector3;

    #[test]
    fn the_adaptive_law_flies_through_the_trait_object() {
        let mut law: Box<dyn PositionController> =
            Box::new(PositionLaw::new(&PositionConfig::default()).unwrap());
        let state = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
        let sp = PositionSetpoint::hold(Vector3::new(0.0, 0.0, 1.0), 0.0);
        let out = law.update(&state, &sp, 1.0 / 120.0).unwrap();
        assert_eq!(law.name(), "adaptive");
        // In hover at the setpoint the thrust holds the estimated weight.
        let m = out.mass_est_kg;
        assert!((out.thrust_n - m * crate::control::GRAVITY_M_S2).abs() < 0.05 * m * 9.8);
        assert!(law.mass_estimate_kg().is_some());
        assert!(law.update(&state, &sp, 0.0).is_err());
    }
}

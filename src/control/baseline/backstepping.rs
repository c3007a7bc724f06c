//! Position backstepping with fixed, known parameters, in the style of the paper's ref. [34]
//! (V. K. Tripathi, L. Behera, N. Verma, "Design of sliding mode and backstepping controllers
//! for a quadcopter", NSC 2015): the "parameter-required controller" of the paper's Fig. 11.
//!
//! # The law (per axis, vector form)
//!
//! With the tracking error `z1 = ζd − ζ` and the virtual velocity `α = ζ̇d + k1 z1`, the
//! second error is `z2 = α − ζ̇`. `V = ½‖z1‖² + ½‖z2‖²` has `V̇ = −z1ᵀk1 z1 − z2ᵀk2 z2` when
//! the vehicle's acceleration is
//!
//! ```text
//! u = ζ̈d + k1 (ζ̇d − ζ̇) + z1 + k2 z2        (desired acceleration, gravity excluded)
//! ```
//!
//! and the thrust realises `m (u + g μ3)`: its direction is `b3d = (u + g μ3)/‖·‖` (tilt
//! limited), and, as in [34], its magnitude is set so that the *vertical* force is right:
//! `F = m̄ (g + u_z) / (cos φ cos θ)`, where `cos φ cos θ = R_f·μ3` is the measured tilt (floored
//! at `cos(max_tilt_rad)`) and `m̄` the mass the law was given. The error dynamics are
//! `z̈1 + (k1 + k2) ż1 + (1 + k1 k2) z1 = 0` — with the defaults k1 = 2, k2 = 4 the same
//! double pole (s + 3)² as the adaptive law's defaults, so a comparison measures the value of
//! adapting, not a difference of bandwidth.
//!
//! **The parameter error (Fig. 11).** The law is given `m̄ = m (1 + mass_error_frac)`. In
//! hover the thrust is `m̄ (g + u_z)`; the height settles where `m̄ (g + u_z) = m g`, i.e.
//! `u_z = g (m/m̄ − 1)`, and with the errors at rest `u_z = (1 + k1 k2) z1_z`: a steady height
//! error `z1_z = g (m/m̄ − 1) / (1 + k1 k2)`, 0.27 m below the reference for a 20 % light model
//! with the defaults. Nothing in the law removes it — that is the point of the baseline.
//! Inertia does not enter: this is the position loop only; the autopilot flies the attitude.
//!
//! Output conventions match [`crate::control::position`]: `e1 = ζ − ζd = −z1`,
//! `e2 = ė1 + k1 e1 = −z2`, `s = e2ᵀR_f`, ω̂ = 0, F̄ = F/m̄.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use crate::control::controller::PositionController;
use crate::control::position::{
    PositionOutput, PositionSetpoint, Saturation, attitude_from_thrust_dir, check_inputs,
    limit_tilt, tracking_errors,
};
use crate::control::thrust_model::ThrustModel;
use crate::control::{ControlError, GRAVITY_M_S2, VehicleState, check_dt, finite_quat, finite3};

/// Gains, the parameters the law is given, limits and the thrust model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct BacksteppingConfig {
    /// The vehicle's true total mass, kg ([34] assumes it is known).
    pub mass_kg: f64,
    /// Relative error of the mass the law is given: m̄ = mass_kg · (1 + mass_error_frac);
    /// −0.2 is the paper's Fig. 11 case (a 20 % light model). Must be in (−0.9, 9].
    pub mass_error_frac: f64,
    /// k1 = diag(x, y, z), 1/s: α = ζ̇d + k1 (ζd − ζ).
    pub k1_per_s: [f64; 3],
    /// k2 = diag(x, y, z), 1/s: gain on z2 = α − ζ̇.
    pub k2_per_s: [f64; 3],
    /// Largest tilt of the thrust direction from vertical, rad.
    pub max_tilt_rad: f64,
    pub thrust_min_n: f64,
    pub thrust_max_n: f64,
    /// Collective thrust at normalised thrust 1, N (`control::thrust_model`).
    pub thrust_full_scale_n: f64,
    /// Thrust curve k: F = F_fs (k u² + (1 − k) u).
    pub thrust_curve: f64,
}

impl Default for BacksteppingConfig {
    /// The project's vehicle (as `PositionConfig::default`), true mass, no error.
    fn default() -> Self {
        Self {
            mass_kg: 1.65,
            mass_error_frac: 0.0,
            k1_per_s: [2.0, 2.0, 2.0],
            k2_per_s: [4.0, 4.0, 4.0],
            max_tilt_rad: 0.5,
            thrust_min_n: 2.0,
            thrust_max_n: 30.0,
            thrust_full_scale_n: 34.0,
            thrust_curve: 0.0,
        }
    }
}

impl BacksteppingConfig {
    /// The paper's Fig. 11 comparison: the default law given a mass 20 % too small.
    pub fn fig11() -> Self {
        Self {
            mass_error_frac: -0.2,
            ..Self::default()
        }
    }

    /// The mass the law believes, kg.
    pub fn model_mass_kg(&self) -> f64 {
        self.mass_kg * (1.0 + self.mass_error_frac)
    }

    pub fn validate(&self) -> Result<(), ControlError> {
        let gains_ok = |k: &[f64; 3]| k.iter().all(|x| x.is_finite() && *x > 0.0 && *x <= 100.0);
        let checks: [(bool, &str); 7] = [
            (
                self.mass_kg.is_finite() && self.mass_kg > 0.0 && self.mass_kg <= 100.0,
                "backstepping.mass_kg must be in (0, 100] kg",
            ),
            (
                self.mass_error_frac > -0.9 && self.mass_error_frac <= 9.0,
                "backstepping.mass_error_frac must be in (-0.9, 9]",
            ),
            (
                gains_ok(&self.k1_per_s),
                "backstepping.k1_per_s must be in (0, 100] 1/s",
            ),
            (
                gains_ok(&self.k2_per_s),
                "backstepping.k2_per_s must be in (0, 100] 1/s",
            ),
            (
                self.max_tilt_rad > 0.0 && self.max_tilt_rad < 1.5,
                "backstepping.max_tilt_rad must be in (0, 1.5) rad",
            ),
            (
                self.thrust_min_n >= 0.0
                    && self.thrust_min_n < self.thrust_max_n
                    && self.thrust_max_n <= self.thrust_full_scale_n,
                "backstepping thrust limits must satisfy 0 <= thrust_min_n < thrust_max_n <= thrust_full_scale_n",
            ),
            (
                ThrustModel::new(self.thrust_full_scale_n, self.thrust_curve).is_some(),
                "backstepping thrust model: thrust_full_scale_n > 0 and thrust_curve in [0, 1]",
            ),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, what)) => Err(ControlError::InvalidGains((*what).to_string())),
            None => Ok(()),
        }
    }
}

/// The law; stateless apart from its error count (nothing is estimated).
#[derive(Debug, Clone)]
pub struct Backstepping {
    k1: Vector3<f64>,
    k2: Vector3<f64>,
    mass_model_kg: f64,
    max_tilt_rad: f64,
    cos_max_tilt: f64,
    thrust_min_n: f64,
    thrust_max_n: f64,
    thrust: ThrustModel,
    errors: u64,
}

impl Backstepping {
    pub fn new(cfg: &BacksteppingConfig) -> Result<Self, ControlError> {
        cfg.validate()?;
        let thrust = ThrustModel::new(cfg.thrust_full_scale_n, cfg.thrust_curve)
            .ok_or_else(|| ControlError::InvalidGains("backstepping thrust model".into()))?;
        Ok(Self {
            k1: Vector3::from(cfg.k1_per_s),
            k2: Vector3::from(cfg.k2_per_s),
            mass_model_kg: cfg.model_mass_kg(),
            max_tilt_rad: cfg.max_tilt_rad,
            cos_max_tilt: cfg.max_tilt_rad.cos(),
            thrust_min_n: cfg.thrust_min_n,
            thrust_max_n: cfg.thrust_max_n,
            thrust,
            errors: 0,
        })
    }

    /// Steps refused since construction.
    pub fn error_count(&self) -> u64 {
        self.errors
    }

    pub fn thrust_model(&self) -> ThrustModel {
        self.thrust
    }

    fn step(
        &self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        check_dt(dt_s)?;
        check_inputs(state, sp)?;
        let g = GRAVITY_M_S2;
        let (e1, e1_dot, e2) = tracking_errors(state, sp, &self.k1);
        // u = ζ̈d + k1(ζ̇d − ζ̇) + z1 + k2 z2 with z1 = −e1, z2 = −e2
        let u = sp.acc_w_m_s2 - self.k1.component_mul(&e1_dot) - e1 - self.k2.component_mul(&e2);
        let v = u + g * Vector3::z();
        let (b3d, tilt_limited) = limit_tilt(&v, self.max_tilt_rad);
        let att = attitude_from_thrust_dir(&b3d, sp.yaw_rad);

        let r_f = state.att_w_flu * Vector3::z();
        let cos_tilt = r_f.z.max(self.cos_max_tilt);
        let (thrust_n, saturation) = Saturation::clamp(
            self.mass_model_kg * v.z / cos_tilt,
            self.thrust_min_n,
            self.thrust_max_n,
        );
        let out = PositionOutput {
            att_w_flu: att,
            thrust_n,
            thrust_norm: self.thrust.normalised(thrust_n),
            b3d_w: b3d,
            mass_est_kg: self.mass_model_kg,
            fbar_m_s2: thrust_n / self.mass_model_kg,
            s_m_s: e2.dot(&r_f),
            w_hat_m_s2: 0.0,
            e1_w_m: e1,
            e2_w_m_s: e2,
            tilt_limited,
            saturation,
        };
        if !(finite_quat(&out.att_w_flu)
            && out.thrust_n.is_finite()
            && out.thrust_norm.is_finite()
            && finite3(&out.b3d_w)
            && out.s_m_s.is_finite()
            && finite3(&out.e2_w_m_s))
        {
            return Err(ControlError::NonFiniteOutput("backstepping setpoint"));
        }
        Ok(out)
    }
}

impl PositionController for Backstepping {
    fn name(&self) -> &str {
        super::BACKSTEPPING
    }

    fn update(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        let r = self.step(state, sp, dt_s);
        crate::control::counted(&mut self.errors, r)
    }

    fn mass_estimate_kg(&self) -> Option<f64> {
        Some(self.mass_model_kg)
    }

    /// Nothing to reset: the law has no estimates.
    fn reset(&mut self) {}
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_the_true_mass_at_rest_on_the_setpoint_then_the_thrust_is_the_weight() {
        let mut law = Backstepping::new(&BacksteppingConfig::default()).unwrap();
        let p = Vector3::new(0.2, -0.1, 1.0);
        let out = law
            .update(
                &VehicleState::at_rest(p),
                &PositionSetpoint::hold(p, 0.4),
                0.01,
            )
            .unwrap();
        assert!((out.thrust_n - 1.65 * GRAVITY_M_S2).abs() < 1e-9);
        assert!((out.b3d_w - Vector3::z()).norm() < 1e-12);
        assert_eq!(out.mass_est_kg, 1.65);
        assert_eq!(law.name(), "backstepping");
    }

    #[test]
    fn given_a_20_percent_light_model_then_the_believed_mass_is_80_percent() {
        let cfg = BacksteppingConfig::fig11();
        let law = Backstepping::new(&cfg).unwrap();
        assert!((law.mass_estimate_kg().unwrap() - 0.8 * 1.65).abs() < 1e-12);
    }

    #[test]
    fn given_a_tilted_vehicle_then_the_thrust_grows_to_keep_the_vertical_force() {
        let mut law = Backstepping::new(&BacksteppingConfig::default()).unwrap();
        let p = Vector3::new(0.0, 0.0, 1.0);
        let mut s = VehicleState::at_rest(p);
        s.att_w_flu = nalgebra::UnitQuaternion::from_euler_angles(0.3, 0.0, 0.0);
        let out = law
            .update(&s, &PositionSetpoint::hold(p, 0.0), 0.01)
            .unwrap();
        let expect = 1.65 * GRAVITY_M_S2 / 0.3f64.cos();
        assert!((out.thrust_n - expect).abs() < 1e-9, "{}", out.thrust_n);
    }

    #[test]
    fn invalid_configs_are_refused() {
        for cfg in [
            BacksteppingConfig {
                mass_error_frac: -0.95,
                ..Default::default()
            },
            BacksteppingConfig {
                k1_per_s: [2.0, f64::NAN, 2.0],
                ..Default::default()
            },
            BacksteppingConfig {
                thrust_max_n: 40.0,
                ..Default::default()
            },
            BacksteppingConfig {
                mass_kg: 0.0,
                ..Default::default()
            },
        ] {
            assert!(matches!(
                Backstepping::new(&cfg),
                Err(ControlError::InvalidGains(_))
            ));
        }
    }
}

//! The *coupled* baseline of the paper's Table I: a computed-torque controller that evaluates
//! the full 8-DoF model of eq. (2)–(3) — M(q), C(q,q̇)q̇ and G(q) of quadrotor + arm — on
//! every tick, as the paper's refs. [13] (Kim et al.) and [14] (Jimenez-Cano et al.) do,
//! instead of the decoupled adaptive/robust laws (20), (23)–(31).
//!
//! # The law
//!
//! With q = (ζ, R, η), quasi-velocities ν = (ζ̇_W, ω_B, η̇) (the plant's layout, see
//! [`crate::plant::dynamics`]) and the desired generalised acceleration
//!
//! ```text
//! ν̇_d = [ ζ̈_d − K_d ė − K_p e − K_i ∫e ;  −K_ω ω ;  η̈_d ]      e = ζ − ζ_d
//! ```
//!
//! the generalised force that realises it on the coupled model is
//!
//! ```text
//! τ_gen = M(q) ν̇_d + C(q,ν)ν + G(q)          (= B τ, eq. 2)
//! ```
//!
//! Its translational rows are the world force the rotors must produce — they contain the
//! arm's reaction (M_ζη η̈_d, the centripetal terms of η̇ in Cν, the arm's weight in G): the
//! coupling a decoupled design treats as a disturbance. As in eq. (23)'s thrust-vector form,
//! the thrust direction is `b3d = F_W/‖F_W‖` (tilt-limited), the attitude setpoint follows
//! from `b3d` and ψ_d, and the collective thrust is `F_Wᵀ R_f` (its projection on the
//! present body z, which equals ‖F_W‖ once the attitude has converged).
//!
//! The rotational and joint rows (body torque τ_q and joint torques τ_η) are computed every
//! tick too — they are what [13]/[14] send to the motors and joints — and exposed by
//! [`ComputedTorque::last_torques`]; on the Pixhawk path of the experiment the autopilot flies
//! the attitude and the Dynamixels hold position goals, so only the translational rows act.
//! Table I measures the cost of the model evaluation, which is the same either way.
//!
//! # What it must be told
//!
//! A computed-torque law needs the whole configuration: besides the vehicle state it needs
//! η, η̇, η̈. The position-controller interface carries only the vehicle's state, so the law
//! takes the arm's *reference* (η_d(t), η̇_d(t), as the scenario's servo profile tracks it;
//! η̈_d by differencing η̇_d) on its own clock — the sum of the `dt` it is stepped with. The
//! model is the nominal one (no payload): like [13]/[14], the law is parameter-required, and
//! a payload it was not told about shows as a steady force error that the small integral
//! term removes slowly.

use std::sync::Arc;

use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::Config;
use osprey::control::controller::PositionController;
use osprey::control::position::{
    PositionOutput, PositionSetpoint, Saturation, attitude_from_thrust_dir, limit_tilt,
};
use osprey::control::thrust_model::ThrustModel;
use osprey::control::{ControlError, VehicleState};

use crate::plant::dynamics::{IDX_JOINT, IDX_RATE, IDX_VEL};
use crate::plant::{Configuration, Matrix8, Model, Vector8, VehicleParams};

/// Name in scorecards and Table I.
pub const NAME: &str = "computed-torque";

/// The arm's reference on the controller's clock: (η_d, η̇_d), rad and rad/s.
pub type ArmReference = Arc<dyn Fn(f64) -> ([f64; 2], [f64; 2]) + Send + Sync>;

/// Gains and limits.
#[derive(Debug, Clone, PartialEq)]
pub struct ComputedTorqueConfig {
    /// K_p, 1/s²; with K_d: the double pole (s + 3)² of the other position laws' defaults.
    pub kp_per_s2: f64,
    /// K_d, 1/s.
    pub kd_per_s: f64,
    /// K_i, 1/s³ (s³ + K_d s² + K_p s + K_i is Hurwitz while K_i < K_d K_p).
    pub ki_per_s3: f64,
    /// |∫e| per axis is clamped to this, m·s (anti-windup).
    pub integral_max_m_s: f64,
    /// K_ω of the rotational rows, 1/s (damping only: the attitude is the autopilot's).
    pub k_omega_per_s: f64,
    pub max_tilt_rad: f64,
    pub thrust_min_n: f64,
    pub thrust_max_n: f64,
    pub thrust_full_scale_n: f64,
    pub thrust_curve: f64,
    /// Gravity the model is evaluated with, m/s².
    pub gravity_m_s2: f64,
}

impl ComputedTorqueConfig {
    /// The companion's limits and thrust model (as the other baselines get them).
    pub fn from_config(cfg: &Config) -> Self {
        let p = &cfg.position;
        Self {
            kp_per_s2: 9.0,
            kd_per_s: 6.0,
            ki_per_s3: 2.0,
            integral_max_m_s: 1.0,
            k_omega_per_s: 5.0,
            max_tilt_rad: p.max_tilt_rad,
            thrust_min_n: p.thrust_min_n,
            thrust_max_n: p.thrust_max_n,
            thrust_full_scale_n: p.thrust_full_scale_n,
            thrust_curve: p.thrust_curve,
            gravity_m_s2: osprey::control::GRAVITY_M_S2,
        }
    }
}

/// Everything one tick computed from the model (for Table I and tests).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ModelTerms {
    pub m: Matrix8,
    /// C(q,ν)ν.
    pub coriolis: Vector8,
    /// G(q).
    pub gravity: Vector8,
    /// τ_gen = M ν̇_d + Cν + G.
    pub tau_gen: Vector8,
}

/// The coupled computed-torque position controller.
#[derive(Clone)]
pub struct ComputedTorque {
    cfg: ComputedTorqueConfig,
    model: Model,
    thrust: ThrustModel,
    arm: ArmReference,
    t_s: f64,
    integral: Vector3<f64>,
    prev_eta_rate: Option<[f64; 2]>,
    last: Option<ModelTerms>,
    errors: u64,
}

impl std::fmt::Debug for ComputedTorque {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ComputedTorque")
            .field("cfg", &self.cfg)
            .field("t_s", &self.t_s)
            .finish_non_exhaustive()
    }
}

fn finite(v: &Vector3<f64>) -> bool {
    v.iter().all(|x| x.is_finite())
}

impl ComputedTorque {
    pub fn new(
        params: &VehicleParams,
        cfg: ComputedTorqueConfig,
        arm: ArmReference,
    ) -> Result<Self, ControlError> {
        let model = Model::new(params)
            .map_err(|e| ControlError::InvalidGains(format!("computed-torque model: {e}")))?;
        let thrust = ThrustModel::new(cfg.thrust_full_scale_n, cfg.thrust_curve)
            .ok_or_else(|| ControlError::InvalidGains("computed-torque thrust model".into()))?;
        let gains = [
            cfg.kp_per_s2,
            cfg.kd_per_s,
            cfg.ki_per_s3,
            cfg.integral_max_m_s,
            cfg.k_omega_per_s,
        ];
        if gains.iter().any(|g| !g.is_finite() || *g < 0.0)
            || cfg.kp_per_s2 <= 0.0
            || cfg.kd_per_s <= 0.0
            || cfg.ki_per_s3 >= cfg.kp_per_s2 * cfg.kd_per_s
        {
            return Err(ControlError::InvalidGains(format!(
                "computed-torque gains must be finite, K_p, K_d > 0, 0 ≤ K_i < K_p K_d: {cfg:?}"
            )));
        }
        Ok(Self {
            cfg,
            model,
            thrust,
            arm,
            t_s: 0.0,
            integral: Vector3::zeros(),
            prev_eta_rate: None,
            last: None,
            errors: 0,
        })
    }

    /// The model terms of the last successful tick.
    pub fn last_terms(&self) -> Option<&ModelTerms> {
        self.last.as_ref()
    }

    /// Body torque (N·m, FLU) and joint torques (N·m) of the last tick: the rows of
    /// τ_gen that [13]/[14] apply and the Pixhawk path leaves to the autopilot and servos.
    pub fn last_torques(&self) -> Option<(Vector3<f64>, [f64; 2])> {
        self.last.map(|t| {
            (
                t.tau_gen.fixed_rows::<3>(IDX_RATE).into_owned(),
                [t.tau_gen[IDX_JOINT], t.tau_gen[IDX_JOINT + 1]],
            )
        })
    }

    /// The model evaluation of one tick: M(q), C(q,ν)ν, G(q) and τ_gen for ν̇_d.
    pub fn model_terms(&self, q: &Configuration, nu: &Vector8, nu_dot_d: &Vector8) -> ModelTerms {
        let g = self.cfg.gravity_m_s2;
        let m = self.model.mass_matrix(q);
        let gravity = self.model.gravity_vector(q, g);
        let coriolis = self.model.bias(q, nu, g) - gravity;
        ModelTerms {
            m,
            coriolis,
            gravity,
            tau_gen: m * nu_dot_d + coriolis + gravity,
        }
    }

    fn step(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= 0.5) {
            return Err(ControlError::BadTimeStep { dt_s, max_s: 0.5 });
        }
        let ok_in = finite(&state.pos_w_m)
            && finite(&state.vel_w_m_s)
            && finite(&state.rate_b_rad_s)
            && state.att_w_flu.coords.iter().all(|x| x.is_finite())
            && finite(&sp.pos_w_m)
            && finite(&sp.vel_w_m_s)
            && finite(&sp.acc_w_m_s2)
            && sp.yaw_rad.is_finite();
        if !ok_in {
            return Err(ControlError::NonFiniteInput(
                "computed-torque state or setpoint",
            ));
        }
        let c = &self.cfg;
        let t = self.t_s + dt_s;
        let (eta, eta_rate) = (self.arm)(t);
        let eta_acc = match self.prev_eta_rate {
            Some(p) => [(eta_rate[0] - p[0]) / dt_s, (eta_rate[1] - p[1]) / dt_s],
            None => [0.0; 2],
        };

        let e = state.pos_w_m - sp.pos_w_m;
        let e_dot = state.vel_w_m_s - sp.vel_w_m_s;
        let lim = c.integral_max_m_s;
        let integral = (self.integral + e * dt_s).map(|x| x.clamp(-lim, lim));
        let acc_d = sp.acc_w_m_s2 - c.kd_per_s * e_dot - c.kp_per_s2 * e - c.ki_per_s3 * integral;

        let q = Configuration {
            pos_w_m: state.pos_w_m,
            att_bw: state.att_w_flu,
            eta_rad: eta.into(),
        };
        let mut nu = Vector8::zeros();
        nu.fixed_rows_mut::<3>(IDX_VEL).copy_from(&state.vel_w_m_s);
        nu.fixed_rows_mut::<3>(IDX_RATE)
            .copy_from(&state.rate_b_rad_s);
        nu[IDX_JOINT] = eta_rate[0];
        nu[IDX_JOINT + 1] = eta_rate[1];
        let mut nu_dot_d = Vector8::zeros();
        nu_dot_d.fixed_rows_mut::<3>(IDX_VEL).copy_from(&acc_d);
        nu_dot_d
            .fixed_rows_mut::<3>(IDX_RATE)
            .copy_from(&(-c.k_omega_per_s * state.rate_b_rad_s));
        nu_dot_d[IDX_JOINT] = eta_acc[0];
        nu_dot_d[IDX_JOINT + 1] = eta_acc[1];

        let terms = self.model_terms(&q, &nu, &nu_dot_d);
        let f_w: Vector3<f64> = terms.tau_gen.fixed_rows::<3>(IDX_VEL).into_owned();
        let (b3d, tilt_limited) = limit_tilt(&f_w, c.max_tilt_rad);
        let att: UnitQuaternion<f64> = attitude_from_thrust_dir(&b3d, sp.yaw_rad);
        let r_f = state.att_w_flu * Vector3::z();
        let (thrust_n, saturation) =
            Saturation::clamp(f_w.dot(&r_f), c.thrust_min_n, c.thrust_max_n);
        let mass = self.model.total_mass_kg();
        let out = PositionOutput {
            att_w_flu: att,
            thrust_n,
            thrust_norm: self.thrust.normalised(thrust_n),
            b3d_w: b3d,
            mass_est_kg: mass,
            fbar_m_s2: thrust_n / mass,
            s_m_s: (e_dot + e).dot(&r_f),
            w_hat_m_s2: 0.0,
            e1_w_m: e,
            e2_w_m_s: e_dot,
            tilt_limited,
            saturation,
        };
        let ok_out = out.att_w_flu.coords.iter().all(|x| x.is_finite())
            && out.thrust_n.is_finite()
            && out.thrust_norm.is_finite()
            && finite(&out.b3d_w)
            && terms.tau_gen.iter().all(|x| x.is_finite());
        if !ok_out {
            return Err(ControlError::NonFiniteOutput("computed-torque setpoint"));
        }
        // Commit only after a finite result: an error leaves the state untouched.
        self.t_s = t;
        self.prev_eta_rate = Some(eta_rate);
        // Integrate only while the thrust is not saturated (anti-windup).
        if saturation == Saturation::None {
            self.integral = integral;
        }
        self.last = Some(terms);
        Ok(out)
    }

    /// Ticks refused since construction.
    pub fn error_count(&self) -> u64 {
        self.errors
    }
}

impl PositionController for ComputedTorque {
    fn name(&self) -> &str {
        NAME
    }

    fn update(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        let r = self.step(state, sp, dt_s);
        osprey::control::counted(&mut self.errors, r)
    }

    fn mass_estimate_kg(&self) -> Option<f64> {
        Some(self.model.total_mass_kg())
    }

    fn reset(&mut self) {
        self.t_s = 0.0;
        self.integral = Vector3::zeros();
        self.prev_eta_rate = None;
        self.last = None;
    }
}

/// The computed-torque controller for `scenario`'s vehicle and arm reference, with the
/// limits and thrust model of `cfg` (the config of [`crate::fast::companion_config`]).
pub fn for_scenario(
    scenario: &crate::fast::Scenario,
    cfg: &Config,
) -> Result<ComputedTorque, crate::fast::FastError> {
    let params = scenario.vehicle_params()?;
    let arm = scenario.arm.clone();
    ComputedTorque::new(
        &params,
        ComputedTorqueConfig::from_config(cfg),
        Arc::new(move |t| arm.reference(t)),
    )
    .map_err(|e| crate::fast::FastError::Setup {
        scenario: scenario.name.clone(),
        message: e.to_string(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::ARM_DOWN_RAD;

    fn hanging() -> ComputedTorque {
        ComputedTorque::new(
            &VehicleParams::default(),
            ComputedTorqueConfig::from_config(&Config::default()),
            Arc::new(|_| ([ARM_DOWN_RAD, 0.0], [0.0; 2])),
        )
        .unwrap()
    }

    #[test]
    fn given_hover_at_the_setpoint_then_the_thrust_holds_the_whole_vehicles_weight() {
        // Given the vehicle level at rest on its setpoint, arm hanging
        let mut ct = hanging();
        let state = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
        let sp = PositionSetpoint::hold(Vector3::new(0.0, 0.0, 1.0), 0.0);
        // When one tick runs
        let out = ct.update(&state, &sp, 1.0 / 120.0).unwrap();
        // Then the thrust is m_total g from G(q) and the setpoint is level
        let m = VehicleParams::default().total_mass_kg();
        assert!(
            (out.thrust_n - m * 9.80665).abs() < 1e-6,
            "{}",
            out.thrust_n
        );
        assert!(out.att_w_flu.angle() < 1e-9);
        // and the model terms are those of the plant's model
        let t = ct.last_terms().unwrap();
        assert!((t.m[(0, 0)] - m).abs() < 1e-12);
        assert!(t.coriolis.norm() < 1e-12);
    }

    #[test]
    fn given_the_arm_held_forward_then_gravity_asks_for_a_pitch_torque() {
        // Given the arm held straight forward: its weight acts ahead of the body origin
        let mut ct = ComputedTorque::new(
            &VehicleParams::default(),
            ComputedTorqueConfig::from_config(&Config::default()),
            Arc::new(|_| ([0.0, 0.0], [0.0; 2])),
        )
        .unwrap();
        let state = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
        let sp = PositionSetpoint::hold(Vector3::new(0.0, 0.0, 1.0), 0.0);
        ct.update(&state, &sp, 1.0 / 120.0).unwrap();
        // Then the rotational rows of τ_gen hold it: a torque about body y, nose-up (−y in
        // FLU pitches the nose up against an arm that pulls it down)
        let (tq, tj) = ct.last_torques().unwrap();
        assert!(tq.y.abs() > 0.01, "{tq:?}");
        assert!(tq.x.abs() < 1e-9 && tq.z.abs() < 1e-9, "{tq:?}");
        // and joint 1 must hold the arm up
        assert!(tj[0].abs() > 0.01, "{tj:?}");
    }

    #[test]
    fn given_a_non_finite_state_then_the_tick_is_refused_and_counted() {
        let mut ct = hanging();
        let mut state = VehicleState::at_rest(Vector3::new(0.0, 0.0, 1.0));
        state.vel_w_m_s.x = f64::NAN;
        let sp = PositionSetpoint::hold(Vector3::new(0.0, 0.0, 1.0), 0.0);
        assert!(matches!(
            ct.update(&state, &sp, 0.01),
            Err(ControlError::NonFiniteInput(_))
        ));
        assert!(ct.update(&state, &sp, 0.0).is_err());
        assert_eq!(ct.error_count(), 2);
        assert!(ct.last_terms().is_none());
    }

    #[test]
    fn given_the_paper_lemniscate_when_flown_in_the_fast_sitl_then_computed_torque_tracks_it() {
        // Given the paper's scenario, shortened to the take-off and the first 20 s of the
        // figure with the arm swinging (before the payload at 35 s)
        let mut s = crate::fast::Scenario::load("paper-lemniscate").unwrap();
        s.duration_s = 25.0;
        let cfg =
            crate::fast::companion_config(&s, &Config::default(), Default::default()).unwrap();
        let ct = for_scenario(&s, &cfg).unwrap();
        // When the coupled controller flies it through the companion's tick
        let f = crate::fast::run(&s, &cfg, Box::new(ct), &Default::default()).unwrap();
        // Then it flies: no crash, no failsafe, and it tracks the figure to a few cm
        // (measured: 8 mm RMS, 13 mm max: it is given the exact model)
        let c = &f.card;
        eprintln!(
            "computed-torque: pos_rms {:.4} m max {:.4} m att_rms {:.4}",
            c.pos_rms_m, c.pos_max_m, c.att_rms_rad
        );
        assert_eq!(c.controller, NAME);
        assert!(!c.crashed, "{c:?}");
        assert!(c.failsafes.is_empty(), "{:?}", c.failsafes);
        assert!(c.pos_rms_m < 0.03, "pos rms {} m", c.pos_rms_m);
        assert!(c.pos_max_m < 0.08, "pos max {} m", c.pos_max_m);
        assert!(c.setpoints_tx > 2000, "{}", c.setpoints_tx);
    }
}

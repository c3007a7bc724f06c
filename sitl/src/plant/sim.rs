//! [`Plant`]: the stateful simulator around the pure [`Model`].
//!
//! `step(input, dt)` validates everything first, integrates into a copy, and commits only
//! if every sub-step succeeded: on any error the state, time, wind and contact mode are
//! exactly what they were.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector2, Vector3};

use super::contact::{self, Contact, Touchdown};
use super::dynamics::{IDX_JOINT, IDX_RATE, IDX_VEL, Vector8, solve_spd};
use super::error::PlantError;
use super::integrator::{self, StepContext};
use super::model::{ArmBodyKin, Model};
use super::params::{EnvironmentParams, PayloadParams, VehicleParams};
use super::rotors;
use super::state::{PlantInput, PlantState, check_groups};
use super::wind::Wind;

/// A payload let go by [`Plant::release_payload`], with its motion at release.
#[derive(Debug, Clone, PartialEq)]
pub struct ReleasedPayload {
    /// What was released.
    pub params: PayloadParams,
    /// Position, world frame, m.
    pub pos_w_m: Vector3<f64>,
    /// Velocity, world frame, m/s.
    pub vel_w_m_s: Vector3<f64>,
    /// Angular velocity, world frame, rad/s.
    pub rate_w_rad_s: Vector3<f64>,
    /// Orientation (payload frame = link-2 frame → world).
    pub att_w: UnitQuaternion<f64>,
}

/// The coupled quadrotor + arm plant.
#[derive(Debug, Clone)]
pub struct Plant {
    params: VehicleParams,
    env: EnvironmentParams,
    base_model: Model,
    model: Model,
    payload: Option<PayloadParams>,
    state: PlantState,
    contact: Contact,
    wind: Wind,
    time_s: f64,
    last_touchdown: Option<Touchdown>,
    /// The fastest touchdown so far (a landing may settle with a second, slower one: a limp
    /// arm's swing lifting a foot for a step), and how many there were.
    hardest_touchdown: Option<Touchdown>,
    touchdowns: u64,
    /// Fault injection (wire SITL's fault schedule): wind added to the modelled wind, and
    /// the rotors' k_F, k_M as built (a thrust loss scales the live ones from these).
    wind_extra_w_m_s: Vector3<f64>,
    rotors_nominal: crate::plant::RotorParams,
    /// 1 − a thrust loss present from the start (a scenario's `plant.thrust_loss`); fault
    /// scales multiply it.
    thrust_base: f64,
}

impl Plant {
    /// A plant resting on the ground (or, with the ground disabled, at rest at the origin),
    /// level, arm hanging down, motors stopped.
    pub fn new(params: VehicleParams, env: EnvironmentParams) -> Result<Self, PlantError> {
        params.validate()?;
        env.validate()?;
        let model = Model::from_params(&params);
        let (state, contact) = if env.ground_enabled {
            let z = env.ground_height_m + params.gear.height_m;
            (
                PlantState::at_rest(Vector3::new(0.0, 0.0, z)),
                Contact::Grounded,
            )
        } else {
            (PlantState::at_rest(Vector3::zeros()), Contact::Airborne)
        };
        Ok(Self {
            wind: Wind::new(&env.wind),
            wind_extra_w_m_s: Vector3::zeros(),
            rotors_nominal: params.rotors.clone(),
            thrust_base: 1.0,
            params,
            env,
            base_model: model.clone(),
            model,
            payload: None,
            state,
            contact,
            time_s: 0.0,
            last_touchdown: None,
            hardest_touchdown: None,
            touchdowns: 0,
        })
    }

    /// A plant in free flight at `state` (see [`Plant::set_state`]).
    pub fn with_state(
        params: VehicleParams,
        env: EnvironmentParams,
        state: PlantState,
    ) -> Result<Self, PlantError> {
        let mut p = Self::new(params, env)?;
        p.set_state(state)?;
        Ok(p)
    }

    /// Replace the state (airborne; the next step lands it if its feet are in the ground).
    /// The quaternion is renormalised; non-finite components are refused.
    pub fn set_state(&mut self, mut state: PlantState) -> Result<(), PlantError> {
        state.check_finite()?;
        let q = *state.att_bw.quaternion();
        let norm = q.norm();
        // state.check_finite() ran first, so the norm is finite here.
        if norm <= 1e-6 {
            return Err(PlantError::InvalidQuaternion { norm });
        }
        state.att_bw = UnitQuaternion::new_normalize(q);
        self.state = state;
        self.contact = Contact::Airborne;
        Ok(())
    }

    /// Current state.
    pub fn state(&self) -> &PlantState {
        &self.state
    }

    /// Current contact mode.
    pub fn contact(&self) -> Contact {
        self.contact
    }

    /// The last touchdown, if any.
    pub fn last_touchdown(&self) -> Option<Touchdown> {
        self.last_touchdown
    }

    /// The fastest touchdown so far, if any.
    pub fn hardest_touchdown(&self) -> Option<Touchdown> {
        self.hardest_touchdown
    }

    /// Touchdowns so far.
    pub fn touchdown_count(&self) -> u64 {
        self.touchdowns
    }

    /// Simulated time, s.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// The rigid-body model in use (includes a held payload): M(q), bias, energies.
    pub fn model(&self) -> &Model {
        &self.model
    }

    /// Vehicle parameters.
    pub fn params(&self) -> &VehicleParams {
        &self.params
    }

    /// Environment parameters.
    pub fn env(&self) -> &EnvironmentParams {
        &self.env
    }

    /// The held payload, if any.
    pub fn payload(&self) -> Option<&PayloadParams> {
        self.payload.as_ref()
    }

    /// Wind velocity now (mean + gust), world frame, m/s.
    pub fn wind_w_m_s(&self) -> Vector3<f64> {
        self.wind.velocity_w_m_s() + self.wind_extra_w_m_s
    }

    /// Fault injection: a wind (world frame, m/s) added to the modelled wind from now on
    /// (zero removes it). A gust the scenario did not plan for.
    pub fn set_wind_extra_w_m_s(&mut self, w: Vector3<f64>) {
        if w.iter().all(|c| c.is_finite()) {
            self.wind_extra_w_m_s = w;
        }
    }

    /// Fault injection: every rotor's thrust and drag torque at a given speed scaled by
    /// `scale` (0.85 = a 15 % thrust loss, as a sagging battery gives; 1 restores it). The
    /// autopilot's mixer is not told, as it is not on a real vehicle.
    pub fn set_rotor_thrust_scale(&mut self, scale: f64) {
        if scale.is_finite() && scale > 0.0 && scale <= 1.0 {
            self.params.rotors.k_f = self.rotors_nominal.k_f * scale * self.thrust_base;
            self.params.rotors.k_m = self.rotors_nominal.k_m * scale * self.thrust_base;
        }
    }

    /// A thrust loss the vehicle has from the start (worn props, a sagging battery: a
    /// scenario's `plant.thrust_loss`, in [0, 0.5]; anything else is ignored): every rotor's
    /// k_F, k_M × (1 − loss), under any later [`Self::set_rotor_thrust_scale`].
    pub fn set_rotor_thrust_loss(&mut self, loss: f64) {
        if loss.is_finite() && (0.0..=0.5).contains(&loss) {
            self.thrust_base = 1.0 - loss;
            self.set_rotor_thrust_scale(1.0);
        }
    }

    /// Total mass now (with any payload), kg.
    pub fn total_mass_kg(&self) -> f64 {
        self.model.total_mass_kg()
    }

    /// End-effector position in the world frame, m.
    pub fn end_effector_w(&self) -> Vector3<f64> {
        let s = &self.state;
        s.pos_w_m + s.att_bw * self.model.end_effector_b(&s.eta_rad)
    }

    /// Kinetic + potential energy, J.
    pub fn energy_j(&self) -> f64 {
        let q = self.state.configuration();
        self.model.kinetic_energy(&q, &self.state.nu())
            + self.model.potential_energy(&q, self.env.gravity_m_s2)
    }

    /// Total linear momentum, world frame, kg·m/s.
    pub fn linear_momentum_w(&self) -> Vector3<f64> {
        self.model
            .linear_momentum_w(&self.state.configuration(), &self.state.nu())
    }

    /// Total angular momentum about the world origin, world frame, kg·m²/s.
    pub fn angular_momentum_w(&self) -> Vector3<f64> {
        self.model
            .angular_momentum_w(&self.state.configuration(), &self.state.nu())
    }

    fn context<'a>(&'a self, input: &PlantInput, grounded: bool) -> StepContext<'a> {
        StepContext {
            model: &self.model,
            params: &self.params,
            gravity_m_s2: self.env.gravity_m_s2,
            motor_cmd: rotors::saturate(&self.params.rotors, &input.motor_cmd_rad_s),
            joint_torque: Vector2::from(input.joint_torque_nm),
            wind_w: self.wind.velocity_w_m_s() + self.wind_extra_w_m_s,
            grounded,
        }
    }

    /// ν̇ = [ζ̈_W, ω̇_B, η̈] at the current state under `input` (zero base rows when grounded).
    pub fn accelerations(&self, input: &PlantInput) -> Result<Vector8, PlantError> {
        input.check_finite()?;
        let ctx = self.context(input, self.contact == Contact::Grounded);
        integrator::accelerations(&ctx, &integrator::pack(&self.state))
    }

    /// Advance by `dt_s` (split into equal sub-steps of at most `env.max_step_s`).
    pub fn step(&mut self, input: &PlantInput, dt_s: f64) -> Result<(), PlantError> {
        if !(dt_s.is_finite() && dt_s > 0.0 && dt_s <= 1.0) {
            return Err(PlantError::InvalidTimeStep { dt_s });
        }
        input.check_finite()?;
        let n = (dt_s / self.env.max_step_s - 1e-9).ceil().max(1.0) as usize;
        let h = dt_s / n as f64;

        let mut state = self.state;
        let mut contact = self.contact;
        let mut wind = self.wind.clone();
        let mut touchdown = self.last_touchdown;
        let (mut hardest, mut n_touchdowns) = (self.hardest_touchdown, self.touchdowns);
        let mut t = self.time_s;
        let mut ctx = self.context(input, contact == Contact::Grounded);
        let mut x = integrator::X::zeros();
        for _ in 0..n {
            ctx.wind_w = wind.velocity_w_m_s() + self.wind_extra_w_m_s;
            if contact == Contact::Grounded {
                ctx.grounded = true;
                if contact::ground_reaction_n(&ctx, &state)? <= 0.0 {
                    contact = Contact::Airborne;
                }
            }
            ctx.grounded = contact == Contact::Grounded;
            integrator::rk4(&ctx, &integrator::pack(&state), h, &mut x)?;
            state = integrator::unpack(&x)?;
            t += h;
            if self.env.ground_enabled && contact == Contact::Airborne {
                if let Some(td) = contact::resolve_airborne(
                    &self.model,
                    &self.params.gear,
                    self.env.ground_height_m,
                    &mut state,
                    t,
                )? {
                    contact = Contact::Grounded;
                    touchdown = Some(td);
                    n_touchdowns += 1;
                    if hardest.is_none_or(|h: Touchdown| td.speed_m_s > h.speed_m_s) {
                        hardest = Some(td);
                    }
                }
            }
            wind.advance(h);
        }
        self.state = state;
        self.contact = contact;
        self.wind = wind;
        self.last_touchdown = touchdown;
        self.hardest_touchdown = hardest;
        self.touchdowns = n_touchdowns;
        self.time_s = t;
        Ok(())
    }

    /// Kinematics of the held payload (index 2 of the arm bodies) at the current state.
    fn payload_kin(&self, model: &Model) -> ArmBodyKin {
        let mut kin = [ArmBodyKin::ZERO; 3];
        model.arm_kinematics(&self.state.eta_rad, &mut kin);
        kin[2]
    }

    /// Grab `payload`, moving at `vel_w_m_s` / `rate_w_rad_s` (world) just before, at the end
    /// effector. Perfectly inelastic capture: total linear and angular momentum of vehicle +
    /// payload are conserved (`M⁺ν⁺ = M⁻ν⁻ + Jₚᵀ pₚ`); when grounded the ground absorbs the
    /// base part and only the joint momentum is kept. The payload's frame is taken to be
    /// link 2's at the moment of capture.
    pub fn attach_payload(
        &mut self,
        payload: &PayloadParams,
        vel_w_m_s: &Vector3<f64>,
        rate_w_rad_s: &Vector3<f64>,
    ) -> Result<(), PlantError> {
        if self.payload.is_some() {
            return Err(PlantError::PayloadAlreadyAttached);
        }
        payload.validate()?;
        check_groups(&[
            ("payload.vel_w_m_s", vel_w_m_s.as_slice()),
            ("payload.rate_w_rad_s", rate_w_rad_s.as_slice()),
        ])?;
        let new_model = self.base_model.with_payload(payload);
        let s = &self.state;
        let zero3 = Vector3::zeros();
        let old = self
            .model
            .body_terms(&s.eta_rad, &zero3, &Vector2::zeros(), &zero3);
        let new = new_model.body_terms(&s.eta_rad, &zero3, &Vector2::zeros(), &zero3);

        let mut nu_b = s.nu();
        nu_b.fixed_rows_mut::<3>(IDX_VEL)
            .copy_from(&s.att_bw.inverse_transform_vector(&s.vel_w_m_s));
        // Payload momentum as a generalised momentum: Jvᵀ m v + Jωᵀ I ω (body axes).
        let k = self.payload_kin(&new_model);
        let f = k.mass * s.att_bw.inverse_transform_vector(vel_w_m_s);
        let tq = k.inertia_b * s.att_bw.inverse_transform_vector(rate_w_rad_s);
        let mut p_payload = Vector8::zeros();
        p_payload.fixed_rows_mut::<3>(IDX_VEL).copy_from(&f);
        p_payload
            .fixed_rows_mut::<3>(IDX_RATE)
            .copy_from(&(k.r.cross(&f) + tq));
        p_payload
            .fixed_rows_mut::<2>(IDX_JOINT)
            .copy_from(&(k.d.transpose() * f - k.sel * tq.y));
        let p = old.m * nu_b + p_payload;

        let mut next = *s;
        if self.contact == Contact::Grounded {
            next.eta_rate_rad_s = integrator::solve_joint_rows(&new.m, &p)?;
        } else {
            let nu_new = solve_spd(new.m, &p)?;
            next.set_nu(&nu_new);
            next.vel_w_m_s = s.att_bw * nu_new.fixed_rows::<3>(IDX_VEL).into_owned();
        }
        next.check_finite()?;
        self.state = next;
        self.model = new_model;
        self.payload = Some(payload.clone());
        Ok(())
    }

    /// Let go of the payload (no impulse: the vehicle's velocities are unchanged, the
    /// payload leaves with the end effector's motion). `None` if nothing was held.
    pub fn release_payload(&mut self) -> Option<ReleasedPayload> {
        let params = self.payload.take()?;
        let s = &self.state;
        let k = self.payload_kin(&self.model);
        let rot: Matrix3<f64> = s.att_bw.to_rotation_matrix().into_inner();
        let v_b = s.rate_b_rad_s.cross(&k.r) + k.d * s.eta_rate_rad_s;
        let omega_b = s.rate_b_rad_s - k.sel.dot(&s.eta_rate_rad_s) * Vector3::y();
        let link = self.model.link_rotation_b(2, &s.eta_rad);
        let released = ReleasedPayload {
            params,
            pos_w_m: s.pos_w_m + rot * k.r,
            vel_w_m_s: s.vel_w_m_s + rot * v_b,
            rate_w_rad_s: rot * omega_b,
            att_w: s.att_bw
                * UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(link)),
        };
        self.model = self.base_model.clone();
        Some(released)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_thrust_loss_from_the_start_stays_under_later_fault_scales_and_nonsense_is_ignored() {
        let mut p = Plant::new(VehicleParams::default(), EnvironmentParams::default()).unwrap();
        let k0 = p.params().rotors.k_f;
        p.set_rotor_thrust_loss(0.1);
        assert!((p.params().rotors.k_f - 0.9 * k0).abs() < 1e-15);
        p.set_rotor_thrust_scale(0.5);
        assert!((p.params().rotors.k_f - 0.45 * k0).abs() < 1e-15);
        p.set_rotor_thrust_scale(1.0);
        assert!((p.params().rotors.k_f - 0.9 * k0).abs() < 1e-15);
        for bad in [f64::NAN, -0.1, 0.6] {
            p.set_rotor_thrust_loss(bad);
            assert!((p.params().rotors.k_f - 0.9 * k0).abs() < 1e-15, "{bad}");
        }
    }
}

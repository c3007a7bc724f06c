//! Test-local helpers: a point-mass vehicle with a first-order attitude response (the
//! coupled plant comes later, in sitl/), and a small seeded Gaussian generator.
#![allow(dead_code)]

use nalgebra::{UnitQuaternion, Vector3};
use osprey::control::{GRAVITY_M_S2, VehicleState};

/// m ζ̈ = F R μ3 − m g μ3 + m w R μ3 (w: disturbance along thrust, eq. 8); the attitude
/// follows its setpoint as a first-order lag with time constant `tau_att_s`.
pub struct PointMass {
    pub mass_kg: f64,
    pub tau_att_s: f64,
    pub pos: Vector3<f64>,
    pub vel: Vector3<f64>,
    pub att: UnitQuaternion<f64>,
    /// Body rate implied by the last attitude step, FLU.
    pub rate: Vector3<f64>,
    /// ω_ζ of eq. (8), m/s² along the thrust axis.
    pub w_thrust_m_s2: f64,
    /// The ground at z = 0: the vehicle cannot sink below it.
    pub ground: bool,
}

impl PointMass {
    pub fn new(mass_kg: f64, pos: Vector3<f64>) -> Self {
        Self {
            mass_kg,
            tau_att_s: 0.05,
            pos,
            vel: Vector3::zeros(),
            att: UnitQuaternion::identity(),
            rate: Vector3::zeros(),
            w_thrust_m_s2: 0.0,
            ground: false,
        }
    }

    pub fn step(&mut self, att_sp: &UnitQuaternion<f64>, thrust_n: f64, dt: f64) {
        let prev = self.att;
        let k = (dt / self.tau_att_s).min(1.0);
        self.att = self.att.slerp(att_sp, k);
        self.rate = (prev.inverse() * self.att).scaled_axis() / dt;
        let r_f = self.att * Vector3::z();
        let acc =
            (thrust_n / self.mass_kg + self.w_thrust_m_s2) * r_f - GRAVITY_M_S2 * Vector3::z();
        self.vel += acc * dt;
        self.pos += self.vel * dt;
        if self.ground && self.pos.z < 0.0 {
            self.pos.z = 0.0;
            self.vel = Vector3::zeros();
        }
    }

    pub fn state(&self) -> VehicleState {
        VehicleState {
            pos_w_m: self.pos,
            vel_w_m_s: self.vel,
            att_w_flu: self.att,
            rate_b_rad_s: self.rate,
        }
    }
}

/// Deterministic Gaussian noise from the project's one seeded generator.
pub struct Gauss(osprey::rng::Rng);

impl Gauss {
    pub fn new(seed: u64) -> Self {
        Self(osprey::rng::Rng::new(seed))
    }

    pub fn normal(&mut self) -> f64 {
        self.0.gaussian()
    }

    pub fn vec3(&mut self, sigma: f64) -> Vector3<f64> {
        Vector3::new(self.normal(), self.normal(), self.normal()) * sigma
    }
}

pub fn rms(xs: &[f64]) -> f64 {
    (xs.iter().map(|x| x * x).sum::<f64>() / xs.len().max(1) as f64).sqrt()
}

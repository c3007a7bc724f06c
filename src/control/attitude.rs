//! The adaptive/robust attitude law, paper eqs. (21)–(22), (24)–(26), (28)–(29), (31).
//!
//! Per axis j ∈ {φ, θ, ψ} (the paper's z-x-y angles, eq. 1), with a the angle, `a_d` its
//! setpoint, and the error pair (e3, e4), (e5, e6), (e7, e8) of (20)–(22):
//!
//! ```text
//! e = a − a_d (wrapped to (−π, π]),  ė = ȧ − ȧ_d,  s = ė + c_a e
//! τ̄ = −e − c_b s + ä_d − c_a ė − Θ̂ r − ω̂            (24)–(26)
//! τ = Î τ̄                                             (19)
//! Î' = Proj(−ρ_I s τ̄),  Î ∈ [I_min, I_max], I_min > 0  (28)
//! Θ̂' = Proj(ρ_Θ s r),   Θ̂ ∈ [−Θ_max, Θ_max]           (29)
//! ω̂ = ω0 + δω(s)                                       (31)
//! ```
//!
//! with the regressor r = θ̇ψ̇ (roll), φ̇ψ̇ (pitch), φ̇θ̇ (yaw) of the decoupled model (18).
//!
//! **Deviation: the Θ regressor.** (29) is printed as `Θ̂φ' = ρφ e4 ψ̇` (one rate). The
//! cancellation in (42)–(43) needs the term that multiplies Θφ in (18), θ̇ψ̇; with a single
//! rate the Θ̃ terms of V̇ do not cancel. We use the product (the printed (7) also swaps a
//! rate against (18): the paper's typesetting, not its proof, is off).
//!
//! **Bounds.** Î is bounded below by a positive I_min: at Î = 0 the law would command no
//! torque at all, and the estimate must stay physical. |Θ| ≤ 1 always holds for a rigid body
//! (Θφ = (Iy − Iz)/Ix and the triangle inequality of principal inertias), so Θ_max = 1 is the
//! natural bound.
//!
//! **Output.** The paper's model (18) treats τ as acting on the Euler angles directly, under
//! its small-angle assumption (Ω ≈ Euler rates); we output τ as body-frame torques (FLU), which
//! is the same thing to first order. Body rates are turned into Euler rates exactly
//! ([`EulerZxy::rates_from_body_rates`]), so the errors are those of the paper's coordinates.

use std::f64::consts::PI;

use nalgebra::{UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

use super::projection::{Projection, ProjectionKind};
use super::robust::RobustGains;
use super::{ControlError, check_dt, finite_quat, finite3};
use crate::frames::EulerZxy;

/// Gains and bounds of the three axes, in the order (roll φ, pitch θ, yaw ψ).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AttitudeGains {
    /// c3, c5, c7, 1/s.
    pub c_angle_per_s: [f64; 3],
    /// c4, c6, c8, 1/s.
    pub c_rate_per_s: [f64; 3],
    /// ρx, ρy, ρz of (28).
    pub rho_inertia: [f64; 3],
    /// ρφ, ρθ, ρψ of (29).
    pub rho_theta: [f64; 3],
    /// Î(0), kg·m².
    pub inertia_initial_kg_m2: [f64; 3],
    /// Lower bounds of Î, kg·m² (> 0).
    pub inertia_min_kg_m2: [f64; 3],
    pub inertia_max_kg_m2: [f64; 3],
    /// Θ̂(0).
    pub theta_initial: [f64; 3],
    /// |Θ̂| ≤ theta_max (1 is the rigid-body limit).
    pub theta_max: f64,
    pub projection: ProjectionKind,
    /// Band of the smooth projection as a fraction of each interval's width (≤ 0.5).
    pub projection_band_frac: f64,
    /// Robust terms (31), rad/s² and rad/s.
    pub robust: [RobustGains; 3],
}

impl Default for AttitudeGains {
    /// The paper's Sec. IV-A1 gains (c3..c8, ρx..ρψ, Î(0) = 0.001 kg·m², ε = 3, d = 0.01), with
    /// bounds Î ∈ [1e-4, 0.1] kg·m² and |Θ̂| ≤ 1, which the paper does not state.
    fn default() -> Self {
        Self {
            c_angle_per_s: [18.92, 18.2, 18.4],
            c_rate_per_s: [15.1, 17.5, 11.1],
            rho_inertia: [0.55, 1.1, 1.5],
            rho_theta: [5.3, 4.2, 3.4],
            inertia_initial_kg_m2: [0.001; 3],
            inertia_min_kg_m2: [1e-4; 3],
            inertia_max_kg_m2: [0.1; 3],
            theta_initial: [0.0; 3],
            theta_max: 1.0,
            projection: ProjectionKind::Discontinuous,
            projection_band_frac: 0.1,
            robust: [RobustGains::PAPER; 3],
        }
    }
}

/// Desired z-x-y angles with their first and second derivatives.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeSetpoint {
    pub angles: EulerZxy,
    /// φ̇d, θ̇d, ψ̇d, rad/s.
    pub rates_rad_s: Vector3<f64>,
    /// φ̈d, θ̈d, ψ̈d, rad/s².
    pub acc_rad_s2: Vector3<f64>,
}

impl AttitudeSetpoint {
    /// Hold an attitude (zero desired rates and accelerations).
    pub fn hold(q_w_flu: &UnitQuaternion<f64>) -> Self {
        Self {
            angles: EulerZxy::from_quaternion(q_w_flu),
            rates_rad_s: Vector3::zeros(),
            acc_rad_s2: Vector3::zeros(),
        }
    }
}

/// One step's torque and internals, axes in (roll, pitch, yaw) order.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeOutput {
    /// τ = Î τ̄, body FLU, N·m.
    pub torque_b_n_m: Vector3<f64>,
    /// τ̄, rad/s².
    pub tau_bar_rad_s2: Vector3<f64>,
    /// (e3, e5, e7), rad.
    pub angle_err_rad: Vector3<f64>,
    /// (e4, e6, e8) = s_j, rad/s.
    pub s_rad_s: Vector3<f64>,
    /// ω̂_j, rad/s².
    pub w_hat_rad_s2: Vector3<f64>,
    /// Î used in this step, kg·m².
    pub inertia_est_kg_m2: Vector3<f64>,
    /// Θ̂ used in this step.
    pub theta_est: Vector3<f64>,
}

/// One axis' results of a step, before they are committed.
#[derive(Debug, Clone, Copy, Default)]
struct AxisStep {
    e: f64,
    s: f64,
    w_hat: f64,
    tau_bar: f64,
    torque: f64,
    i_next: f64,
    t_next: f64,
}

#[derive(Debug, Clone)]
struct Axis {
    c_a: f64,
    c_b: f64,
    rho_i: f64,
    rho_t: f64,
    inertia: Projection,
    theta: Projection,
    robust: RobustGains,
    i_hat: f64,
    t_hat: f64,
}

/// The attitude law and its adaptive state (Î, Θ̂ per axis, and the time of ε(t)).
#[derive(Debug, Clone)]
pub struct AttitudeLaw {
    axes: [Axis; 3],
    gains: AttitudeGains,
    t_s: f64,
    errors: u64,
}

impl AttitudeLaw {
    pub fn new(g: &AttitudeGains) -> Result<Self, ControlError> {
        let bad = |what: String| Err(ControlError::InvalidGains(what));
        let mut axes = Vec::with_capacity(3);
        for j in 0..3 {
            let name = ["roll", "pitch", "yaw"][j];
            let pos = |x: f64| x.is_finite() && x > 0.0;
            let nonneg = |x: f64| x.is_finite() && x >= 0.0;
            if !(pos(g.c_angle_per_s[j]) && pos(g.c_rate_per_s[j])) {
                return bad(format!("{name}: c gains must be finite and > 0"));
            }
            if !(nonneg(g.rho_inertia[j]) && nonneg(g.rho_theta[j])) {
                return bad(format!("{name}: ρ gains must be finite and ≥ 0"));
            }
            if !pos(g.inertia_min_kg_m2[j]) {
                return bad(format!("{name}: inertia lower bound must be > 0"));
            }
            if !g.robust[j].is_valid() {
                return bad(format!("{name}: robust gains"));
            }
            let band = |lo: f64, hi: f64| g.projection_band_frac * (hi - lo);
            let (ilo, ihi) = (g.inertia_min_kg_m2[j], g.inertia_max_kg_m2[j]);
            let Some(inertia) = Projection::new(ilo, ihi, g.projection, band(ilo, ihi)) else {
                return bad(format!("{name}: inertia bounds or projection band"));
            };
            let tm = g.theta_max;
            let Some(theta) = Projection::new(-tm, tm, g.projection, band(-tm, tm)) else {
                return bad(format!("{name}: theta_max or projection band"));
            };
            if !inertia.contains(g.inertia_initial_kg_m2[j]) || !theta.contains(g.theta_initial[j])
            {
                return bad(format!("{name}: initial estimate outside its bounds"));
            }
            axes.push(Axis {
                c_a: g.c_angle_per_s[j],
                c_b: g.c_rate_per_s[j],
                rho_i: g.rho_inertia[j],
                rho_t: g.rho_theta[j],
                inertia,
                theta,
                robust: g.robust[j],
                i_hat: g.inertia_initial_kg_m2[j],
                t_hat: g.theta_initial[j],
            });
        }
        let axes: [Axis; 3] = axes
            .try_into()
            .map_err(|_| ControlError::InvalidGains("three axes".into()))?;
        Ok(Self {
            axes,
            gains: g.clone(),
            t_s: 0.0,
            errors: 0,
        })
    }

    /// Î, kg·m² (roll, pitch, yaw).
    pub fn inertia_estimate_kg_m2(&self) -> Vector3<f64> {
        Vector3::new(self.axes[0].i_hat, self.axes[1].i_hat, self.axes[2].i_hat)
    }

    /// Θ̂ (roll, pitch, yaw).
    pub fn theta_estimate(&self) -> Vector3<f64> {
        Vector3::new(self.axes[0].t_hat, self.axes[1].t_hat, self.axes[2].t_hat)
    }

    pub fn error_count(&self) -> u64 {
        self.errors
    }

    /// Back to the initial estimates and t = 0.
    pub fn reset(&mut self) {
        for (j, a) in self.axes.iter_mut().enumerate() {
            a.i_hat = self.gains.inertia_initial_kg_m2[j];
            a.t_hat = self.gains.theta_initial[j];
        }
        self.t_s = 0.0;
    }

    /// One step from the attitude quaternion and body rates (what the estimator gives).
    pub fn update(
        &mut self,
        att_w_flu: &UnitQuaternion<f64>,
        rate_b_rad_s: &Vector3<f64>,
        sp: &AttitudeSetpoint,
        dt_s: f64,
    ) -> Result<AttitudeOutput, ControlError> {
        let r = (|| {
            if !finite_quat(att_w_flu) {
                return Err(ControlError::NonFiniteInput("attitude"));
            }
            if !finite3(rate_b_rad_s) {
                return Err(ControlError::NonFiniteInput("body rates"));
            }
            let angles = EulerZxy::from_quaternion(att_w_flu);
            let rates = angles
                .rates_from_body_rates(*rate_b_rad_s)
                .ok_or(ControlError::OutOfDomain("roll at ±90°"))?;
            self.step(&angles, &rates, sp, dt_s)
        })();
        super::counted(&mut self.errors, r)
    }

    /// One step in the paper's coordinates: z-x-y angles and their rates (φ̇, θ̇, ψ̇).
    pub fn update_euler(
        &mut self,
        angles: &EulerZxy,
        rates_rad_s: &Vector3<f64>,
        sp: &AttitudeSetpoint,
        dt_s: f64,
    ) -> Result<AttitudeOutput, ControlError> {
        let r = self.step(angles, rates_rad_s, sp, dt_s);
        super::counted(&mut self.errors, r)
    }

    fn step(
        &mut self,
        angles: &EulerZxy,
        rates: &Vector3<f64>,
        sp: &AttitudeSetpoint,
        dt_s: f64,
    ) -> Result<AttitudeOutput, ControlError> {
        check_dt(dt_s)?;
        let a = Vector3::new(angles.roll_rad, angles.pitch_rad, angles.yaw_rad);
        let ad = Vector3::new(sp.angles.roll_rad, sp.angles.pitch_rad, sp.angles.yaw_rad);
        for (ok, what) in [
            (finite3(&a), "angles"),
            (finite3(rates), "angle rates"),
            (finite3(&ad), "setpoint angles"),
            (finite3(&sp.rates_rad_s), "setpoint rates"),
            (finite3(&sp.acc_rad_s2), "setpoint accelerations"),
        ] {
            if !ok {
                return Err(ControlError::NonFiniteInput(what));
            }
        }
        // Per axis: (angle, setpoint, rate, setpoint rate, setpoint acceleration, regressor),
        // the regressors of (18) being θ̇ψ̇, φ̇ψ̇, φ̇θ̇.
        let (r, rd, acc) = (rates, &sp.rates_rad_s, &sp.acc_rad_s2);
        let per_axis = [
            (
                angles.roll_rad,
                sp.angles.roll_rad,
                r.x,
                rd.x,
                acc.x,
                r.y * r.z,
            ),
            (
                angles.pitch_rad,
                sp.angles.pitch_rad,
                r.y,
                rd.y,
                acc.y,
                r.x * r.z,
            ),
            (
                angles.yaw_rad,
                sp.angles.yaw_rad,
                r.z,
                rd.z,
                acc.z,
                r.x * r.y,
            ),
        ];
        let mut res = [AxisStep::default(); 3];
        for ((ax, (a, a_d, a_dot, a_dot_d, a_ddot_d, reg)), out) in
            self.axes.iter().zip(per_axis).zip(res.iter_mut())
        {
            let e = wrap_pi(a - a_d);
            let e_dot = a_dot - a_dot_d;
            let s = e_dot + ax.c_a * e;
            let w_hat = ax.robust.estimate(s, self.t_s);
            let tau_bar = -e - ax.c_b * s + a_ddot_d - ax.c_a * e_dot - ax.t_hat * reg - w_hat;
            *out = AxisStep {
                e,
                s,
                w_hat,
                tau_bar,
                torque: ax.i_hat * tau_bar,
                i_next: ax.inertia.step(ax.i_hat, -ax.rho_i * s * tau_bar, dt_s),
                t_next: ax.theta.step(ax.t_hat, ax.rho_t * s * reg, dt_s),
            };
        }
        let v = |f: fn(&AxisStep) -> f64| Vector3::new(f(&res[0]), f(&res[1]), f(&res[2]));
        let out = AttitudeOutput {
            torque_b_n_m: v(|x| x.torque),
            tau_bar_rad_s2: v(|x| x.tau_bar),
            angle_err_rad: v(|x| x.e),
            s_rad_s: v(|x| x.s),
            w_hat_rad_s2: v(|x| x.w_hat),
            inertia_est_kg_m2: self.inertia_estimate_kg_m2(),
            theta_est: self.theta_estimate(),
        };
        let next_finite = res
            .iter()
            .all(|x| x.i_next.is_finite() && x.t_next.is_finite());
        if !(finite3(&out.torque_b_n_m) && finite3(&out.w_hat_rad_s2) && next_finite) {
            return Err(ControlError::NonFiniteOutput("attitude torque"));
        }
        for (ax, x) in self.axes.iter_mut().zip(&res) {
            ax.i_hat = x.i_next;
            ax.t_hat = x.t_next;
        }
        self.t_s += dt_s;
        Ok(out)
    }
}

/// Angle to (−π, π].
pub fn wrap_pi(a: f64) -> f64 {
    let w = (a + PI).rem_euclid(2.0 * PI) - PI;
    if w == -PI { PI } else { w }
}

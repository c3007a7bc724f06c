//! A PX4-style position cascade: the structure and default gains of PX4's `PositionControl`
//! (`_positionControl`, `_velocityControl`, `_accelerationControl`) and its hover-thrust
//! estimator ([`super::hover_thrust`]), written anew for the world frame z up. What a user
//! flies when they let the autopilot's own position controller do the work.
//!
//! # One step
//!
//! 1. **Position P** (MPC_XY_P, MPC_Z_P): `v_sp = v_ff + Kp (ζd − ζ)`. The horizontal part is
//!    limited to MPC_XY_VEL_MAX keeping the P part first and as much of the feed-forward as
//!    fits; the vertical part to [−MPC_Z_VEL_MAX_DN, MPC_Z_VEL_MAX_UP].
//! 2. **Velocity PID** (MPC_*_VEL_P/I/D_ACC): `a_sp = a_ff + Kp_v e_v + I − Kd_v v̇`, with
//!    `e_v = v_sp − v` and the derivative on the measurement. v̇ is the velocity differenced
//!    and low-passed at MPC_VELD_LP (the state carries no acceleration).
//! 3. **Acceleration → thrust vector.** Direction `normalise(a_x, a_y, g)` (PX4 with
//!    MPC_ACC_DECOUPLE: the vertical acceleration does not change the tilt), tilt limited to
//!    MPC_TILTMAX_AIR; collective `(a_z + g) Th/g / b3_z` in normalised thrust (Th = hover
//!    thrust, so hover thrust produces g), at least MPC_THR_MIN.
//! 4. **Limits with vertical priority** (MPC_THR_XY_MARG): the vertical component may use
//!    `√(thr_max² − min(‖T_xy‖, margin)²)`; the horizontal gets what is left of thr_max.
//!    The tilt limit survives this as long as `margin ≤ thr_max sin(max_tilt)` (validated).
//! 5. **Anti-windup.** Vertical: the integrator stops while the thrust sits at a limit and the
//!    error pushes further into it. Horizontal: tracking anti-windup (Rundqwist 1990),
//!    `e_v,xy −= (2/Kp_v,xy)(a_sp,xy − a_xy,limited)`. The vertical integral is kept within ±g.
//! 6. **Hover-thrust estimator** (MPC_USE_HTE): fused with the measured vertical acceleration
//!    and the previous step's vertical thrust (the one that produced it), above
//!    `hte.min_height_m`. When a *valid* estimate moves from Th to Th', the vertical integral
//!    moves by `−(Th' − Th) g/Th'` so the thrust does not jump (PX4 `updateHoverThrust`).
//!
//! The output thrust is the normalised collective `‖T‖` (0..1) and, through the thrust model,
//! newtons. The mass belief is the mass the hover thrust holds: `F(Th)/g`.
//!
//! Output conventions: `e1 = ζ − ζd`, `e2 = v − v_sp` (the velocity loop's error, sign as the
//! adaptive law's e2), `s = e2ᵀR_f`, ω̂ = 0, F̄ = F/m̂.

use nalgebra::{Vector2, Vector3};
use serde::{Deserialize, Serialize};

use super::hover_thrust::{HoverThrustConfig, HoverThrustEkf};
use crate::control::controller::PositionController;
use crate::control::position::{
    PositionOutput, PositionSetpoint, Saturation, attitude_from_thrust_dir, check_inputs,
    limit_tilt,
};
use crate::control::thrust_model::ThrustModel;
use crate::control::{ControlError, GRAVITY_M_S2, VehicleState, check_dt, finite_quat, finite3};

/// PX4's MPC_* parameters (defaults as PX4's), in SI units and normalised thrust.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Px4CascadeConfig {
    /// MPC_XY_P, 1/s (m/s per m).
    pub xy_p_per_s: f64,
    /// MPC_Z_P, 1/s.
    pub z_p_per_s: f64,
    /// MPC_XY_VEL_P_ACC, 1/s (m/s² per m/s).
    pub xy_vel_p_per_s: f64,
    /// MPC_XY_VEL_I_ACC, 1/s² (m/s² per m).
    pub xy_vel_i_per_s2: f64,
    /// MPC_XY_VEL_D_ACC, dimensionless (m/s² per m/s²).
    pub xy_vel_d: f64,
    /// MPC_Z_VEL_P_ACC, 1/s.
    pub z_vel_p_per_s: f64,
    /// MPC_Z_VEL_I_ACC, 1/s².
    pub z_vel_i_per_s2: f64,
    /// MPC_Z_VEL_D_ACC, dimensionless.
    pub z_vel_d: f64,
    /// MPC_XY_VEL_MAX, m/s.
    pub xy_vel_max_m_s: f64,
    /// MPC_Z_VEL_MAX_UP, m/s.
    pub z_vel_max_up_m_s: f64,
    /// MPC_Z_VEL_MAX_DN, m/s.
    pub z_vel_max_dn_m_s: f64,
    /// MPC_VELD_LP: cut-off of the velocity-derivative low-pass, Hz; 0 = unfiltered.
    pub vel_deriv_lp_hz: f64,
    /// MPC_TILTMAX_AIR, rad (PX4: 45°).
    pub max_tilt_rad: f64,
    /// MPC_THR_MIN, normalised.
    pub thr_min: f64,
    /// MPC_THR_MAX, normalised.
    pub thr_max: f64,
    /// MPC_THR_XY_MARG, normalised: horizontal thrust kept when the vertical saturates.
    pub thr_xy_margin: f64,
    /// MPC_THR_HOVER, normalised: the hover thrust before (or without) the estimator.
    pub thr_hover: f64,
    /// MPC_USE_HTE: adopt the hover-thrust estimate.
    pub use_hte: bool,
    pub hte: HoverThrustConfig,
    /// Collective thrust at normalised thrust 1, N (`control::thrust_model`).
    pub thrust_full_scale_n: f64,
    /// Thrust curve k: F = F_fs (k u² + (1 − k) u).
    pub thrust_curve: f64,
}

impl Default for Px4CascadeConfig {
    /// PX4's defaults on the project's vehicle's thrust model (as `PositionConfig::default`).
    fn default() -> Self {
        Self {
            xy_p_per_s: 0.95,
            z_p_per_s: 1.0,
            xy_vel_p_per_s: 1.8,
            xy_vel_i_per_s2: 0.4,
            xy_vel_d: 0.2,
            z_vel_p_per_s: 4.0,
            z_vel_i_per_s2: 2.0,
            z_vel_d: 0.0,
            xy_vel_max_m_s: 12.0,
            z_vel_max_up_m_s: 3.0,
            z_vel_max_dn_m_s: 1.5,
            vel_deriv_lp_hz: 5.0,
            max_tilt_rad: std::f64::consts::FRAC_PI_4,
            thr_min: 0.12,
            thr_max: 1.0,
            thr_xy_margin: 0.3,
            thr_hover: 0.5,
            use_hte: true,
            hte: HoverThrustConfig::default(),
            thrust_full_scale_n: 34.0,
            thrust_curve: 0.0,
        }
    }
}

impl Px4CascadeConfig {
    pub fn validate(&self) -> Result<(), ControlError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        let checks: [(bool, &str); 11] = [
            (
                pos(self.xy_p_per_s) && pos(self.z_p_per_s),
                "px4_cascade position gains must be > 0",
            ),
            (
                pos(self.xy_vel_p_per_s) && pos(self.z_vel_p_per_s),
                "px4_cascade velocity P gains must be > 0",
            ),
            (
                nonneg(self.xy_vel_i_per_s2) && nonneg(self.z_vel_i_per_s2),
                "px4_cascade velocity I gains must be >= 0",
            ),
            (
                nonneg(self.xy_vel_d) && nonneg(self.z_vel_d),
                "px4_cascade velocity D gains must be >= 0",
            ),
            (
                pos(self.xy_vel_max_m_s)
                    && pos(self.z_vel_max_up_m_s)
                    && pos(self.z_vel_max_dn_m_s),
                "px4_cascade velocity limits must be > 0",
            ),
            (
                nonneg(self.vel_deriv_lp_hz),
                "px4_cascade.vel_deriv_lp_hz must be >= 0",
            ),
            (
                self.max_tilt_rad > 0.0 && self.max_tilt_rad < 1.5,
                "px4_cascade.max_tilt_rad must be in (0, 1.5) rad",
            ),
            (
                self.thr_min > 0.0 && self.thr_min < self.thr_max && self.thr_max <= 1.0,
                "px4_cascade thrust limits must satisfy 0 < thr_min < thr_max <= 1",
            ),
            (
                self.thr_xy_margin >= 0.0
                    && self.thr_xy_margin <= self.thr_max * self.max_tilt_rad.sin(),
                "px4_cascade.thr_xy_margin must be in [0, thr_max sin(max_tilt_rad)]",
            ),
            (
                (0.1..=0.9).contains(&self.thr_hover) && self.thr_hover < self.thr_max,
                "px4_cascade.thr_hover must be in [0.1, 0.9] and below thr_max",
            ),
            (
                ThrustModel::new(self.thrust_full_scale_n, self.thrust_curve).is_some(),
                "px4_cascade thrust model: thrust_full_scale_n > 0 and thrust_curve in [0, 1]",
            ),
        ];
        if let Some((_, what)) = checks.iter().find(|(ok, _)| !ok) {
            return Err(ControlError::InvalidGains((*what).to_string()));
        }
        self.hte.validate()
    }
}

/// The cascade and its state: velocity integral, hover thrust (+ estimator), the velocity
/// derivative filter, and the last vertical thrust (for the estimator).
#[derive(Debug, Clone)]
pub struct Px4Cascade {
    cfg: Px4CascadeConfig,
    kp_pos: Vector3<f64>,
    kp_vel: Vector3<f64>,
    ki_vel: Vector3<f64>,
    kd_vel: Vector3<f64>,
    thrust: ThrustModel,
    s: CascadeState,
    errors: u64,
}

/// Everything a step changes, so a failed step can leave it untouched.
#[derive(Debug, Clone, Copy)]
struct CascadeState {
    vel_int: Vector3<f64>,
    hover_thr: f64,
    hte: HoverThrustEkf,
    acc_f: Vector3<f64>,
    prev_vel: Option<Vector3<f64>>,
    prev_thr_z: Option<f64>,
}

impl Px4Cascade {
    pub fn new(cfg: &Px4CascadeConfig) -> Result<Self, ControlError> {
        cfg.validate()?;
        let thrust = ThrustModel::new(cfg.thrust_full_scale_n, cfg.thrust_curve)
            .ok_or_else(|| ControlError::InvalidGains("px4_cascade thrust model".into()))?;
        let hte = HoverThrustEkf::new(&cfg.hte, cfg.thr_hover)?;
        Ok(Self {
            kp_pos: Vector3::new(cfg.xy_p_per_s, cfg.xy_p_per_s, cfg.z_p_per_s),
            kp_vel: Vector3::new(cfg.xy_vel_p_per_s, cfg.xy_vel_p_per_s, cfg.z_vel_p_per_s),
            ki_vel: Vector3::new(cfg.xy_vel_i_per_s2, cfg.xy_vel_i_per_s2, cfg.z_vel_i_per_s2),
            kd_vel: Vector3::new(cfg.xy_vel_d, cfg.xy_vel_d, cfg.z_vel_d),
            thrust,
            s: CascadeState {
                vel_int: Vector3::zeros(),
                hover_thr: cfg.thr_hover,
                hte,
                acc_f: Vector3::zeros(),
                prev_vel: None,
                prev_thr_z: None,
            },
            cfg: cfg.clone(),
            errors: 0,
        })
    }

    /// The hover thrust the cascade uses now, normalised.
    pub fn hover_thrust(&self) -> f64 {
        self.s.hover_thr
    }

    /// The estimator (also when `use_hte` is off: it runs, its estimate is not adopted).
    pub fn hover_thrust_estimator(&self) -> &HoverThrustEkf {
        &self.s.hte
    }

    /// The velocity integral, m/s².
    pub fn velocity_integral(&self) -> Vector3<f64> {
        self.s.vel_int
    }

    /// Steps refused since construction.
    pub fn error_count(&self) -> u64 {
        self.errors
    }

    pub fn thrust_model(&self) -> ThrustModel {
        self.thrust
    }

    /// The mass the hover thrust `th` holds, kg.
    fn mass_from_hover(&self, th: f64) -> f64 {
        self.thrust.thrust_n(th) / GRAVITY_M_S2
    }

    fn step(
        &self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<(PositionOutput, CascadeState), ControlError> {
        check_dt(dt_s)?;
        check_inputs(state, sp)?;
        let cfg = &self.cfg;
        let g = GRAVITY_M_S2;
        let mut s = self.s;

        // measured acceleration: the velocity differenced, low-passed (MPC_VELD_LP)
        if let Some(prev) = s.prev_vel {
            let raw = (state.vel_w_m_s - prev) / dt_s;
            let a = if cfg.vel_deriv_lp_hz > 0.0 {
                let tau = 1.0 / (std::f64::consts::TAU * cfg.vel_deriv_lp_hz);
                dt_s / (tau + dt_s)
            } else {
                1.0
            };
            s.acc_f += (raw - s.acc_f) * a;
        }
        s.prev_vel = Some(state.vel_w_m_s);

        // hover-thrust estimator, with the thrust of the previous step, in air only
        match s.prev_thr_z {
            Some(thr_z) if state.pos_w_m.z > cfg.hte.min_height_m => {
                let v = state.vel_w_m_s;
                s.hte
                    .step(&cfg.hte, dt_s, s.acc_f.z, thr_z, v.xy().norm(), v.z);
                if cfg.use_hte && s.hte.is_valid() {
                    let th_new = s.hte.hover_thrust();
                    s.vel_int.z -= (th_new - s.hover_thr) * g / th_new;
                    s.hover_thr = th_new;
                }
            }
            _ => s.hte.invalidate(),
        }
        let th = s.hover_thr;

        // 1. position P, velocity limits
        let vel_sp_p = self.kp_pos.component_mul(&(sp.pos_w_m - state.pos_w_m));
        let vxy = constrain_xy(&vel_sp_p.xy(), &sp.vel_w_m_s.xy(), cfg.xy_vel_max_m_s);
        let vz = (vel_sp_p.z + sp.vel_w_m_s.z).clamp(-cfg.z_vel_max_dn_m_s, cfg.z_vel_max_up_m_s);
        let vel_sp = Vector3::new(vxy.x, vxy.y, vz);

        // 2. velocity PID (derivative on the measurement)
        let mut e_v = vel_sp - state.vel_w_m_s;
        let acc_sp = sp.acc_w_m_s2 + self.kp_vel.component_mul(&e_v) + s.vel_int
            - self.kd_vel.component_mul(&s.acc_f);

        // 3. acceleration → thrust vector (normalised)
        let (b3, tilt_limited) = limit_tilt(&Vector3::new(acc_sp.x, acc_sp.y, g), cfg.max_tilt_rad);
        let collective = ((acc_sp.z + g) * th / g / b3.z).max(cfg.thr_min);
        let mut thr = b3 * collective;

        // 5a. vertical anti-windup, on the thrust before the limits (as PX4)
        let low = thr.z <= cfg.thr_min && e_v.z <= 0.0;
        let high = thr.z >= cfg.thr_max && e_v.z >= 0.0;
        if low || high {
            e_v.z = 0.0;
        }

        // 4. vertical priority with a horizontal margin
        let xy_norm = thr.xy().norm();
        let max2 = cfg.thr_max * cfg.thr_max;
        let alloc_xy = xy_norm.min(cfg.thr_xy_margin);
        let z_max = (max2 - alloc_xy * alloc_xy).max(0.0).sqrt();
        let z_sat = thr.z > z_max;
        thr.z = thr.z.min(z_max);
        let xy_max = (max2 - thr.z * thr.z).max(0.0).sqrt();
        let xy_sat = xy_norm > xy_max;
        if xy_sat && xy_norm > 0.0 {
            let k = xy_max / xy_norm;
            thr.x *= k;
            thr.y *= k;
        }

        // 5b. horizontal tracking anti-windup
        let acc_xy_limited = thr.xy() * (g / th);
        let arw = 2.0 / self.kp_vel.x;
        let corr = (acc_sp.xy() - acc_xy_limited) * arw;
        e_v.x -= corr.x;
        e_v.y -= corr.y;
        s.vel_int += self.ki_vel.component_mul(&e_v) * dt_s;
        s.vel_int.z = s.vel_int.z.clamp(-g, g);

        let norm = thr.norm();
        let thrust_norm = norm.clamp(0.0, 1.0);
        let dir = if norm > 0.0 { thr / norm } else { Vector3::z() };
        let att = attitude_from_thrust_dir(&dir, sp.yaw_rad);
        let thrust_n = self.thrust.thrust_n(thrust_norm);
        s.prev_thr_z = Some(thr.z);

        let mass = self.mass_from_hover(th);
        let r_f = state.att_w_flu * Vector3::z();
        let e2 = state.vel_w_m_s - vel_sp;
        let saturation = if high || z_sat || xy_sat {
            Saturation::High
        } else if collective <= cfg.thr_min {
            Saturation::Low
        } else {
            Saturation::None
        };
        let out = PositionOutput {
            att_w_flu: att,
            thrust_n,
            thrust_norm,
            b3d_w: dir,
            mass_est_kg: mass,
            fbar_m_s2: thrust_n / mass,
            s_m_s: e2.dot(&r_f),
            w_hat_m_s2: 0.0,
            e1_w_m: state.pos_w_m - sp.pos_w_m,
            e2_w_m_s: e2,
            tilt_limited,
            saturation,
        };
        if !(finite_quat(&out.att_w_flu)
            && out.thrust_n.is_finite()
            && out.fbar_m_s2.is_finite()
            && finite3(&out.b3d_w)
            && out.s_m_s.is_finite()
            && finite3(&s.vel_int)
            && finite3(&s.acc_f)
            && s.hover_thr.is_finite()
            && s.hte.hover_thrust().is_finite()
            && s.hte.variance().is_finite())
        {
            return Err(ControlError::NonFiniteOutput("px4-cascade setpoint"));
        }
        Ok((out, s))
    }
}

/// `v0 + s v1` with the largest s ∈ [0, 1] whose norm is at most `max`; `v0` alone scaled to
/// `max` if even it is too long. The P part `v0` keeps priority over the feed-forward `v1`.
fn constrain_xy(v0: &Vector2<f64>, v1: &Vector2<f64>, max: f64) -> Vector2<f64> {
    let sum = v0 + v1;
    if sum.norm() <= max {
        return sum;
    }
    let n0 = v0.norm();
    if n0 >= max {
        return v0 * (max / n0);
    }
    // ‖v0 + s v1‖² = max²: a s² + b s + c = 0 with c < 0, so one positive root
    let a = v1.norm_squared();
    if a <= 0.0 {
        return *v0;
    }
    let b = 2.0 * v0.dot(v1);
    let c = n0 * n0 - max * max;
    let disc = (b * b - 4.0 * a * c).max(0.0);
    let s = ((-b + disc.sqrt()) / (2.0 * a)).clamp(0.0, 1.0);
    v0 + v1 * s
}

impl PositionController for Px4Cascade {
    fn name(&self) -> &str {
        super::PX4_CASCADE
    }

    fn update(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        let r = self.step(state, sp, dt_s);
        let (out, s) = crate::control::counted(&mut self.errors, r)?;
        self.s = s;
        Ok(out)
    }

    fn mass_estimate_kg(&self) -> Option<f64> {
        Some(self.mass_from_hover(self.s.hover_thr))
    }

    /// Integral, filters and hover thrust back to MPC_THR_HOVER (PX4 resets the estimator
    /// when disarmed).
    fn reset(&mut self) {
        self.s.vel_int = Vector3::zeros();
        self.s.hover_thr = self.cfg.thr_hover;
        self.s.hte.reset();
        self.s.acc_f = Vector3::zeros();
        self.s.prev_vel = None;
        self.s.prev_thr_z = None;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn constrain_xy_keeps_the_p_part_first() {
        let v0 = Vector2::new(3.0, 0.0);
        let v1 = Vector2::new(0.0, 10.0);
        let r = constrain_xy(&v0, &v1, 5.0);
        assert!((r.norm() - 5.0).abs() < 1e-12);
        assert!((r.x - 3.0).abs() < 1e-12 && (r.y - 4.0).abs() < 1e-12);
        let r = constrain_xy(&Vector2::new(8.0, 0.0), &v1, 5.0);
        assert!((r - Vector2::new(5.0, 0.0)).norm() < 1e-12);
        let r = constrain_xy(&Vector2::new(1.0, 0.0), &Vector2::new(1.0, 1.0), 5.0);
        assert!((r - Vector2::new(2.0, 1.0)).norm() < 1e-12);
    }

    #[test]
    fn given_hover_at_the_hover_thrust_then_the_collective_is_the_hover_thrust() {
        let mut c = Px4Cascade::new(&Px4CascadeConfig::default()).unwrap();
        let p = Vector3::new(0.0, 0.0, 1.0);
        let out = c
            .update(
                &VehicleState::at_rest(p),
                &PositionSetpoint::hold(p, 0.0),
                0.01,
            )
            .unwrap();
        assert!((out.thrust_norm - 0.5).abs() < 1e-12);
        assert!((out.thrust_n - 17.0).abs() < 1e-9);
        assert!((out.mass_est_kg - 17.0 / GRAVITY_M_S2).abs() < 1e-12);
        assert_eq!(c.name(), "px4-cascade");
    }

    #[test]
    fn invalid_configs_are_refused() {
        for cfg in [
            Px4CascadeConfig {
                thr_min: 0.0,
                ..Default::default()
            },
            Px4CascadeConfig {
                thr_xy_margin: 0.9,
                ..Default::default()
            },
            Px4CascadeConfig {
                z_vel_p_per_s: f64::NAN,
                ..Default::default()
            },
            Px4CascadeConfig {
                thr_hover: 0.95,
                ..Default::default()
            },
        ] {
            assert!(matches!(
                Px4Cascade::new(&cfg),
                Err(ControlError::InvalidGains(_))
            ));
        }
    }
}

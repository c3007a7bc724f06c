//! The adaptive/robust position law, paper eqs. (20), (23), (27), (30), with the non-singular
//! thrust form of DESIGN.md "Deviations".
//!
//! # The law
//!
//! Errors (20): `e1 = ζ − ζd`, `e2 = ė1 + c1 e1` (c1, c2 diagonal, per axis). Define
//!
//! ```text
//! v = −e1 − c2 e2 + g μ3 + ζ̈d − c1 ė1            (the bracket of eq. 23 without ω̂)
//! b3d = v / ‖v‖                                   (desired thrust direction, tilt-limited)
//! F̄ = vᵀ R_f − ω̂_ζ,    F = m̂ F̄                    (R_f = R μ3, the measured body z axis)
//! ω̂_ζ = ω_ζ0 + δω_ζ(s_ζ)                           (30), s_ζ = e2ᵀ R_f
//! ṁ̂ = Proj(−ρm F̄ s_ζ)                              (27) with projection onto [m_min, m_max]
//! ```
//!
//! **Why not eq. (23) as printed.** (23) is `F̄ = s_ζ⁻¹ e2ᵀ(v − ω̂ R_f)`; it divides by
//! `s_ζ = e2ᵀR_f`, which is zero exactly when tracking is perfect. If `R_f ∥ v`, i.e.
//! `R_f = v/‖v‖`, then `e2ᵀv = ‖v‖ s_ζ` and (23) reduces to `‖v‖ − ω̂ = vᵀR_f − ω̂`: our F̄.
//! Ours is finite everywhere (tested against [`paper_eq23_fbar`]).
//!
//! **The sign of (27) in this form.** With `F = m̂ F̄` and `m̃ = m − m̂`,
//! `F/m = F̄ − F̄ m̃/m`, so the translational dynamics (35) give, in V̇ of (32)–(34), the mass
//! terms `−F̄ (m̃/m) s_ζ − m̃ ṁ̂/(ρm m)`. They cancel iff `ṁ̂ = −ρm F̄ s_ζ`, the paper's sign,
//! whatever F̄ is — so our thrust form keeps (27) unchanged. What remains of V̇ is the paper's
//! `−c1‖e1‖² − c2‖e2‖² + ε d/4` plus `−e2ᵀ(I − R_f R_fᵀ) v`, the attitude-tracking residual of
//! any cascaded (thrust-vector) design, which vanishes as the attitude loop brings R_f to b3d.
//! Intuition check (tested): mass underestimated → thrust short → the vehicle sinks →
//! e2_z < 0 → s_ζ < 0 while F̄ ≈ g > 0 → ṁ̂ > 0, the estimate rises.
//!
//! **Limits** (not in the paper, needed on a vehicle). b3d is tilted at most `max_tilt_rad`
//! from vertical (PX4 `limitTilt`); a v pointing down or of zero length gives b3d = μ3. The
//! thrust is clamped to `[thrust_min_n, thrust_max_n]`; the adaptation then uses the F̄ that
//! was *applied* (F_sat/m̂: the cancellation above needs the applied force), and it is frozen in
//! the direction that would deepen a saturation (anti-windup).
//!
//! **Attitude setpoint** from b3d and ψd in the paper's z-x-y convention (eq. 1): in
//! `R = Rz(ψ)Rx(φ)Ry(θ)` the body y axis is `Rz(ψ)(0, cφ, sφ)`, i.e. it lies in the vertical
//! plane normal to `x_c = (cψ, sψ, 0)`. So `b2 = (b3 × x_c)/‖·‖`, `b1 = b2 × b3`, and the
//! z-x-y yaw of the result is exactly ψd (tested). Defined for every tilt below 90°.
//!
//! Units: c1 and c2 are 1/s; the unit gain in front of e1 is 1/s² (the paper's law is written
//! without it). ρm is kg·s²/m² (ṁ̂ in kg/s from F̄ in m/s² times s_ζ in m/s).

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use super::projection::Projection;
use super::robust::RobustGains;
use super::thrust_model::ThrustModel;
use super::{ControlError, GRAVITY_M_S2, VehicleState, check_dt, finite_quat, finite3};
use crate::config::PositionConfig;

/// Where the position law should be: ζd, ζ̇d, ζ̈d (world) and ψd (paper z-x-y yaw).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionSetpoint {
    pub pos_w_m: Vector3<f64>,
    pub vel_w_m_s: Vector3<f64>,
    pub acc_w_m_s2: Vector3<f64>,
    pub yaw_rad: f64,
}

impl PositionSetpoint {
    /// Hold `pos_w_m` facing `yaw_rad`.
    pub fn hold(pos_w_m: Vector3<f64>, yaw_rad: f64) -> Self {
        Self {
            pos_w_m,
            vel_w_m_s: Vector3::zeros(),
            acc_w_m_s2: Vector3::zeros(),
            yaw_rad,
        }
    }
}

/// Which thrust limit, if any, was hit.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Saturation {
    #[default]
    None,
    Low,
    High,
}

impl Saturation {
    /// `raw` within `[min_n, max_n]`, and which bound it met.
    pub fn clamp(raw: f64, min_n: f64, max_n: f64) -> (f64, Self) {
        if raw > max_n {
            (max_n, Self::High)
        } else if raw < min_n {
            (min_n, Self::Low)
        } else {
            (raw, Self::None)
        }
    }
}

/// The tracking errors of eq. (20): `e1 = ζ − ζd`, `ė1`, and `e2 = ė1 + c1 e1` (c1 diagonal,
/// per axis). The backstepping baseline (ref. [34]) starts from the same errors.
pub fn tracking_errors(
    state: &VehicleState,
    sp: &PositionSetpoint,
    c1: &Vector3<f64>,
) -> (Vector3<f64>, Vector3<f64>, Vector3<f64>) {
    let e1 = state.pos_w_m - sp.pos_w_m;
    let e1_dot = state.vel_w_m_s - sp.vel_w_m_s;
    let e2 = e1_dot + c1.component_mul(&e1);
    (e1, e1_dot, e2)
}

/// One step's setpoint and the internals worth logging.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PositionOutput {
    /// Attitude setpoint, body FLU → world.
    pub att_w_flu: UnitQuaternion<f64>,
    /// Collective thrust F = m̂ F̄ after limits, N.
    pub thrust_n: f64,
    /// The same through the thrust model, 0..1 (what SET_ATTITUDE_TARGET carries).
    pub thrust_norm: f64,
    /// Desired thrust direction b3d after the tilt limit (world).
    pub b3d_w: Vector3<f64>,
    /// m̂ used in this step, kg (the estimate after the step is [`PositionLaw::mass_estimate_kg`]).
    pub mass_est_kg: f64,
    /// F̄ as applied (F/m̂), m/s².
    pub fbar_m_s2: f64,
    /// s_ζ = e2ᵀR_f, m/s.
    pub s_m_s: f64,
    /// ω̂_ζ = ω0 + δω, m/s².
    pub w_hat_m_s2: f64,
    pub e1_w_m: Vector3<f64>,
    pub e2_w_m_s: Vector3<f64>,
    pub tilt_limited: bool,
    pub saturation: Saturation,
}

/// The position law and its adaptive state (m̂, and the time ε(t) is measured from).
#[derive(Debug, Clone)]
pub struct PositionLaw {
    c1: Vector3<f64>,
    c2: Vector3<f64>,
    rho_m: f64,
    mass: Projection,
    robust: RobustGains,
    max_tilt_rad: f64,
    thrust_min_n: f64,
    thrust_max_n: f64,
    thrust: ThrustModel,
    m_hat_kg: f64,
    m_initial_kg: f64,
    t_s: f64,
    errors: u64,
}

impl PositionLaw {
    /// Build from a config section. Refuses gains `validate()` would refuse, so a law built
    /// from code (tests, tuning sweeps) obeys the same rules as one from a file.
    pub fn new(cfg: &PositionConfig) -> Result<Self, ControlError> {
        let mut violations = Vec::new();
        cfg.validate(&mut violations);
        if let Some(v) = violations.first() {
            return Err(ControlError::InvalidGains(v.to_string()));
        }
        let bad = |what: &str| ControlError::InvalidGains(what.to_string());
        let mass = Projection::new(
            cfg.mass_min_kg,
            cfg.mass_max_kg,
            cfg.projection,
            cfg.projection_band_kg,
        )
        .ok_or_else(|| bad("mass projection bounds/band"))?;
        let thrust = ThrustModel::new(cfg.thrust_full_scale_n, cfg.thrust_curve)
            .ok_or_else(|| bad("thrust model"))?;
        let robust = RobustGains {
            d: cfg.robust_d_m_s2,
            eps_a: cfg.robust_eps_m_s,
            eps_b: cfg.robust_eps_decay_per_s,
            w0: cfg.robust_w0_m_s2,
        };
        if !robust.is_valid() {
            return Err(bad("robust gains"));
        }
        Ok(Self {
            c1: Vector3::from(cfg.c1_per_s),
            c2: Vector3::from(cfg.c2_per_s),
            rho_m: cfg.rho_m,
            mass,
            robust,
            max_tilt_rad: cfg.max_tilt_rad,
            thrust_min_n: cfg.thrust_min_n,
            thrust_max_n: cfg.thrust_max_n,
            thrust,
            m_hat_kg: cfg.mass_initial_kg,
            m_initial_kg: cfg.mass_initial_kg,
            t_s: 0.0,
            errors: 0,
        })
    }

    /// Current m̂, kg (always within the projection bounds).
    pub fn mass_estimate_kg(&self) -> f64 {
        self.m_hat_kg
    }

    /// Time since the law started or was reset, s (the t of ε(t)).
    pub fn elapsed_s(&self) -> f64 {
        self.t_s
    }

    /// Steps refused since construction.
    pub fn error_count(&self) -> u64 {
        self.errors
    }

    pub fn thrust_model(&self) -> ThrustModel {
        self.thrust
    }

    /// Back to m̂(0) and t = 0 (e.g. on landing, before the next take-off).
    pub fn reset(&mut self) {
        self.m_hat_kg = self.m_initial_kg;
        self.t_s = 0.0;
    }

    /// One step: setpoint from the current m̂, then m̂ integrated over `dt_s`.
    pub fn update(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        let r = self.step(state, sp, dt_s);
        super::counted(&mut self.errors, r)
    }

    fn step(
        &mut self,
        state: &VehicleState,
        sp: &PositionSetpoint,
        dt_s: f64,
    ) -> Result<PositionOutput, ControlError> {
        check_dt(dt_s)?;
        check_inputs(state, sp)?;
        let g = GRAVITY_M_S2;
        let (e1, e1_dot, e2) = tracking_errors(state, sp, &self.c1);
        let v = -e1 - self.c2.component_mul(&e2) + g * Vector3::z() + sp.acc_w_m_s2
            - self.c1.component_mul(&e1_dot);
        let r_f = state.att_w_flu * Vector3::z();
        let s = e2.dot(&r_f);
        let w_hat = self.robust.estimate(s, self.t_s);
        let fbar_law = v.dot(&r_f) - w_hat;

        let (b3d, tilt_limited) = limit_tilt(&v, self.max_tilt_rad);
        let att = attitude_from_thrust_dir(&b3d, sp.yaw_rad);

        let (thrust_n, saturation) = Saturation::clamp(
            self.m_hat_kg * fbar_law,
            self.thrust_min_n,
            self.thrust_max_n,
        );
        let fbar = thrust_n / self.m_hat_kg;

        // (27) with the applied F̄; frozen where it would push further into a saturation.
        let mut m_rate = -self.rho_m * fbar * s;
        if (saturation == Saturation::High && m_rate > 0.0)
            || (saturation == Saturation::Low && m_rate < 0.0)
        {
            m_rate = 0.0;
        }
        let m_next = self.mass.step(self.m_hat_kg, m_rate, dt_s);

        let out = PositionOutput {
            att_w_flu: att,
            thrust_n,
            thrust_norm: self.thrust.normalised(thrust_n),
            b3d_w: b3d,
            mass_est_kg: self.m_hat_kg,
            fbar_m_s2: fbar,
            s_m_s: s,
            w_hat_m_s2: w_hat,
            e1_w_m: e1,
            e2_w_m_s: e2,
            tilt_limited,
            saturation,
        };
        if !(finite_quat(&out.att_w_flu)
            && out.thrust_n.is_finite()
            && out.thrust_norm.is_finite()
            && m_next.is_finite()
            && finite3(&out.b3d_w)
            && out.s_m_s.is_finite()
            && out.w_hat_m_s2.is_finite())
        {
            return Err(ControlError::NonFiniteOutput("position setpoint"));
        }
        self.m_hat_kg = m_next;
        self.t_s += dt_s;
        Ok(out)
    }
}

pub(crate) fn check_inputs(
    state: &VehicleState,
    sp: &PositionSetpoint,
) -> Result<(), ControlError> {
    let checks: [(bool, &'static str); 7] = [
        (finite3(&state.pos_w_m), "state position"),
        (finite3(&state.vel_w_m_s), "state velocity"),
        (finite_quat(&state.att_w_flu), "state attitude"),
        (finite3(&sp.pos_w_m), "setpoint position"),
        (finite3(&sp.vel_w_m_s), "setpoint velocity"),
        (finite3(&sp.acc_w_m_s2), "setpoint acceleration"),
        (sp.yaw_rad.is_finite(), "setpoint yaw"),
    ];
    match checks.iter().find(|(ok, _)| !ok) {
        Some((_, what)) => Err(ControlError::NonFiniteInput(what)),
        None => Ok(()),
    }
}

/// Below this ‖v‖ (m/s²) the thrust direction is undefined (commanded free fall): use μ3.
const MIN_V_NORM: f64 = 1e-6;

/// b3d = v/‖v‖, tilted at most `max_tilt_rad` from μ3 (keeping its azimuth).
pub fn limit_tilt(v: &Vector3<f64>, max_tilt_rad: f64) -> (Vector3<f64>, bool) {
    let n = v.norm();
    // NaN-safe: a NaN norm also takes this branch
    if n.is_nan() || n <= MIN_V_NORM {
        return (Vector3::z(), true);
    }
    let b = v / n;
    let cos_max = max_tilt_rad.cos();
    if b.z >= cos_max {
        return (b, false);
    }
    let h = Vector3::new(b.x, b.y, 0.0);
    let hn = h.norm();
    if hn.is_nan() || hn <= MIN_V_NORM {
        // straight down: no azimuth to keep
        return (Vector3::z(), true);
    }
    let s = max_tilt_rad.sin();
    (Vector3::new(s * h.x / hn, s * h.y / hn, cos_max), true)
}

/// Attitude (body FLU → world) with body z axis `b3` and paper z-x-y yaw `yaw_rad`; `b3`
/// must be a unit vector tilted less than 90° (as [`limit_tilt`] gives).
pub fn attitude_from_thrust_dir(b3: &Vector3<f64>, yaw_rad: f64) -> UnitQuaternion<f64> {
    let x_c = Vector3::new(yaw_rad.cos(), yaw_rad.sin(), 0.0);
    let b2 = b3.cross(&x_c);
    let n = b2.norm();
    // n = ‖b3 × x_c‖ ≥ cos(tilt) > 0 for b3.z > 0; the fallback is for a caller's bad b3.
    let b2 = if n > MIN_V_NORM {
        b2 / n
    } else {
        Vector3::new(-yaw_rad.sin(), yaw_rad.cos(), 0.0)
    };
    let b1 = b2.cross(b3);
    let m = Matrix3::from_columns(&[b1, b2, *b3]);
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(m))
}

/// Eq. (23) exactly as printed, for comparison only: `F̄ = s⁻¹ e2ᵀ(v − ω̂ R_f)`. Infinite or
/// NaN when `s = e2ᵀR_f = 0`, e.g. at perfect tracking.
#[allow(clippy::too_many_arguments)]
pub fn paper_eq23_fbar(
    e1: &Vector3<f64>,
    e2: &Vector3<f64>,
    e1_dot: &Vector3<f64>,
    acc_d: &Vector3<f64>,
    r_f: &Vector3<f64>,
    w_hat: f64,
    c1: &Vector3<f64>,
    c2: &Vector3<f64>,
) -> f64 {
    let v =
        -e1 - c2.component_mul(e2) + GRAVITY_M_S2 * Vector3::z() + acc_d - c1.component_mul(e1_dot);
    e2.dot(&(v - w_hat * r_f)) / e2.dot(r_f)
}

//! The 2-D lemniscate at a fixed height of the paper's Sec. IV-A1 ("tracking a 2-D
//! lemniscate trajectory … on the xy-plane while keeping a fixed height on the z-axis").
//!
//! The paper gives no formula; we use the lemniscate of Gerono, the usual figure-eight of
//! quadrotor benchmarks (crazyswarm2's figure-8 is one):
//!
//! ```text
//! x = cx + a_x sin φ,   y = cy + a_y sin 2φ,   z = h,   φ = φ(t)
//! ```
//!
//! One lap per period T (φ advances 2π). It passes through its centre at φ = 0 heading +x, so
//! it is entered from a hover at the centre. To start from rest rather than at full speed,
//! the phase rate ramps up over `ramp_s`: φ̇ = ω S(t/T_r) with S the degree-7 smoothstep, so
//! φ = ω T_r ∫S and after the ramp φ = ω (t − T_r/2). Since S', S'', S''' vanish at both ends,
//! the position is continuous to snap at t = 0 (from rest) and at t = T_r.
//!
//! A lemniscate that stops ([`Lemniscate::stopping_at`] t_s, as a mission leg of finite
//! duration does) ramps its phase rate down the same way over the last T_r, mirror image of
//! the ramp-up: φ̇ = ω S((t_s − t)/T_r). It comes to rest at φ = ω (t_s − T_r), continuous to
//! snap, and holds that point after t_s (a leg that ends at full speed hands the next leg or
//! the landing a velocity step).
//!
//! Derivatives of f(φ(t)) by Faà di Bruno, up to the fourth:
//! `ḟ = f'φ̇`, `f̈ = f''φ̇² + f'φ̈`, `f⃛ = f'''φ̇³ + 3f''φ̇φ̈ + f'φ⃛`,
//! `f⁗ = f''''φ̇⁴ + 6f'''φ̇²φ̈ + f''(3φ̈² + 4φ̇φ⃛) + f'φ⁗`.

use std::f64::consts::TAU;

use nalgebra::Vector3;

use super::poly::{SMOOTHSTEP7, SMOOTHSTEP7_INTEGRAL, deriv};
use super::{TrajError, TrajPoint, Trajectory, finite, positive};

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Lemniscate {
    /// Centre (cx, cy) and height h.
    pub centre_w_m: Vector3<f64>,
    /// a_x: half-width along x, m.
    pub half_x_m: f64,
    /// a_y: half-height along y, m (the lobes' extent).
    pub half_y_m: f64,
    pub period_s: f64,
    /// Phase-rate ramp from rest; 0 starts at full speed (a velocity step).
    pub ramp_s: f64,
    pub yaw_rad: f64,
    /// When it comes to rest (the ramp-down ends), s; `None`: it never stops.
    pub stop_s: Option<f64>,
}

impl Lemniscate {
    pub fn new(
        centre_w_m: Vector3<f64>,
        half_x_m: f64,
        half_y_m: f64,
        period_s: f64,
        ramp_s: f64,
        yaw_rad: f64,
    ) -> Result<Self, TrajError> {
        finite("lemniscate centre", centre_w_m.as_slice())?;
        finite(
            "lemniscate size/yaw",
            &[half_x_m, half_y_m, yaw_rad, ramp_s],
        )?;
        positive("lemniscate period", period_s)?;
        if ramp_s < 0.0 {
            return Err(TrajError::NotPositive {
                what: "lemniscate ramp (or 0)",
                value: ramp_s,
            });
        }
        Ok(Self {
            centre_w_m,
            half_x_m,
            half_y_m,
            period_s,
            ramp_s,
            yaw_rad,
            stop_s: None,
        })
    }

    /// The same figure, ramping down to rest over the last `ramp_s` before `stop_s` and
    /// holding there. Needs room for both ramps: `stop_s ≥ 2 ramp_s`.
    pub fn stopping_at(self, stop_s: f64) -> Result<Self, TrajError> {
        positive("lemniscate stop time", stop_s)?;
        if stop_s < 2.0 * self.ramp_s {
            return Err(TrajError::TooShort {
                what: "lemniscate (ramp up and down)",
                value: stop_s,
                min: 2.0 * self.ramp_s,
            });
        }
        Ok(Self {
            stop_s: Some(stop_s),
            ..self
        })
    }

    /// φ and its first four time derivatives at t.
    fn phase(&self, t_s: f64) -> [f64; 5] {
        let w = TAU / self.period_s;
        let t = t_s.max(0.0);
        let tr = self.ramp_s;
        if let Some(ts) = self.stop_s {
            // Rest point: ramp-up ω T_r/2 + cruise ω (t_s − 2T_r) + ramp-down ω T_r/2.
            let end = w * (ts - tr);
            if t >= ts {
                return [end, 0.0, 0.0, 0.0, 0.0];
            }
            if tr > 0.0 && t > ts - tr {
                // Mirror of the ramp-up in s = t_s − t: odd time derivatives change sign.
                let u = (ts - t) / tr;
                return [
                    end - w * tr * deriv(&SMOOTHSTEP7_INTEGRAL, u, 0, 1.0),
                    w * deriv(&SMOOTHSTEP7, u, 0, 1.0),
                    -w * deriv(&SMOOTHSTEP7, u, 1, tr),
                    w * deriv(&SMOOTHSTEP7, u, 2, tr),
                    -w * deriv(&SMOOTHSTEP7, u, 3, tr),
                ];
            }
        }
        if tr > 0.0 && t < tr {
            let u = t / tr;
            [
                w * tr * deriv(&SMOOTHSTEP7_INTEGRAL, u, 0, 1.0),
                w * deriv(&SMOOTHSTEP7, u, 0, 1.0),
                w * deriv(&SMOOTHSTEP7, u, 1, tr),
                w * deriv(&SMOOTHSTEP7, u, 2, tr),
                w * deriv(&SMOOTHSTEP7, u, 3, tr),
            ]
        } else {
            [w * (t - tr / 2.0), w, 0.0, 0.0, 0.0]
        }
    }
}

/// f(φ) = a sin(kφ) and its derivatives in φ, 0..=4.
fn sin_derivs(a: f64, k: f64, phi: f64) -> [f64; 5] {
    let (s, c) = (k * phi).sin_cos();
    [
        a * s,
        a * k * c,
        -a * k * k * s,
        -a * k.powi(3) * c,
        a * k.powi(4) * s,
    ]
}

/// Time derivatives 0..=4 of f(φ(t)) from f's φ-derivatives and φ's time derivatives.
fn chain(f: [f64; 5], p: [f64; 5]) -> [f64; 5] {
    let [_, p1, p2, p3, p4] = p;
    [
        f[0],
        f[1] * p1,
        f[2] * p1 * p1 + f[1] * p2,
        f[3] * p1.powi(3) + 3.0 * f[2] * p1 * p2 + f[1] * p3,
        f[4] * p1.powi(4)
            + 6.0 * f[3] * p1 * p1 * p2
            + f[2] * (3.0 * p2 * p2 + 4.0 * p1 * p3)
            + f[1] * p4,
    ]
}

impl Trajectory for Lemniscate {
    fn sample(&self, t_s: f64) -> TrajPoint {
        let p = self.phase(t_s);
        let x = chain(sin_derivs(self.half_x_m, 1.0, p[0]), p);
        let y = chain(sin_derivs(self.half_y_m, 2.0, p[0]), p);
        let v = |r: usize| Vector3::new(x[r], y[r], 0.0);
        TrajPoint {
            pos_w_m: self.centre_w_m + v(0),
            vel_w_m_s: v(1),
            acc_w_m_s2: v(2),
            jerk_w_m_s3: v(3),
            snap_w_m_s4: v(4),
            yaw_rad: self.yaw_rad,
            yaw_rate_rad_s: 0.0,
            yaw_acc_rad_s2: 0.0,
        }
    }

    fn duration_s(&self) -> Option<f64> {
        None
    }
}

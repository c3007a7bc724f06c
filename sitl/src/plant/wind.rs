//! Wind and linear drag.
//!
//! Wind = constant mean + gusts, each world axis a first-order Gauss–Markov process
//! (`ġ = −g/τ + σ√(2/τ) w`), sampled with its exact discrete update once per integration
//! step and held over the step. Drag is linear in the air-relative velocity, applied at the
//! body origin: `F_B = −D Rᵀ(ζ̇ − v_wind)`, D = diag(aero.linear_drag_b_n_s_m).
//!
//! The gusts are drawn from the simulator's one seeded generator ([`crate::rng::Rng`]).

use nalgebra::Vector3;

use super::params::WindParams;
use crate::rng::Rng;

/// Wind state: the current gust and the generator that drives it.
#[derive(Debug, Clone, PartialEq)]
pub struct Wind {
    params: WindParams,
    gust_w_m_s: Vector3<f64>,
    rng: Rng,
}

impl Wind {
    /// Calm gusts at t = 0 (gusts start from zero and build up over τ).
    pub fn new(params: &WindParams) -> Self {
        Self {
            params: params.clone(),
            gust_w_m_s: Vector3::zeros(),
            rng: Rng::new(params.seed),
        }
    }

    /// Wind velocity now, world frame, m/s.
    pub fn velocity_w_m_s(&self) -> Vector3<f64> {
        Vector3::from(self.params.mean_w_m_s) + self.gust_w_m_s
    }

    /// Advance the gusts by `dt_s` (exact Gauss–Markov update).
    pub fn advance(&mut self, dt_s: f64) {
        let sigma = self.params.gust_sigma_m_s;
        if sigma.iter().all(|s| *s == 0.0) {
            return;
        }
        let a = (-dt_s / self.params.gust_tau_s).exp();
        let b = (1.0 - a * a).sqrt();
        for (i, s) in sigma.iter().enumerate() {
            let n = self.rng.gaussian();
            self.gust_w_m_s[i] = a * self.gust_w_m_s[i] + s * b * n;
        }
    }
}

/// Linear drag force in the body frame for world velocity `vel_w` and wind `wind_w`.
#[inline]
pub fn drag_b(
    coeff_b: &[f64; 3],
    rot_bw: &nalgebra::Matrix3<f64>,
    vel_w: &Vector3<f64>,
    wind_w: &Vector3<f64>,
) -> Vector3<f64> {
    let air_b = rot_bw.tr_mul(&(vel_w - wind_w));
    Vector3::new(
        -coeff_b[0] * air_b.x,
        -coeff_b[1] * air_b.y,
        -coeff_b[2] * air_b.z,
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn gusts_are_seeded_and_have_the_requested_spread() {
        let p = WindParams {
            gust_sigma_m_s: [1.0, 0.5, 0.0],
            gust_tau_s: 0.5,
            seed: 7,
            ..WindParams::default()
        };
        let mut a = Wind::new(&p);
        let mut b = Wind::new(&p);
        let (mut s2x, mut s2y, n) = (0.0, 0.0, 200_000);
        for _ in 0..n {
            a.advance(0.01);
            b.advance(0.01);
            let g = a.velocity_w_m_s();
            s2x += g.x * g.x;
            s2y += g.y * g.y;
            assert_eq!(g.z, 0.0);
        }
        assert_eq!(a, b);
        let (sx, sy) = ((s2x / n as f64).sqrt(), (s2y / n as f64).sqrt());
        assert!((sx - 1.0).abs() < 0.1, "sigma_x {sx}");
        assert!((sy - 0.5).abs() < 0.05, "sigma_y {sy}");
    }
}

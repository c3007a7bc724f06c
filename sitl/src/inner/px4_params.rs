//! PX4's attitude and rate parameters, as the firmware reads them, mapped onto the inner
//! loop's gains.
//!
//! PX4's rate controller (`RateControl::update`) outputs a *normalised* torque; the control
//! allocator (`ControlAllocationPseudoInverse`) turns it into actuator outputs through the
//! pseudo-inverse of the rotors' effectiveness, whose roll and pitch columns it scales so that
//! a full command gives each rotor of the axis `1/√(n/2)` of its range
//! (`updateControlAllocationMatrixScale`, `n` rotors with a roll/pitch arm) and whose yaw
//! column it scales so that the largest entry is 1. For the plant's "+" rotors (arm `d`, force
//! `F_max` at full output with `THR_MDL_FAC` 1, moment ratio `c = k_M/k_F`) a normalised
//! torque of 1 is therefore
//!
//! ```text
//! roll, pitch: 2 · d · F_max/√2 = √2 d F_max      yaw: 4 c F_max
//! ```
//!
//! and a PX4 gain `K` (normalised torque per rad/s) is `K · τ₁ / J` in the inner loop's
//! acceleration units, `J` the inertia the loop is tuned for. With this map the emulated PX4
//! flies the gains the firmware flies: PX4 main's defaults ([`Px4RateParams::default`]) unless
//! the vehicle's parameter file says otherwise.

use nalgebra::Vector3;

use super::InnerConfig;
use crate::plant::RotorParams;

/// PX4's multicopter attitude/rate parameters (names as in `mc_att_control_params.c`,
/// `mc_rate_control_params.c`), per axis roll, pitch, yaw.
#[derive(Debug, Clone, PartialEq)]
pub struct Px4RateParams {
    /// MC_ROLL_P, MC_PITCH_P, MC_YAW_P, 1/s.
    pub att_p: [f64; 3],
    /// MC_ROLLRATE_MAX, MC_PITCHRATE_MAX, MC_YAWRATE_MAX, °/s.
    pub rate_max_deg_s: [f64; 3],
    /// MC_ROLLRATE_P, MC_PITCHRATE_P, MC_YAWRATE_P (normalised torque per rad/s).
    pub rate_p: [f64; 3],
    /// MC_ROLLRATE_I, MC_PITCHRATE_I, MC_YAWRATE_I.
    pub rate_i: [f64; 3],
    /// MC_ROLLRATE_D, MC_PITCHRATE_D, MC_YAWRATE_D.
    pub rate_d: [f64; 3],
    /// MC_ROLLRATE_K, MC_PITCHRATE_K, MC_YAWRATE_K: a factor on P, I and D.
    pub rate_k: [f64; 3],
    /// MC_RR_INT_LIM, MC_PR_INT_LIM, MC_YR_INT_LIM (normalised torque).
    pub int_lim: [f64; 3],
    /// IMU_DGYRO_CUTOFF, Hz: the low-pass on the rate derivative of the D term.
    pub dgyro_cutoff_hz: f64,
}

impl Default for Px4RateParams {
    /// PX4 main's compiled defaults (752ecd3, the pinned firmware; `10016_none_iris` and
    /// `rc.mc_defaults` set none of them).
    fn default() -> Self {
        Self {
            att_p: [4.0, 4.0, 2.8],
            rate_max_deg_s: [220.0, 220.0, 200.0],
            rate_p: [0.15, 0.15, 0.2],
            rate_i: [0.2, 0.2, 0.1],
            rate_d: [0.003, 0.003, 0.0],
            rate_k: [1.0, 1.0, 1.0],
            int_lim: [0.3, 0.3, 0.3],
            dgyro_cutoff_hz: 20.0,
        }
    }
}

/// The parameter names [`Px4RateParams`] reads, in the order [`Px4RateParams::set`] knows.
pub const NAMES: [&str; 22] = [
    "MC_ROLL_P",
    "MC_PITCH_P",
    "MC_YAW_P",
    "MC_ROLLRATE_MAX",
    "MC_PITCHRATE_MAX",
    "MC_YAWRATE_MAX",
    "MC_ROLLRATE_P",
    "MC_PITCHRATE_P",
    "MC_YAWRATE_P",
    "MC_ROLLRATE_I",
    "MC_PITCHRATE_I",
    "MC_YAWRATE_I",
    "MC_ROLLRATE_D",
    "MC_PITCHRATE_D",
    "MC_YAWRATE_D",
    "MC_ROLLRATE_K",
    "MC_PITCHRATE_K",
    "MC_YAWRATE_K",
    "MC_RR_INT_LIM",
    "MC_PR_INT_LIM",
    "MC_YR_INT_LIM",
    "IMU_DGYRO_CUTOFF",
];

impl Px4RateParams {
    /// Set one parameter by its PX4 name; `false` if the name is not one of [`NAMES`].
    pub fn set(&mut self, name: &str, value: f64) -> bool {
        match self.slot(name) {
            Some(v) => {
                *v = value;
                true
            }
            None => false,
        }
    }

    /// The value of one parameter by its PX4 name.
    pub fn get(&self, name: &str) -> Option<f64> {
        self.clone().slot(name).map(|v| *v)
    }

    /// Where the parameter `name` lives: [`NAMES`] is three per field (roll, pitch, yaw),
    /// then the D-term cutoff.
    fn slot(&mut self, name: &str) -> Option<&mut f64> {
        let i = NAMES.iter().position(|n| *n == name)?;
        let axis = i % 3;
        Some(match i / 3 {
            0 => &mut self.att_p[axis],
            1 => &mut self.rate_max_deg_s[axis],
            2 => &mut self.rate_p[axis],
            3 => &mut self.rate_i[axis],
            4 => &mut self.rate_d[axis],
            5 => &mut self.rate_k[axis],
            6 => &mut self.int_lim[axis],
            _ => &mut self.dgyro_cutoff_hz,
        })
    }
}

/// The physical torque of PX4's normalised torque 1 on each axis (roll, pitch, yaw), N·m,
/// for the plant's "+" rotors (module docs).
pub fn normalised_torque_n_m(rotors: &RotorParams) -> Vector3<f64> {
    let f_max = rotors.k_f * rotors.speed_max_rad_s.powi(2);
    let c = rotors.k_m / rotors.k_f;
    let rp = std::f64::consts::SQRT_2 * rotors.arm_m * f_max;
    Vector3::new(rp, rp, 4.0 * c * f_max)
}

impl InnerConfig {
    /// This config flying PX4's parameters `p` on `rotors`: the gains in acceleration units
    /// for the inertia the config is tuned for (`inertia_kg_m2`), the integrator limits as
    /// fractions of the mixer's authority (`d F_max`, `2 c F_max`).
    pub fn with_px4_params(self, p: &Px4RateParams, rotors: &RotorParams) -> Self {
        let tau1 = normalised_torque_n_m(rotors);
        let f_max = rotors.k_f * rotors.speed_max_rad_s.powi(2);
        let authority = [
            rotors.arm_m * f_max,
            rotors.arm_m * f_max,
            2.0 * rotors.k_m / rotors.k_f * f_max,
        ];
        let per_j = |k: [f64; 3]| -> [f64; 3] {
            std::array::from_fn(|j| k[j] * p.rate_k[j] * tau1[j] / self.inertia_kg_m2[j])
        };
        Self {
            att_p_per_s: p.att_p,
            max_rate_rad_s: p.rate_max_deg_s.map(f64::to_radians),
            rate_p_per_s: per_j(p.rate_p),
            rate_i_per_s2: per_j(p.rate_i),
            rate_d: per_j(p.rate_d),
            rate_i_limit_frac: std::array::from_fn(|j| p.int_lim[j] * tau1[j] / authority[j]),
            d_cutoff_hz: p.dgyro_cutoff_hz,
            i_factor_rate_rad_s: Some(400f64.to_radians()),
            ..self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::VehicleParams;

    #[test]
    fn given_the_plant_rotors_then_a_normalised_pitch_torque_of_one_is_two_rotors_at_one_over_root_two()
     {
        let r = VehicleParams::default().rotors;
        let f_max = r.k_f * r.speed_max_rad_s.powi(2);
        let t = normalised_torque_n_m(&r);
        // Front −F/√2, back +F/√2 on an arm d: 2 d F/√2.
        let want = 2.0 * r.arm_m * f_max / std::f64::consts::SQRT_2;
        assert!((t.y - want).abs() < 1e-12, "{} vs {want}", t.y);
        assert_eq!(t.x, t.y);
        // Yaw: every rotor at full ± output: 4 c F_max.
        assert!((t.z - 4.0 * r.k_m / r.k_f * f_max).abs() < 1e-12);
    }

    #[test]
    fn given_px4_defaults_then_the_gains_are_the_firmwares_in_acceleration_units() {
        let r = VehicleParams::default().rotors;
        let base = InnerConfig::for_vehicle(&r, [5e-3, 6e-3, 9e-3]);
        let p = Px4RateParams::default();
        let c = base.clone().with_px4_params(&p, &r);
        let t = normalised_torque_n_m(&r);
        assert_eq!(c.att_p_per_s, [4.0, 4.0, 2.8]);
        assert!((c.rate_p_per_s[1] - 0.15 * t.y / 6e-3).abs() < 1e-9);
        assert!((c.rate_i_per_s2[0] - 0.2 * t.x / 5e-3).abs() < 1e-9);
        assert!((c.rate_d[1] - 0.003 * t.y / 6e-3).abs() < 1e-12);
        assert_eq!(c.rate_d[2], 0.0);
        // INT_LIM 0.3 of PX4's unit, which is √2 of the mixer's d·F_max.
        assert!((c.rate_i_limit_frac[1] - 0.3 * std::f64::consts::SQRT_2).abs() < 1e-12);
        assert!((c.rate_i_limit_frac[2] - 0.6).abs() < 1e-12);
        assert!((c.max_rate_rad_s[0] - 220f64.to_radians()).abs() < 1e-12);
        assert_eq!(c.d_cutoff_hz, 20.0);
        // K scales P, I and D together.
        let mut k = p.clone();
        assert!(k.set("MC_PITCHRATE_K", 2.0));
        let c2 = base.with_px4_params(&k, &r);
        assert!((c2.rate_p_per_s[1] - 2.0 * c.rate_p_per_s[1]).abs() < 1e-9);
        assert!((c2.rate_i_per_s2[1] - 2.0 * c.rate_i_per_s2[1]).abs() < 1e-9);
        assert_eq!(c2.rate_p_per_s[0], c.rate_p_per_s[0]);
    }

    #[test]
    fn given_every_name_then_set_and_get_agree_and_unknown_names_are_refused() {
        let mut p = Px4RateParams::default();
        for (i, n) in NAMES.iter().enumerate() {
            let v = 100.0 + i as f64;
            assert!(p.set(n, v), "{n}");
            assert_eq!(p.get(n), Some(v), "{n}");
        }
        assert!(!p.set("MC_ROLLRATE_Q", 1.0));
        assert_eq!(p.get("MPC_XY_P"), None);
    }
}

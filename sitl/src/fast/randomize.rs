//! A scenario's `[randomize]` table: per-seed disturbances for Monte Carlo campaigns
//! (`osprey sitl --suite … --seeds 1..N`). Each key is a range `[lo, hi]` drawn uniformly,
//! once per seed, into the concrete scenario that seed flies ([`Scenario::for_seed`]):
//!
//! ```toml
//! [randomize]
//! wind_m_s = [0.0, 2.0]             # mean horizontal wind speed, direction uniform
//! gust_sigma_m_s = [0.0, 0.5]       # gust σ per horizontal axis (half that vertically)
//! payload_mass_scale = [0.8, 1.2]   # every picked mass × this
//! mocap_pos_sigma_m = [2e-4, 2e-3]  # Motive's position noise
//! mocap_att_sigma_rad = [0.0, 0.005]
//! mocap_latency_s = [0.004, 0.025]  # camera mid-exposure → companion
//! mocap_drop_prob = [0.0, 0.05]     # frames that never arrive
//! setpoint_latency_s = [0.002, 0.015]
//! thrust_loss = [0.0, 0.1]          # every rotor's thrust (a sagging battery, worn props)
//! arm_mount_offset_m = [0.0, 0.01]  # each axis of the arm mount moved by ±this
//! link_length_scale = [0.95, 1.05]  # each link's length (and CoM) × this
//! ```
//!
//! What the draws change is the *world* — the plant, Motive, the link — never what the
//! companion is told: its config, vehicle mass and arm model stay the nominal ones, as on a
//! real vehicle whose battery sags or whose arm was remounted a centimetre off. The emulated
//! autopilot's mixer is not told of a thrust loss either.
//!
//! Every key draws from its own stream (the flight's seed mixed with the key's name), so
//! adding a key to the table leaves the other keys' draws as they were, and a seed's draws
//! are the same on every machine and in every shard.

use serde::{Deserialize, Serialize};

use crate::motive::rng::Rng;

/// The `[randomize]` table: ranges, each `[lo, hi]` (`lo == hi` pins a value).
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RandomizeSpec {
    pub wind_m_s: Option<[f64; 2]>,
    pub gust_sigma_m_s: Option<[f64; 2]>,
    pub payload_mass_scale: Option<[f64; 2]>,
    pub mocap_pos_sigma_m: Option<[f64; 2]>,
    pub mocap_att_sigma_rad: Option<[f64; 2]>,
    pub mocap_latency_s: Option<[f64; 2]>,
    pub mocap_drop_prob: Option<[f64; 2]>,
    pub setpoint_latency_s: Option<[f64; 2]>,
    pub thrust_loss: Option<[f64; 2]>,
    pub arm_mount_offset_m: Option<[f64; 2]>,
    pub link_length_scale: Option<[f64; 2]>,
}

/// What the plant is built with beyond its vehicle file (drawn by `[randomize]`, or written
/// in a scenario's `[plant]` table to fly one such vehicle on purpose).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PlantChanges {
    /// Fraction of every rotor's thrust (and drag torque) lost from the start, [0, 0.5].
    pub thrust_loss: f64,
    /// The arm mount moved from the vehicle file's, body frame (FLU), m; each within ±0.05.
    pub arm_mount_offset_m: [f64; 3],
    /// Each link's length and CoM distance × this, link 1 then link 2; each in [0.5, 1.5].
    pub link_length_scale: [f64; 2],
}

impl Default for PlantChanges {
    fn default() -> Self {
        Self {
            thrust_loss: 0.0,
            arm_mount_offset_m: [0.0; 3],
            link_length_scale: [1.0; 2],
        }
    }
}

impl PlantChanges {
    pub fn is_none(&self) -> bool {
        *self == Self::default()
    }

    /// Why these changes are out of range, if they are.
    pub fn problem(&self) -> Option<String> {
        if !(self.thrust_loss.is_finite() && (0.0..=0.5).contains(&self.thrust_loss)) {
            return Some(format!(
                "plant.thrust_loss = {} must be in [0, 0.5]",
                self.thrust_loss
            ));
        }
        if !self
            .arm_mount_offset_m
            .iter()
            .all(|x| x.is_finite() && x.abs() <= 0.05)
        {
            return Some(format!(
                "plant.arm_mount_offset_m = {:?}: each must be within ±0.05 m",
                self.arm_mount_offset_m
            ));
        }
        if !self
            .link_length_scale
            .iter()
            .all(|x| x.is_finite() && (0.5..=1.5).contains(x))
        {
            return Some(format!(
                "plant.link_length_scale = {:?}: each must be in [0.5, 1.5]",
                self.link_length_scale
            ));
        }
        None
    }

    /// The vehicle as built: `nominal` with the mount moved and the links scaled (the
    /// thrust loss is the plant's, [`crate::plant::Plant::set_rotor_thrust_loss`]).
    pub fn apply(&self, nominal: &crate::plant::VehicleParams) -> crate::plant::VehicleParams {
        let mut p = nominal.clone();
        for (m, d) in p.arm.mount_b_m.iter_mut().zip(self.arm_mount_offset_m) {
            *m += d;
        }
        for (link, s) in [&mut p.arm.link1, &mut p.arm.link2]
            .into_iter()
            .zip(self.link_length_scale)
        {
            link.length_m *= s;
            link.com_m *= s;
        }
        p
    }
}

/// Limits of each key's range (the scenario's own validation checks the drawn scenario too).
const LIMITS: [(&str, f64, f64); 11] = [
    ("wind_m_s", 0.0, 15.0),
    ("gust_sigma_m_s", 0.0, 5.0),
    ("payload_mass_scale", 0.1, 3.0),
    ("mocap_pos_sigma_m", 0.0, 0.05),
    ("mocap_att_sigma_rad", 0.0, 0.1),
    ("mocap_latency_s", 0.0, 0.2),
    ("mocap_drop_prob", 0.0, 0.9),
    ("setpoint_latency_s", 0.0, 0.2),
    ("thrust_loss", 0.0, 0.5),
    ("arm_mount_offset_m", 0.0, 0.05),
    ("link_length_scale", 0.5, 1.5),
];

impl RandomizeSpec {
    fn ranges(&self) -> [(&'static str, Option<[f64; 2]>); 11] {
        [
            ("wind_m_s", self.wind_m_s),
            ("gust_sigma_m_s", self.gust_sigma_m_s),
            ("payload_mass_scale", self.payload_mass_scale),
            ("mocap_pos_sigma_m", self.mocap_pos_sigma_m),
            ("mocap_att_sigma_rad", self.mocap_att_sigma_rad),
            ("mocap_latency_s", self.mocap_latency_s),
            ("mocap_drop_prob", self.mocap_drop_prob),
            ("setpoint_latency_s", self.setpoint_latency_s),
            ("thrust_loss", self.thrust_loss),
            ("arm_mount_offset_m", self.arm_mount_offset_m),
            ("link_length_scale", self.link_length_scale),
        ]
    }

    pub fn is_empty(&self) -> bool {
        self.ranges().iter().all(|(_, r)| r.is_none())
    }

    /// Why the table is invalid, if it is: each range finite, `lo ≤ hi`, within its limits.
    pub fn problem(&self) -> Option<String> {
        for ((key, range), (_, min, max)) in self.ranges().iter().zip(LIMITS) {
            if let Some([lo, hi]) = range {
                if !(lo.is_finite() && hi.is_finite() && lo <= hi && *lo >= min && *hi <= max) {
                    return Some(format!(
                        "randomize.{key} = [{lo}, {hi}]: needs lo ≤ hi within [{min}, {max}]"
                    ));
                }
            }
        }
        None
    }

    /// The draws of one seed, in the table's key order (a key drawing several numbers, as
    /// the wind's direction or each mount axis, lists each under its own name).
    pub fn draw(&self, seed: u64) -> Vec<(String, f64)> {
        let mut out = Vec::new();
        for (key, range) in self.ranges() {
            let Some([lo, hi]) = range else { continue };
            let mut rng = Rng::new(seed ^ key_salt(key));
            let mut u = || lo + (hi - lo) * rng.uniform();
            match key {
                "wind_m_s" => {
                    let speed = u();
                    out.push((key.to_string(), speed));
                    let dir = 360.0 * Rng::new(seed ^ key_salt("wind_dir")).uniform();
                    out.push(("wind_dir_deg".to_string(), dir));
                }
                "arm_mount_offset_m" => {
                    // A magnitude in [lo, hi] per axis, with a random sign.
                    let mut sign = Rng::new(seed ^ key_salt("arm_mount_sign"));
                    for axis in ["x", "y", "z"] {
                        let s = if sign.uniform() < 0.5 { -1.0 } else { 1.0 };
                        out.push((format!("arm_mount_offset_{axis}_m"), s * u()));
                    }
                }
                "link_length_scale" => {
                    out.push(("link1_length_scale".to_string(), u()));
                    out.push(("link2_length_scale".to_string(), u()));
                }
                _ => out.push((key.to_string(), u())),
            }
        }
        out
    }
}

/// FNV-1a of a key's name: each key's own random stream.
fn key_salt(key: &str) -> u64 {
    key.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| {
        (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01b3)
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fast::{self, GainSet, RunOptions, Scenario};

    fn disturbed() -> Scenario {
        Scenario::load(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/suites/monte-carlo/lemniscate-disturbed.toml"
        ))
        .unwrap()
    }

    #[test]
    fn draws_stay_in_their_ranges_follow_the_seed_and_keep_other_keys_when_one_is_added() {
        let s = disturbed();
        let a = s.randomize.draw(7);
        assert_eq!(a, s.randomize.draw(7), "same seed, same draws");
        assert_ne!(a, s.randomize.draw(8), "another seed, other draws");
        let r = &s.randomize;
        for (k, v) in &a {
            let [lo, hi] = match k.as_str() {
                "wind_dir_deg" => [0.0, 360.0],
                k if k.starts_with("arm_mount_offset_") => [-0.01, 0.01],
                k if k.ends_with("_length_scale") => r.link_length_scale.unwrap(),
                "wind_m_s" => r.wind_m_s.unwrap(),
                "thrust_loss" => r.thrust_loss.unwrap(),
                "payload_mass_scale" => r.payload_mass_scale.unwrap(),
                _ => [0.0, 1.0],
            };
            assert!((lo..=hi).contains(v), "{k} = {v} outside [{lo}, {hi}]");
        }
        // One key alone draws what it drew beside the others.
        let only = RandomizeSpec {
            thrust_loss: r.thrust_loss,
            ..RandomizeSpec::default()
        };
        let alone = only.draw(7);
        let beside = a.iter().find(|(k, _)| k == "thrust_loss").unwrap();
        assert_eq!(alone, vec![beside.clone()]);
    }

    #[test]
    fn a_seed_flies_its_draws_in_the_world_and_the_companion_is_told_none_of_them() {
        let s = disturbed();
        let (d, draws) = s.for_seed(3).unwrap();
        let get = |k: &str| draws.iter().find(|(n, _)| n == k).unwrap().1;
        assert!(d.randomize.is_empty());
        let w = d.wind.mean_w_m_s;
        assert!(((w[0].hypot(w[1])) - get("wind_m_s")).abs() < 1e-12);
        assert_eq!(d.mocap.latency_s, get("mocap_latency_s"));
        assert_eq!(d.plant.thrust_loss, get("thrust_loss"));
        assert!((d.payload[0].mass_kg - 0.1 * get("payload_mass_scale")).abs() < 1e-12);
        let nominal = s.vehicle_params().unwrap();
        let built = d.plant_params().unwrap();
        assert!(
            (built.arm.link1.length_m - nominal.arm.link1.length_m * get("link1_length_scale"))
                .abs()
                < 1e-12
        );
        assert!(
            (built.arm.mount_b_m[2] - nominal.arm.mount_b_m[2] - get("arm_mount_offset_z_m")).abs()
                < 1e-12
        );
        // The companion's config comes from the scenario as written, draws or not.
        let base = osprey::config::Config::default();
        let a = fast::companion_config(&s, &base, GainSet::Default).unwrap();
        let b = fast::companion_config(&d, &base, GainSet::Default).unwrap();
        assert_eq!(format!("{a:?}"), format!("{b:?}"));
    }

    #[test]
    fn a_thrust_loss_the_companion_is_not_told_of_shows_in_its_mass_estimate() {
        // The adaptive law (eq. 27) lumps a thrust loss k into the mass: m̂ → m / (1 − k).
        let base = osprey::config::Config::default();
        let fly = |loss: f64| {
            let mut s = Scenario::load("hover-payload-steps").unwrap();
            s.payload.clear();
            s.plant.thrust_loss = loss;
            let cfg = fast::companion_config(&s, &base, GainSet::Default).unwrap();
            fast::run_named(&s, &cfg, "adaptive", &RunOptions::default())
                .unwrap()
                .card
        };
        let (clean, lossy) = (fly(0.0), fly(0.15));
        let (e0, e1) = (
            clean.mass_final_rel_err.unwrap(),
            lossy.mass_final_rel_err.unwrap(),
        );
        assert!(e0.abs() < 0.05, "nominal m̂ error {e0}");
        assert!(
            (e1 - (1.0 / 0.85 - 1.0)).abs() < 0.05,
            "m̂ error {e1} with a 15 % loss (expected ≈ {:.3})",
            1.0 / 0.85 - 1.0
        );
        assert!(!lossy.crashed && lossy.failsafes.is_empty(), "{lossy:?}");
    }

    #[test]
    fn bad_ranges_and_plant_changes_are_refused_by_name() {
        let text = std::fs::read_to_string(concat!(
            env!("CARGO_MANIFEST_DIR"),
            "/suites/monte-carlo/lemniscate-disturbed.toml"
        ))
        .unwrap();
        for (from, to, named) in [
            (
                "thrust_loss = [0.0, 0.08]",
                "thrust_loss = [0.2, 0.1]",
                "randomize.thrust_loss",
            ),
            (
                "wind_m_s = [0.0, 1.5]",
                "wind_m_s = [0.0, 99.0]",
                "randomize.wind_m_s",
            ),
            (
                "wind_m_s = [0.0, 1.5]",
                "wind_m_sx = [0.0, 1.0]",
                "wind_m_sx",
            ),
            (
                "\n[randomize]\n",
                "\n[plant]\nthrust_loss = 0.9\n\n[randomize]\n",
                "plant.thrust_loss",
            ),
        ] {
            let e = Scenario::from_toml_str("x", &text.replace(from, to)).unwrap_err();
            assert!(e.to_string().contains(named), "{named}: {e}");
        }
    }
}

//! Scenarios: what to fly, as TOML in `sitl/scenarios/` (built into the binary, so
//! `--scenario NAME` works from any directory; a path to another file works too).
//!
//! A scenario is take-off + one figure, an arm reference, payload events, mocap
//! imperfections and how to score. Every key is documented on its field; unknown keys are
//! errors. See `sitl/scenarios/paper-lemniscate.toml` for an example.

use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};

use super::randomize::{PlantChanges, RandomizeSpec};
use crate::inner::AttitudePath;
use crate::plant::VehicleParams;

/// The scenarios shipped in `sitl/scenarios/`.
pub const BUILTIN: [(&str, &str); 3] = [
    (
        "paper-lemniscate",
        include_str!("../../scenarios/paper-lemniscate.toml"),
    ),
    (
        "paper-minsnap",
        include_str!("../../scenarios/paper-minsnap.toml"),
    ),
    (
        "hover-payload-steps",
        include_str!("../../scenarios/hover-payload-steps.toml"),
    ),
];

/// The vehicles shipped in `sitl/vehicles/`.
pub const VEHICLES: [(&str, &str); 1] =
    [("f450-xh430", include_str!("../../vehicles/f450-xh430.toml"))];

#[derive(Debug, thiserror::Error)]
pub enum ScenarioError {
    #[error("unknown scenario `{name}` (built in: {known}); or give a path to a .toml file")]
    Unknown { name: String, known: String },
    #[error("cannot read scenario {path}: {source}")]
    Read {
        path: String,
        #[source]
        source: std::io::Error,
    },
    #[error("scenario {name}: {message}")]
    Parse { name: String, message: String },
    #[error("scenario {name}: {message}")]
    Invalid { name: String, message: String },
    #[error("scenario {name}: unknown vehicle `{vehicle}` (built in: f450-xh430)")]
    UnknownVehicle { name: String, vehicle: String },
    #[error("scenario {name}: vehicle: {source}")]
    Vehicle {
        name: String,
        #[source]
        source: crate::plant::ParamError,
    },
}

/// Take-off from where the vehicle rests on the ground.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TakeoffSpec {
    /// Height of the body origin to climb to, world z, m.
    pub height_m: f64,
    /// Duration of the (smoothstep) climb, s.
    pub duration_s: f64,
}

/// The figure flown after take-off, starting at the take-off's end point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum FigureSpec {
    /// Hold the take-off point.
    Hover,
    /// Gerono lemniscate centred on the take-off point (`traj::Lemniscate`).
    Lemniscate {
        half_x_m: f64,
        half_y_m: f64,
        period_s: f64,
        /// Phase-rate ramp from rest, s.
        ramp_s: f64,
    },
    /// Minimum snap through waypoints (offsets from the take-off point, m), then hold.
    Minsnap {
        waypoints_m: Vec<[f64; 3]>,
        /// Time of each segment, s (one fewer than waypoints).
        segment_s: Vec<f64>,
    },
}

/// A joint reference: piecewise linear through knots `[t_s, η1_rad, η2_rad]`, held after the
/// last one (the paper's η1d = 4.71 + 0.0175 t is a ramp between two knots).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ArmSpec {
    pub knots: Vec<[f64; 3]>,
    /// Profile velocity and acceleration of the servos (`arm.profile_*`), rad/s, rad/s².
    #[serde(default = "default_profile_velocity")]
    pub profile_velocity_rad_s: f64,
    #[serde(default = "default_profile_accel")]
    pub profile_accel_rad_s2: f64,
}

fn default_profile_velocity() -> f64 {
    2.0
}
fn default_profile_accel() -> f64 {
    15.0
}

impl ArmSpec {
    /// η_d(t) and η̇_d(t).
    pub fn reference(&self, t_s: f64) -> ([f64; 2], [f64; 2]) {
        let k = &self.knots;
        let Some(first) = k.first() else {
            return ([crate::plant::ARM_DOWN_RAD, 0.0], [0.0; 2]);
        };
        if t_s <= first[0] {
            return ([first[1], first[2]], [0.0; 2]);
        }
        for w in k.windows(2) {
            if let [a, b] = w {
                if t_s < b[0] {
                    let h = b[0] - a[0];
                    let u = (t_s - a[0]) / h;
                    let rate = [(b[1] - a[1]) / h, (b[2] - a[2]) / h];
                    return ([a[1] + u * (b[1] - a[1]), a[2] + u * (b[2] - a[2])], rate);
                }
            }
        }
        let last = k.last().unwrap_or(first);
        ([last[1], last[2]], [0.0; 2])
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PayloadAction {
    Pick,
    Drop,
}

/// A payload event: grab an object at rest at the end effector, or let it go.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PayloadEvent {
    pub t_s: f64,
    pub action: PayloadAction,
    /// Mass of a picked object, kg (ignored for a drop).
    #[serde(default)]
    pub mass_kg: f64,
    /// Its principal inertia about its CoM, kg·m² (default: a 5 cm cube of that mass).
    #[serde(default)]
    pub inertia_kg_m2: Option<[f64; 3]>,
}

/// Mocap as the companion receives it: Motive's rate, latency (camera mid-exposure → the
/// companion), noise, dropped frames.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MocapSpec {
    pub rate_hz: f64,
    pub latency_s: f64,
    pub pos_sigma_m: f64,
    pub att_sigma_rad: f64,
    /// Probability that a frame never arrives.
    pub drop_prob: f64,
}

impl Default for MocapSpec {
    /// The paper's 120 Hz; OptiTrack-class noise (0.5 mm, 0.1°) and 8 ms latency.
    fn default() -> Self {
        Self {
            rate_hz: 120.0,
            latency_s: 0.008,
            pos_sigma_m: 5e-4,
            att_sigma_rad: 0.1f64.to_radians(),
            drop_prob: 0.0,
        }
    }
}

/// The emulated autopilot and the link to it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AutopilotSpec {
    pub attitude: AttitudePath,
    /// Companion → autopilot setpoint delay (MAVLink over the serial link), s.
    pub setpoint_latency_s: f64,
    /// White noise on the autopilot's gyro rates, rad/s.
    pub gyro_sigma_rad_s: f64,
}

impl Default for AutopilotSpec {
    fn default() -> Self {
        Self {
            attitude: AttitudePath::Px4,
            setpoint_latency_s: 0.004,
            gyro_sigma_rad_s: 0.003,
        }
    }
}

/// How the flight is scored (`osprey::scorecard`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ScoreSpec {
    /// Start of the score window, s; default: the end of the take-off.
    pub from_s: Option<f64>,
    /// W of `pos_rms_pickdrop_m`, s.
    pub pickdrop_window_s: f64,
}

impl Default for ScoreSpec {
    fn default() -> Self {
        Self {
            from_s: None,
            pickdrop_window_s: 5.0,
        }
    }
}

/// One scenario file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Scenario {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub duration_s: f64,
    /// Seed of every random choice (mocap noise, drops, gyro noise); `--seed` overrides it.
    #[serde(default = "default_seed")]
    pub seed: u64,
    /// Built-in vehicle (`sitl/vehicles/NAME.toml`).
    #[serde(default = "default_vehicle")]
    pub vehicle: String,
    /// Plant integration / loop rate, Hz (≥ 1000).
    #[serde(default = "default_plant_rate")]
    pub plant_rate_hz: f64,
    pub takeoff: TakeoffSpec,
    pub figure: FigureSpec,
    /// The figure comes to rest this long before `duration_s` and the vehicle hovers there
    /// for the rest (then the wire mission lands): a flight ends at rest, as a pilot would
    /// land it. Default 2 s.
    #[serde(default = "default_end_hold")]
    pub end_hold_s: f64,
    pub arm: ArmSpec,
    #[serde(default)]
    pub payload: Vec<PayloadEvent>,
    #[serde(default)]
    pub mocap: MocapSpec,
    #[serde(default)]
    pub autopilot: AutopilotSpec,
    #[serde(default)]
    pub score: ScoreSpec,
    /// Wind on the plant (mean + gusts, world frame); calm by default.
    #[serde(default)]
    pub wind: crate::plant::WindParams,
    /// Overrides of the companion's config (`osprey::config::Config` keys), applied over the
    /// config file and gain set, e.g. `[config.position] mass_max_kg = 2.2`.
    #[serde(default)]
    pub config: toml::Table,
    /// Pass/fail checks on the flight's scorecard (`osprey::expect`): `KEY = "OP VALUE"`,
    /// e.g. `pos_rms_m = "<= 0.03"`, `failsafes = "== none"`. `osprey sitl` exits 1 when one
    /// fails.
    #[serde(default)]
    pub expect: std::collections::BTreeMap<String, String>,
    /// The plant as built beyond its vehicle file: a thrust loss, a moved arm mount, scaled
    /// links (what the companion is not told). None by default.
    #[serde(default, skip_serializing_if = "PlantChanges::is_none")]
    pub plant: PlantChanges,
    /// Per-seed disturbances drawn for each flight ([`super::randomize`]): ranges of wind,
    /// payload mass, mocap noise, latency and drops, thrust loss, arm mount and links.
    #[serde(default, skip_serializing_if = "RandomizeSpec::is_empty")]
    pub randomize: RandomizeSpec,
}

fn default_seed() -> u64 {
    1
}
fn default_vehicle() -> String {
    "f450-xh430".into()
}
fn default_plant_rate() -> f64 {
    1000.0
}
fn default_end_hold() -> f64 {
    2.0
}

impl Scenario {
    /// A built-in scenario by name, or a file by path.
    pub fn load(name_or_path: &str) -> Result<Self, ScenarioError> {
        if let Some((_, text)) = BUILTIN.iter().find(|(n, _)| *n == name_or_path) {
            return Self::from_toml_str(name_or_path, text);
        }
        let path = Path::new(name_or_path);
        if path.extension().is_some_and(|e| e == "toml") || path.exists() {
            let text = std::fs::read_to_string(path).map_err(|source| ScenarioError::Read {
                path: name_or_path.into(),
                source,
            })?;
            return Self::from_toml_str(name_or_path, &text);
        }
        Err(ScenarioError::Unknown {
            name: name_or_path.into(),
            known: BUILTIN.map(|(n, _)| n).join(", "),
        })
    }

    pub fn from_toml_str(name: &str, text: &str) -> Result<Self, ScenarioError> {
        let s: Self = toml::from_str(text).map_err(|e| ScenarioError::Parse {
            name: name.into(),
            message: e.to_string(),
        })?;
        s.validate()?;
        Ok(s)
    }

    pub fn vehicle_params(&self) -> Result<VehicleParams, ScenarioError> {
        let (_, text) = VEHICLES
            .iter()
            .find(|(n, _)| *n == self.vehicle)
            .ok_or_else(|| ScenarioError::UnknownVehicle {
                name: self.name.clone(),
                vehicle: self.vehicle.clone(),
            })?;
        VehicleParams::from_toml_str(text).map_err(|source| ScenarioError::Vehicle {
            name: self.name.clone(),
            source,
        })
    }

    /// The vehicle the plant is built with: the vehicle file's with the scenario's `[plant]`
    /// changes (the companion and the autopilot's mixer keep [`Self::vehicle_params`]).
    pub fn plant_params(&self) -> Result<VehicleParams, ScenarioError> {
        let nominal = self.vehicle_params()?;
        if self.plant.is_none() {
            return Ok(nominal);
        }
        let p = self.plant.apply(&nominal);
        p.validate().map_err(|source| ScenarioError::Vehicle {
            name: self.name.clone(),
            source,
        })?;
        Ok(p)
    }

    /// The concrete scenario flight `seed` flies: the `[randomize]` table drawn for that
    /// seed into the wind, payload, mocap, link and plant keys (the table itself emptied),
    /// with the draws by name. Without a table: the scenario as it is, no draws.
    pub fn for_seed(&self, seed: u64) -> Result<(Scenario, Vec<(String, f64)>), ScenarioError> {
        if self.randomize.is_empty() {
            return Ok((self.clone(), Vec::new()));
        }
        let draws = self.randomize.draw(seed);
        let mut s = self.clone();
        s.randomize = RandomizeSpec::default();
        let get = |k: &str| draws.iter().find(|(n, _)| n == k).map(|(_, v)| *v);
        if let Some(speed) = get("wind_m_s") {
            let dir = get("wind_dir_deg").unwrap_or(0.0).to_radians();
            s.wind.mean_w_m_s = [speed * dir.cos(), speed * dir.sin(), 0.0];
        }
        if let Some(g) = get("gust_sigma_m_s") {
            s.wind.gust_sigma_m_s = [g, g, 0.5 * g];
        }
        // The gusts' own stream follows the flight's seed, as the sensor noise does.
        if s.wind.gust_sigma_m_s.iter().any(|&g| g > 0.0) {
            s.wind.seed = seed ^ 0x7769_6e64;
        }
        if let Some(k) = get("payload_mass_scale") {
            for e in &mut s.payload {
                if e.action == PayloadAction::Pick {
                    e.mass_kg *= k;
                    if let Some(i) = &mut e.inertia_kg_m2 {
                        i.iter_mut().for_each(|x| *x *= k);
                    }
                }
            }
        }
        let m = &mut s.mocap;
        for (key, field) in [
            ("mocap_pos_sigma_m", &mut m.pos_sigma_m),
            ("mocap_att_sigma_rad", &mut m.att_sigma_rad),
            ("mocap_latency_s", &mut m.latency_s),
            ("mocap_drop_prob", &mut m.drop_prob),
        ] {
            if let Some(v) = get(key) {
                *field = v;
            }
        }
        if let Some(v) = get("setpoint_latency_s") {
            s.autopilot.setpoint_latency_s = v;
        }
        if let Some(v) = get("thrust_loss") {
            s.plant.thrust_loss = v;
        }
        for (i, axis) in ["x", "y", "z"].iter().enumerate() {
            if let Some(v) = get(&format!("arm_mount_offset_{axis}_m")) {
                s.plant.arm_mount_offset_m[i] += v;
            }
        }
        for (i, link) in ["link1", "link2"].iter().enumerate() {
            if let Some(v) = get(&format!("{link}_length_scale")) {
                s.plant.link_length_scale[i] *= v;
            }
        }
        s.validate()?;
        s.plant_params()?;
        Ok((s, draws))
    }

    /// How long the figure flies after the take-off before it holds at rest, s.
    pub fn figure_s(&self) -> f64 {
        self.duration_s - self.takeoff.duration_s - self.end_hold_s
    }

    /// The scenario's `[expect]` table as checks (validated when the scenario was read).
    pub fn expectations(&self) -> Vec<osprey::expect::Expectation> {
        self.expect
            .iter()
            .filter_map(|(k, c)| osprey::expect::Expectation::from_table_entry(k, c).ok())
            .collect()
    }

    /// Start of the score window, s.
    pub fn score_from_s(&self) -> f64 {
        self.score.from_s.unwrap_or(self.takeoff.duration_s)
    }

    fn validate(&self) -> Result<(), ScenarioError> {
        let bad = |m: String| {
            Err(ScenarioError::Invalid {
                name: self.name.clone(),
                message: m,
            })
        };
        for (k, c) in &self.expect {
            if let Err(e) = osprey::expect::Expectation::from_table_entry(k, c) {
                return bad(format!("[expect] {e}"));
            }
        }
        if let Some(p) = self.randomize.problem().or_else(|| self.plant.problem()) {
            return bad(p);
        }
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !pos(self.duration_s) || self.duration_s > 3600.0 {
            return bad(format!(
                "duration_s = {} must be in (0, 3600]",
                self.duration_s
            ));
        }
        if !(self.plant_rate_hz.is_finite() && (1000.0..=20000.0).contains(&self.plant_rate_hz)) {
            return bad("plant_rate_hz must be in [1000, 20000]".into());
        }
        if !pos(self.takeoff.height_m) || !pos(self.takeoff.duration_s) {
            return bad("takeoff.height_m and takeoff.duration_s must be > 0".into());
        }
        if !(self.end_hold_s.is_finite() && self.end_hold_s >= 0.0 && self.figure_s() > 0.0) {
            return bad(format!(
                "end_hold_s = {} must be ≥ 0 and leave the figure time: duration_s {} − \
                 takeoff {} − end_hold_s",
                self.end_hold_s, self.duration_s, self.takeoff.duration_s
            ));
        }
        if let FigureSpec::Lemniscate { ramp_s, .. } = &self.figure
            && self.figure_s() < 2.0 * ramp_s
        {
            return bad(format!(
                "the lemniscate flies {:.3} s (duration_s − takeoff − end_hold_s): too short \
                 to ramp up and down over ramp_s = {ramp_s} s each",
                self.figure_s()
            ));
        }
        let m = &self.mocap;
        if !(pos(m.rate_hz) && m.rate_hz <= 1000.0) {
            return bad("mocap.rate_hz must be in (0, 1000]".into());
        }
        if !(m.latency_s.is_finite() && (0.0..=0.2).contains(&m.latency_s)) {
            return bad("mocap.latency_s must be in [0, 0.2]".into());
        }
        if !(m.pos_sigma_m >= 0.0 && m.att_sigma_rad >= 0.0 && (0.0..1.0).contains(&m.drop_prob)) {
            return bad("mocap noise must be ≥ 0 and drop_prob in [0, 1)".into());
        }
        let a = &self.autopilot;
        if !((0.0..=0.2).contains(&a.setpoint_latency_s) && a.gyro_sigma_rad_s >= 0.0) {
            return bad("autopilot.setpoint_latency_s in [0, 0.2], gyro_sigma_rad_s ≥ 0".into());
        }
        if !pos(self.arm.profile_velocity_rad_s) || !pos(self.arm.profile_accel_rad_s2) {
            return bad("arm profile velocity and acceleration must be > 0".into());
        }
        let mut last_t = f64::NEG_INFINITY;
        for k in &self.arm.knots {
            if !k.iter().all(|x| x.is_finite()) || k[0] <= last_t {
                return bad("arm.knots must be finite with increasing times".into());
            }
            last_t = k[0];
        }
        if self.arm.knots.is_empty() {
            return bad("arm.knots needs at least one knot".into());
        }
        let mut held = false;
        let mut last_t = f64::NEG_INFINITY;
        for e in &self.payload {
            if !(e.t_s.is_finite() && e.t_s > last_t) {
                return bad("payload events must have increasing finite times".into());
            }
            last_t = e.t_s;
            match (e.action, held) {
                (PayloadAction::Pick, true) => {
                    return bad(format!("pick at {} s while holding one", e.t_s));
                }
                (PayloadAction::Drop, false) => {
                    return bad(format!("drop at {} s with nothing held", e.t_s));
                }
                (PayloadAction::Pick, false) if !(pos(e.mass_kg) && e.mass_kg <= 10.0) => {
                    return bad(format!("pick at {} s: mass_kg must be in (0, 10]", e.t_s));
                }
                _ => {}
            }
            held = e.action == PayloadAction::Pick;
        }
        if let FigureSpec::Minsnap {
            waypoints_m,
            segment_s,
        } = &self.figure
        {
            if waypoints_m.len() < 2 || segment_s.len() + 1 != waypoints_m.len() {
                return bad("figure.waypoints_m needs ≥ 2 points and one segment_s fewer".into());
            }
        }
        if !pos(self.score.pickdrop_window_s) {
            return bad("score.pickdrop_window_s must be > 0".into());
        }
        Ok(())
    }

    /// Offsets of a minimum-snap figure as vectors.
    pub fn waypoints(&self) -> Vec<Vector3<f64>> {
        match &self.figure {
            FigureSpec::Minsnap { waypoints_m, .. } => {
                waypoints_m.iter().map(|w| Vector3::from(*w)).collect()
            }
            _ => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_builtin_scenario_parses_and_validates() {
        for (name, _) in BUILTIN {
            let s = Scenario::load(name).unwrap();
            assert_eq!(s.name, name);
            s.vehicle_params().unwrap();
        }
    }

    #[test]
    fn the_paper_arm_reference_ramps_up_then_back() {
        let s = Scenario::load("paper-lemniscate").unwrap();
        let (eta, rate) = s.arm.reference(10.0);
        assert!((eta[0] - (4.71 + 0.175)).abs() < 1e-9 && (eta[1] - 0.175).abs() < 1e-9);
        assert!((rate[0] - 0.0175).abs() < 1e-12);
        let (eta, rate) = s.arm.reference(60.0);
        assert!((eta[0] - (4.71 + 0.0175 * 10.0)).abs() < 1e-9, "{eta:?}");
        assert!((rate[1] + 0.0175).abs() < 1e-12);
    }

    #[test]
    fn bad_scenarios_are_refused_with_the_reason() {
        let text = include_str!("../../scenarios/paper-lemniscate.toml");
        let e =
            Scenario::from_toml_str("x", &text.replace("duration_s = 70.0", "duration_s = -1.0"))
                .unwrap_err();
        assert!(e.to_string().contains("duration_s"), "{e}");
        let e = Scenario::from_toml_str("x", &format!("{text}\nbogus = 1\n")).unwrap_err();
        assert!(e.to_string().contains("bogus"), "{e}");
        assert!(matches!(
            Scenario::load("nope"),
            Err(ScenarioError::Unknown { .. })
        ));
    }
}

//! [`PlantVehicle`]: the emulated flight controller flying the coupled plant.
//!
//! ```text
//!  SET_ATTITUDE_TARGET            frames.rs                 inner loop (400 Hz)         plant
//!  q (FRD → NED), thrust ──▶ q (FLU → world) ──▶ quaternion P → rate PID → mixer ──▶ rotors
//!                                 ▲ attitude, gyro = the plant's truth (+ gyro noise)   │
//!  failsafe / hold: level + vertical-rate → thrust loop                                 │
//!  arm joints: the servo bus (`coupling::ServoJoints`) ◀──────────────── η, η̇ ──────────┘
//! ```
//!
//! * **Attitude and thrust** (PX4's OFFBOARD attitude setpoints, ArduPilot's GUIDED_NOGPS
//!   with GUID_OPTIONS bit 3): the quaternion is turned into the world/FLU attitude with
//!   `osprey::frames::world_flu_quat_from_ned_frd` — the inverse of what the companion
//!   applied — and handed to [`crate::inner::InnerLoop`] with the normalised thrust; the
//!   inner loop's thrust model maps it to newtons (`InnerConfig::for_vehicle`: full scale
//!   `4 k_F w_max²`, the same calibration the fast SITL gives the companion).
//! * **Climb rate** (ArduPilot without bit 3): 0.5 holds altitude, 1 climbs at
//!   `climb_rate_max_m_s`, 0 descends at `descent_rate_max_m_s`.
//! * **Land / failsafe** ([`ThrustCommand::Descend`]): the attitude the autopilot asks for is
//!   level at the current heading; the vertical-rate loop descends at `land_speed_m_s`.
//!   Once the plant is on its feet the motors drop to idle, and after `land_detect_s` on the
//!   ground [`Vehicle::landed`] is true: the flight controller disarms.
//! * **Disarmed** ([`ThrustCommand::Idle`]): motors off, loops reset.
//!
//! The vertical-rate loop is PX4's velocity controller on one axis (`MPC_Z_VEL_P_ACC` = 4 /s,
//! `MPC_Z_VEL_I_ACC` = 2 /s², integrating only within 0.3 m/s of the setpoint so that a
//! failsafe taken while climbing does not wind it up) around a hover thrust from the
//! configured mass, divided by the cosine of the tilt; the vertical velocity is the plant's truth (what the EKF's IMU + vision
//! fusion gives on a vehicle at rest under mocap, without its noise).
//!
//! The AHRS is the plant's truth (attitude) and truth plus white gyro noise (rates), as in
//! the fast SITL. Every random draw comes from `seed`.
//!
//! Time: `step(cmd, dt)` sub-steps the plant at ≤ `step_s`; the inner loop inside runs at its
//! own 400 Hz whatever the sub-step ([`crate::inner::InnerLoop::step`]). A `dt` above
//! `max_dt_s` (a wall-clock run on a loaded machine) is cut to `max_dt_s` and the rest
//! counted in [`PlantVehicleStats::dropped_s`].

use nalgebra::{UnitQuaternion, Vector3};
use osprey::frames;

use crate::coupling::ServoJoints;
use crate::inner::locked_arm_inertia;
use crate::inner::{AttitudeTarget, InnerConfig, InnerError, InnerLoop, Measured};
use crate::motive::rng::Rng;
use crate::plant::{Contact, Plant, PlantInput};

use super::vehicle::{ThrustCommand, Vehicle, VehicleCommand};

/// Settings of the emulated autopilot's loops around the plant.
#[derive(Debug, Clone, PartialEq)]
pub struct PlantVehicleConfig {
    pub inner: InnerConfig,
    /// Largest plant step, s (the servo coupling sub-steps further). Default 1 ms.
    pub step_s: f64,
    /// Longest `dt` honoured in one call, s; the rest is dropped and counted. Default 50 ms.
    pub max_dt_s: f64,
    /// Failsafe / LAND descent rate, m/s (ArduPilot LAND_SPEED 50 cm/s).
    pub land_speed_m_s: f64,
    /// Climb-rate thrust semantics: full stick up / down, m/s (PILOT_SPEED_UP, WPNAV_SPEED_DN).
    pub climb_rate_max_m_s: f64,
    pub descent_rate_max_m_s: f64,
    /// Vertical-rate loop: acceleration per m/s of error, 1/s, and its integral, 1/s².
    pub vz_p_per_s: f64,
    pub vz_i_per_s2: f64,
    /// Time on the ground before the land detector says landed, s.
    pub land_detect_s: f64,
    /// Mass the hover thrust is computed from, kg (PX4's MPC_THR_HOVER as tuned: the vehicle
    /// without payload). The integrator takes up the difference.
    pub hover_mass_kg: f64,
    /// White noise on the gyro rates, rad/s.
    pub gyro_sigma_rad_s: f64,
    pub seed: u64,
    /// Time constant of the hover-thrust estimator, s; 0 turns it off (hover thrust from
    /// `hover_mass_kg` only). PX4 runs one by default (`MPC_USE_HTE` = 1): airborne, in any
    /// mode, it learns the thrust that holds the vehicle as it is — payload, sagging battery —
    /// so that a LAND taken from a heavy or weak vehicle starts from the right thrust instead
    /// of falling at the integrator's pace.
    pub hover_estimator_tau_s: f64,
}

impl PlantVehicleConfig {
    /// For `plant` as built: the inner loop tuned for its locked-arm inertia and thrust
    /// ([`InnerConfig::for_vehicle`]), hover thrust from its mass without payload.
    pub fn for_plant(plant: &Plant) -> Self {
        let params = plant.params();
        let eta = plant.state().eta_rad;
        Self {
            inner: InnerConfig::for_vehicle(
                &params.rotors,
                locked_arm_inertia(plant.model(), &eta),
            ),
            step_s: 1e-3,
            max_dt_s: 0.05,
            land_speed_m_s: 0.5,
            climb_rate_max_m_s: 2.5,
            descent_rate_max_m_s: 1.5,
            vz_p_per_s: 4.0,
            vz_i_per_s2: 2.0,
            land_detect_s: 0.5,
            hover_mass_kg: params.total_mass_kg(),
            gyro_sigma_rad_s: 0.0,
            seed: 1,
            hover_estimator_tau_s: 2.0,
        }
    }
}

/// Why a [`PlantVehicle`] cannot be built.
#[derive(Debug, thiserror::Error)]
pub enum PlantVehicleError {
    #[error("inner loop: {0}")]
    Inner(#[from] InnerError),
    #[error("plant vehicle: {0}")]
    Config(String),
}

/// What the vehicle did (for tests and reports).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PlantVehicleStats {
    pub substeps: u64,
    /// Sub-steps in which the inner loop refused its input (the previous motors were held).
    pub inner_errors: u64,
    /// Plant steps refused (the state was kept).
    pub plant_errors: u64,
    pub last_plant_error: Option<String>,
    /// Time not simulated because a `dt` exceeded `max_dt_s`, s.
    pub dropped_s: f64,
}

/// The coupled plant with the autopilot's inner loop and the servo-driven arm.
#[derive(Debug)]
pub struct PlantVehicle {
    cfg: PlantVehicleConfig,
    plant: Plant,
    inner: InnerLoop,
    joints: Option<ServoJoints>,
    rng: Rng,
    vz_integ_m_s2: f64,
    /// The hover-thrust estimator's mass equivalent: commanded thrust × cos(tilt) / (g + a_z)
    /// low-passed while airborne, kg.
    hover_mass_est_kg: f64,
    grounded_s: f64,
    motors_rad_s: [f64; 4],
    target: Option<AttitudeTarget>,
    stats: PlantVehicleStats,
}

impl PlantVehicle {
    /// `joints`: the servo bus driving the arm; `None` leaves the joints unactuated (zero
    /// torque: the arm swings freely, hanging down at rest).
    pub fn new(
        plant: Plant,
        cfg: PlantVehicleConfig,
        joints: Option<ServoJoints>,
    ) -> Result<Self, PlantVehicleError> {
        let pos = |x: f64| x.is_finite() && x > 0.0;
        if !(pos(cfg.step_s) && cfg.step_s <= 0.01 && cfg.max_dt_s >= cfg.step_s) {
            return Err(PlantVehicleError::Config(format!(
                "step_s = {} must be in (0, 0.01] and max_dt_s = {} at least one step",
                cfg.step_s, cfg.max_dt_s
            )));
        }
        let rates = [
            cfg.land_speed_m_s,
            cfg.climb_rate_max_m_s,
            cfg.descent_rate_max_m_s,
            cfg.vz_p_per_s,
            cfg.hover_mass_kg,
        ];
        let nonneg = |x: f64| x.is_finite() && x >= 0.0;
        let ok = rates.iter().all(|x| pos(*x))
            && nonneg(cfg.vz_i_per_s2)
            && nonneg(cfg.land_detect_s)
            && nonneg(cfg.gyro_sigma_rad_s);
        if !ok {
            return Err(PlantVehicleError::Config(
                "speeds, gains and hover mass must be > 0; vz_i, land_detect_s, gyro sigma ≥ 0"
                    .into(),
            ));
        }
        let inner = InnerLoop::new(cfg.inner.clone(), &plant.params().rotors)?;
        Ok(Self {
            rng: Rng::new(cfg.seed ^ 0x0066_635f_6779_726f),
            hover_mass_est_kg: cfg.hover_mass_kg,
            cfg,
            plant,
            inner,
            joints,
            vz_integ_m_s2: 0.0,
            grounded_s: 0.0,
            motors_rad_s: [0.0; 4],
            target: None,
            stats: PlantVehicleStats::default(),
        })
    }

    pub fn plant(&self) -> &Plant {
        &self.plant
    }

    /// The plant, to attach or release a payload (or to read more of its truth).
    pub fn plant_mut(&mut self) -> &mut Plant {
        &mut self.plant
    }

    pub fn inner(&self) -> &InnerLoop {
        &self.inner
    }

    pub fn joints(&self) -> Option<&ServoJoints> {
        self.joints.as_ref()
    }

    pub fn config(&self) -> &PlantVehicleConfig {
        &self.cfg
    }

    pub fn stats(&self) -> &PlantVehicleStats {
        &self.stats
    }

    /// Motor speeds commanded in the last sub-step, rad/s.
    pub fn motor_cmd_rad_s(&self) -> [f64; 4] {
        self.motors_rad_s
    }

    /// What the inner loop was last asked to hold (world/FLU), `None` while disarmed.
    pub fn last_target(&self) -> Option<AttitudeTarget> {
        self.target
    }

    /// Normalised thrust that holds `hover_mass_kg` level.
    pub fn hover_thrust_norm(&self) -> f64 {
        let g = self.plant.env().gravity_m_s2;
        self.inner
            .thrust_model()
            .normalised(self.cfg.hover_mass_kg * g)
    }

    fn vertical(&mut self, vz_sp_m_s: f64, grounded: bool, h: f64) -> f64 {
        if grounded && vz_sp_m_s <= 0.0 {
            // On its feet and not asked to climb: motors at idle, nothing to integrate.
            self.vz_integ_m_s2 = 0.0;
            return 0.0;
        }
        let s = self.plant.state();
        let g = self.plant.env().gravity_m_s2;
        let e = vz_sp_m_s - s.vel_w_m_s.z;
        // Integrate only near the setpoint: a climb-to-descent transition (a failsafe taken
        // while climbing) would otherwise wind the integrator up and overshoot the land speed.
        if e.abs() < 0.3 {
            let lim = 0.3 * g;
            self.vz_integ_m_s2 =
                (self.vz_integ_m_s2 + self.cfg.vz_i_per_s2 * e * h).clamp(-lim, lim);
        }
        let acc = self.cfg.vz_p_per_s * e + self.vz_integ_m_s2;
        let cos_tilt = (s.att_bw * Vector3::z()).z.max(0.5);
        let thrust_n = self.hover_mass_est_kg * (g + acc).max(0.0) / cos_tilt;
        self.inner
            .thrust_model()
            .normalised(thrust_n)
            .clamp(0.0, 1.0)
    }

    /// The hover-thrust estimator's mass equivalent, kg.
    pub fn hover_mass_estimate_kg(&self) -> f64 {
        self.hover_mass_est_kg
    }

    /// One airborne sub-step of the hover-thrust estimator: the mass the commanded thrust
    /// would hold at the measured vertical acceleration, low-passed.
    fn update_hover_estimate(&mut self, u: f64, vz_before: f64, h: f64) {
        let s = self.plant.state();
        if !(u.is_finite() && h > 0.0) || self.plant.contact() != Contact::Airborne {
            return;
        }
        let g = self.plant.env().gravity_m_s2;
        let a_z = (s.vel_w_m_s.z - vz_before) / h;
        let cos_tilt = (s.att_bw * Vector3::z()).z;
        // Only near a steady hover: level, slow rates, thrust off its limits, small vertical
        // acceleration. Elsewhere the motors do not deliver the commanded collective (the
        // mixer gives attitude priority, the rotors lag) and the quotient is biased: a
        // starved real-time run (a loaded machine) once drove it to twice the mass, and the
        // LAND that followed climbed to 5 m.
        let steady = cos_tilt > 0.97
            && s.rate_b_rad_s.norm() < 0.5
            && (0.1..0.9).contains(&u)
            && a_z.abs() < 0.2 * g
            && s.vel_w_m_s.z.abs() < 1.0;
        if !steady || !(g + a_z).is_finite() {
            return;
        }
        let m = self.inner.thrust_model().thrust_n(u) * cos_tilt / (g + a_z);
        let k = (h / self.cfg.hover_estimator_tau_s).min(1.0);
        // Bounded so that the vertical-rate loop's integrator (± 0.3 g) can still correct a
        // wrong estimate: a LAND from a 1.3× estimate descends, it does not climb.
        let (lo, hi) = (0.7 * self.cfg.hover_mass_kg, 1.3 * self.cfg.hover_mass_kg);
        self.hover_mass_est_kg =
            (self.hover_mass_est_kg + k * (m - self.hover_mass_est_kg)).clamp(lo, hi);
    }

    fn substep(&mut self, cmd: &VehicleCommand, h: f64) {
        let grounded = self.plant.contact() == Contact::Grounded;
        // Drawn every sub-step, armed or not, so that the noise at a given simulated time
        // does not depend on when the vehicle was armed.
        let gyro = if self.cfg.gyro_sigma_rad_s > 0.0 {
            Vector3::new(
                self.rng.gaussian(),
                self.rng.gaussian(),
                self.rng.gaussian(),
            ) * self.cfg.gyro_sigma_rad_s
        } else {
            Vector3::zeros()
        };
        let thrust_norm = match cmd.thrust {
            ThrustCommand::Idle => None,
            ThrustCommand::Normalised(u) => Some(if u.is_finite() {
                u.clamp(0.0, 1.0)
            } else {
                f64::NAN
            }),
            ThrustCommand::ClimbRate(c) => {
                let c = if c.is_finite() {
                    c.clamp(0.0, 1.0)
                } else {
                    0.5
                };
                let vz = if c >= 0.5 {
                    (c - 0.5) * 2.0 * self.cfg.climb_rate_max_m_s
                } else {
                    (c - 0.5) * 2.0 * self.cfg.descent_rate_max_m_s
                };
                Some(self.vertical(vz, grounded, h))
            }
            ThrustCommand::Descend => Some(self.vertical(-self.cfg.land_speed_m_s, grounded, h)),
            ThrustCommand::Motors(_) => None,
        };
        let motors = match (thrust_norm, cmd.thrust) {
            (_, ThrustCommand::Motors(m)) => {
                self.target = None;
                if m.iter().all(|w| w.is_finite()) {
                    m
                } else {
                    self.stats.inner_errors += 1;
                    self.motors_rad_s
                }
            }
            (None, _) => {
                self.inner.reset();
                self.vz_integ_m_s2 = 0.0;
                self.target = None;
                [0.0; 4]
            }
            (Some(u), _) => {
                let s = self.plant.state();
                let meas = Measured {
                    att_w_flu: s.att_bw,
                    rate_b_rad_s: s.rate_b_rad_s + gyro,
                };
                let target = AttitudeTarget {
                    att_w_flu: frames::world_flu_quat_from_ned_frd(&cmd.q_ned_frd),
                    thrust_norm: u,
                };
                self.target = Some(target);
                match self.inner.step(&target, &meas, h) {
                    Ok(c) => c.motor_rad_s,
                    Err(_) => {
                        self.stats.inner_errors += 1;
                        self.motors_rad_s
                    }
                }
            }
        };
        self.motors_rad_s = motors;
        let vz_before = self.plant.state().vel_w_m_s.z;
        let r = match self.joints.as_mut() {
            Some(j) => j.step(&mut self.plant, motors, h),
            None => self.plant.step(
                &PlantInput {
                    motor_cmd_rad_s: motors,
                    joint_torque_nm: [0.0; 2],
                },
                h,
            ),
        };
        if let Err(e) = r {
            self.stats.plant_errors += 1;
            self.stats.last_plant_error = Some(e.to_string());
        }
        self.stats.substeps += 1;
        if let (Some(u), false, true) =
            (thrust_norm, grounded, self.cfg.hover_estimator_tau_s > 0.0)
        {
            self.update_hover_estimate(u, vz_before, h);
        }
        if self.plant.contact() == Contact::Grounded {
            self.grounded_s += h;
        } else {
            self.grounded_s = 0.0;
        }
    }
}

impl Vehicle for PlantVehicle {
    fn rotor_speeds_rad_s(&self) -> Option<Vec<f64>> {
        Some(self.plant.state().motor_rad_s.to_vec())
    }

    fn rotor_speed_max_rad_s(&self) -> Option<f64> {
        Some(self.plant.params().rotors.speed_max_rad_s)
    }

    fn step(&mut self, cmd: &VehicleCommand, dt_s: f64) {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            return;
        }
        let dt = if dt_s > self.cfg.max_dt_s {
            self.stats.dropped_s += dt_s - self.cfg.max_dt_s;
            self.cfg.max_dt_s
        } else {
            dt_s
        };
        let n = (dt / self.cfg.step_s - 1e-9).ceil().max(1.0) as usize;
        let h = dt / n as f64;
        for _ in 0..n {
            self.substep(cmd, h);
        }
    }

    fn attitude_ned_frd(&self) -> UnitQuaternion<f64> {
        frames::ned_frd_quat_from_world_flu(&self.plant.state().att_bw)
    }

    fn rates_frd_rad_s(&self) -> Vector3<f64> {
        frames::rate_frd_from_flu(self.plant.state().rate_b_rad_s)
    }

    fn landed(&self) -> bool {
        self.plant.contact() == Contact::Grounded && self.grounded_s >= self.cfg.land_detect_s
    }
    fn flying(&self) -> bool {
        !self.landed()
    }

    fn on_arm(&mut self) {
        self.inner.reset();
        self.vz_integ_m_s2 = 0.0;
        self.hover_mass_est_kg = self.cfg.hover_mass_kg;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plant::{EnvironmentParams, VehicleParams};

    fn vehicle() -> PlantVehicle {
        let plant = Plant::new(VehicleParams::default(), EnvironmentParams::default()).unwrap();
        let cfg = PlantVehicleConfig::for_plant(&plant);
        PlantVehicle::new(plant, cfg, None).unwrap()
    }

    fn level() -> UnitQuaternion<f64> {
        UnitQuaternion::identity()
    }

    #[test]
    fn given_idle_when_stepped_then_the_motors_are_off_and_the_plant_stays_down() {
        let mut v = vehicle();
        let z0 = v.plant().state().pos_w_m.z;
        let idle = VehicleCommand {
            q_ned_frd: level(),
            thrust: ThrustCommand::Idle,
        };
        for _ in 0..100 {
            v.step(&idle, 0.01);
        }
        assert_eq!(v.motor_cmd_rad_s(), [0.0; 4]);
        assert!(v.plant().state().motor_rad_s.iter().all(|w| w.abs() < 1e-9));
        assert!((v.plant().state().pos_w_m.z - z0).abs() < 1e-12);
        assert!(v.landed());
    }

    #[test]
    fn given_hover_thrust_plus_ten_percent_when_flown_then_it_lifts_off_and_climbs_level() {
        let mut v = vehicle();
        let z0 = v.plant().state().pos_w_m.z;
        let u = v.hover_thrust_norm() * 1.1;
        let cmd = VehicleCommand {
            q_ned_frd: level(),
            thrust: ThrustCommand::Normalised(u),
        };
        for _ in 0..200 {
            v.step(&cmd, 0.01);
        }
        let s = v.plant().state();
        assert!(s.pos_w_m.z > z0 + 0.3, "z = {}", s.pos_w_m.z);
        assert!(s.vel_w_m_s.z > 0.2);
        assert!(frames::tilt_rad(&s.att_bw) < 0.02);
        assert!(!v.landed());
        assert_eq!(v.stats().inner_errors + v.stats().plant_errors, 0);
    }

    #[test]
    fn given_descend_from_the_air_when_flown_then_it_sinks_at_the_land_speed_and_lands() {
        let mut v = vehicle();
        let u = v.hover_thrust_norm() * 1.15;
        let up = VehicleCommand {
            q_ned_frd: level(),
            thrust: ThrustCommand::Normalised(u),
        };
        for _ in 0..150 {
            v.step(&up, 0.01);
        }
        assert!(v.plant().contact() == Contact::Airborne);
        let down = VehicleCommand {
            q_ned_frd: level(),
            thrust: ThrustCommand::Descend,
        };
        let mut vz_mid = Vec::new();
        for k in 0..2000 {
            v.step(&down, 0.01);
            if (200..250).contains(&k) && v.plant().contact() == Contact::Airborne {
                vz_mid.push(v.plant().state().vel_w_m_s.z);
            }
            if v.landed() {
                break;
            }
        }
        assert!(
            v.landed(),
            "never landed: z = {}",
            v.plant().state().pos_w_m.z
        );
        assert!(!vz_mid.is_empty());
        for vz in vz_mid {
            assert!((vz + 0.5).abs() < 0.05, "descent rate {vz}");
        }
        let td = v.plant().last_touchdown().unwrap();
        assert!(td.speed_m_s < 0.6, "touchdown at {} m/s", td.speed_m_s);
    }

    #[test]
    fn given_climb_rate_commands_when_flown_then_full_stick_climbs_and_mid_stick_holds() {
        // ArduPilot without GUID_OPTIONS bit 3: thrust 1 = climb at PILOT_SPEED_UP, 0.5 = hold.
        let mut v = vehicle();
        let cmd = |c| VehicleCommand {
            q_ned_frd: level(),
            thrust: ThrustCommand::ClimbRate(c),
        };
        for _ in 0..50 {
            v.step(&cmd(0.5), 0.01);
        }
        assert_eq!(
            v.plant().contact(),
            Contact::Grounded,
            "mid stick on the ground"
        );
        for _ in 0..200 {
            v.step(&cmd(1.0), 0.01);
        }
        let vz = v.plant().state().vel_w_m_s.z;
        assert!((vz - 2.5).abs() < 0.1, "climb rate {vz}");
        for _ in 0..300 {
            v.step(&cmd(0.5), 0.01);
        }
        let z = v.plant().state().pos_w_m.z;
        for _ in 0..100 {
            v.step(&cmd(0.5), 0.01);
        }
        let s = v.plant().state();
        assert!(s.vel_w_m_s.z.abs() < 0.02, "hold: vz {}", s.vel_w_m_s.z);
        assert!(
            (s.pos_w_m.z - z).abs() < 0.02,
            "hold: drifted {} m",
            s.pos_w_m.z - z
        );
    }
}

//! The emulated autopilot's inner loop: attitude + normalised thrust (what
//! SET_ATTITUDE_TARGET carries) → motor speed commands for the plant's rotors.
//!
//! Two attitude paths, chosen by [`AttitudePath`]:
//!
//! * **PX4** (default): PX4's cascade as the Pixhawk runs it — the quaternion P law of
//!   [`attitude_p`] (`MC_ROLL_P`…) gives a body-rate setpoint, a rate PID (`MC_ROLLRATE_P/I/D`,
//!   D on the measured rate through a low-pass, integrator frozen while the mixer saturates
//!   that axis) gives an angular acceleration, scaled by the vehicle's inertia into a torque.
//!   PX4's gains are in normalised actuator units, which depend on the airframe; ours are in
//!   rad/s² per rad/s so that one set suits any vehicle whose inertia is given
//!   (`inertia_kg_m2`: the autopilot's tuning, not the plant's truth). [`px4_params`] maps
//!   PX4's parameters into them through PX4's control allocation for the vehicle's rotors;
//!   [`InnerConfig::for_vehicle`] flies PX4 main's defaults, as the firmware does.
//! * **ArduPilot**: Copter's attitude controller with its default parameters
//!   ([`ardupilot_att`]: input shaping, sqrt-controller angle P with rate feedforward, rate
//!   PID in normalised output on the filtered gyro), its output times the mixer's torque
//!   authority — what the emulated ArduPilot flies.
//! * **Adaptive**: the paper's attitude law (`osprey::control::attitude::AttitudeLaw`, eqs.
//!   21–22, 24–26, 28–29, 31) outputs body torques directly — the "torque path" that the
//!   Pixhawk cannot offer but an emulated autopilot can (DESIGN.md, "Pixhawk path").
//!
//! Both feed the [`mixer`], which keeps roll/pitch under motor saturation. The collective
//! thrust is `F = ThrustModel(u)`, the same model (`position.thrust_full_scale_n`,
//! `position.thrust_curve`) the position law inverts, so the normalised thrust means what the
//! companion thinks it means when the two are calibrated alike (as a user does from a hover).
//!
//! The loop runs at `rate_hz` (PX4: 400 Hz) whatever the caller's step: [`InnerLoop::step`]
//! accumulates time and recomputes the command once a control period has passed, holding it
//! in between, as a flight controller's fixed-rate loop does under a faster plant.
//!
//! Pure: no I/O, no clock; `step(setpoint, measured, dt) -> motor commands`.

pub mod ardupilot_att;
pub mod attitude_p;
pub mod mixer;
pub mod px4_params;

use nalgebra::{UnitQuaternion, Vector3};
use osprey::control::ControlError;
use osprey::control::attitude::{AttitudeGains, AttitudeLaw, AttitudeSetpoint};
use osprey::control::thrust_model::ThrustModel;

use crate::plant::RotorParams;
pub use mixer::{Mix, Mixer};

/// Which law turns the attitude setpoint into torque.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum AttitudePath {
    /// PX4's quaternion P → rate PID.
    #[default]
    Px4,
    /// ArduPilot Copter's shaped attitude target → sqrt-controller angle P → rate PID.
    Ardupilot,
    /// The paper's adaptive/robust attitude law (torque out).
    Adaptive,
}

impl AttitudePath {
    pub fn name(self) -> &'static str {
        match self {
            AttitudePath::Px4 => "px4",
            AttitudePath::Ardupilot => "ardupilot",
            AttitudePath::Adaptive => "adaptive",
        }
    }
}

/// Gains and limits of the inner loop. Rate-loop gains are per axis (roll, pitch, yaw).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct InnerConfig {
    pub path: AttitudePath,
    /// Control rate, Hz (PX4's rate loop: 400 Hz on the Pixhawk 4 class).
    pub rate_hz: f64,
    /// MC_ROLL_P, MC_PITCH_P, MC_YAW_P, 1/s (PX4's defaults are 6.5, 6.5, 2.8).
    pub att_p_per_s: [f64; 3],
    /// MC_ROLLRATE_MAX… (PX4: 220, 220, 200 °/s), rad/s.
    pub max_rate_rad_s: [f64; 3],
    /// Rate P: angular acceleration per rate error, 1/s.
    pub rate_p_per_s: [f64; 3],
    /// Rate I, 1/s².
    pub rate_i_per_s2: [f64; 3],
    /// Rate D (on the measured rate), dimensionless (rad/s² per rad/s²·s).
    pub rate_d: [f64; 3],
    /// Integrator limit as a fraction of the axis's torque authority (PX4 MC_RR_INT_LIM,
    /// MC_PR_INT_LIM, MC_YR_INT_LIM: 0.3 of the normalised torque).
    pub rate_i_limit_frac: [f64; 3],
    /// Low-pass cutoff of the D term, Hz (PX4 IMU_DGYRO_CUTOFF: 20 Hz in PX4 main).
    pub d_cutoff_hz: f64,
    /// PX4's integrator factor: a rate error `e` is integrated times `1 − (e / this)²`
    /// (`RateControl::updateIntegral`: 400 °/s), rad/s; `None`: all of it.
    pub i_factor_rate_rad_s: Option<f64>,
    /// The inertia the rate loop is tuned for, kg·m² (body x, y, z).
    pub inertia_kg_m2: [f64; 3],
    /// Collective thrust at normalised thrust 1, N, and the curve k (see `ThrustModel`).
    pub thrust_full_scale_n: f64,
    pub thrust_curve: f64,
    /// Lowest motor speed while armed, rad/s (PX4 keeps armed motors at idle).
    pub idle_speed_rad_s: f64,
    /// Gains of the adaptive path (the paper's Sec. IV-A1 set by default).
    pub adaptive: AttitudeGains,
    /// Parameters of the ArduPilot path (Copter's defaults).
    pub ardupilot: ardupilot_att::ArdupilotGains,
}

impl Default for InnerConfig {
    /// Osprey's own tune for the paper's vehicle (the emulator's inner loop until PX4 SITL
    /// was flown, kept for the trainer whose policies learned against it): rate P 40
    /// (crossover ≈ 25 rad/s, ≈ 45° phase margin with the 40 ms motors and the 400 Hz loop),
    /// rate I 20, attitude P 8 in roll/pitch, PX4's yaw gains and rate limits. Inertia and
    /// thrust model are the paper's frame. What the firmware flies is
    /// [`InnerConfig::for_vehicle`]: PX4's default parameters on the vehicle's rotors.
    fn default() -> Self {
        Self {
            path: AttitudePath::Px4,
            rate_hz: 400.0,
            att_p_per_s: [8.0, 8.0, 2.8],
            max_rate_rad_s: [
                220f64.to_radians(),
                220f64.to_radians(),
                200f64.to_radians(),
            ],
            rate_p_per_s: [40.0, 40.0, 10.0],
            rate_i_per_s2: [20.0, 20.0, 5.0],
            rate_d: [0.0; 3],
            rate_i_limit_frac: [0.3, 0.3, 0.3],
            d_cutoff_hz: 30.0,
            i_factor_rate_rad_s: None,
            inertia_kg_m2: [5e-3, 5e-3, 9e-3],
            thrust_full_scale_n: 4.0 * 1.42e-5 * 800.0 * 800.0,
            thrust_curve: 0.0,
            idle_speed_rad_s: 100.0,
            adaptive: AttitudeGains::default(),
            ardupilot: ardupilot_att::ArdupilotGains::default(),
        }
    }
}

impl InnerConfig {
    /// PX4 as the firmware flies a vehicle out of the box: PX4 main's default attitude and
    /// rate parameters ([`px4_params::Px4RateParams::default`]) through PX4's control
    /// allocation on `rotors`, expressed for the vehicle's rotational inertia (kg·m²) and
    /// its full-scale thrust `4 k_F w_max²` (the thrust model the mixer realises).
    ///
    /// Flown against PX4 SITL on the same plant (a 0.5 kg pick at full reach, `osprey tune`'s
    /// hover-reach case), this loop's pitch follows the firmware's within ≈ 2° through the
    /// ±22° swing that follows the pick (sitl/firmware/README.md); the tune of
    /// [`InnerConfig::default`] recovered in a second and hid it.
    pub fn for_vehicle(rotors: &RotorParams, inertia_kg_m2: [f64; 3]) -> Self {
        Self::osprey_tune_for_vehicle(rotors, inertia_kg_m2)
            .with_px4_params(&px4_params::Px4RateParams::default(), rotors)
    }

    /// Osprey's own tune ([`InnerConfig::default`]) on a vehicle: its inertia and full-scale
    /// thrust. The trainer's inner loop (`train::env`): its policies were trained with it.
    pub fn osprey_tune_for_vehicle(rotors: &RotorParams, inertia_kg_m2: [f64; 3]) -> Self {
        Self {
            inertia_kg_m2,
            thrust_full_scale_n: 4.0 * rotors.k_f * rotors.speed_max_rad_s.powi(2),
            ..Self::default()
        }
    }
}

/// What the autopilot is asked to hold (SET_ATTITUDE_TARGET's content, in world/FLU).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AttitudeTarget {
    /// Body FLU → world.
    pub att_w_flu: UnitQuaternion<f64>,
    /// Normalised collective thrust, 0..1.
    pub thrust_norm: f64,
}

/// What the autopilot measures of itself (its AHRS attitude and gyro rates).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Measured {
    pub att_w_flu: UnitQuaternion<f64>,
    /// Body FLU, rad/s.
    pub rate_b_rad_s: Vector3<f64>,
}

/// The inner loop's output, held between control updates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MotorCommand {
    pub motor_rad_s: [f64; 4],
    /// Collective thrust and torque the motors are commanded to give (after desaturation).
    pub thrust_n: f64,
    pub torque_b_n_m: Vector3<f64>,
    /// Torque the attitude law asked for, before the mixer.
    pub torque_request_b_n_m: Vector3<f64>,
    pub rate_sp_b_rad_s: Vector3<f64>,
    pub saturated: bool,
}

/// Why a step was refused (counted; the previous command is held).
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum InnerError {
    #[error("non-finite {0}")]
    NonFinite(&'static str),
    #[error("time step {0} s must be finite and > 0")]
    BadTimeStep(f64),
    #[error("invalid inner-loop config: {0}")]
    Config(String),
    #[error("attitude law: {0}")]
    Law(#[from] ControlError),
}

/// The emulated autopilot's attitude + rate loop and mixer.
#[derive(Debug, Clone)]
pub struct InnerLoop {
    cfg: InnerConfig,
    thrust: ThrustModel,
    mixer: Mixer,
    law: Option<AttitudeLaw>,
    ardupilot: Option<ardupilot_att::ArdupilotAttitude>,
    period_s: f64,
    i_limit: Vector3<f64>,
    phase_s: f64,
    since_update_s: f64,
    integ: Vector3<f64>,
    prev_rate: Option<Vector3<f64>>,
    d_filt: Vector3<f64>,
    last_mix: Option<Mix>,
    out: MotorCommand,
    updates: u64,
    errors: u64,
}

fn v3(a: [f64; 3]) -> Vector3<f64> {
    Vector3::from(a)
}

impl InnerLoop {
    pub fn new(cfg: InnerConfig, rotors: &RotorParams) -> Result<Self, InnerError> {
        let bad = |s: &str| InnerError::Config(s.to_string());
        if !(cfg.rate_hz.is_finite() && cfg.rate_hz > 0.0) {
            return Err(bad("rate_hz must be > 0"));
        }
        let all_pos = |a: &[f64; 3]| a.iter().all(|x| x.is_finite() && *x > 0.0);
        let all_nonneg = |a: &[f64; 3]| a.iter().all(|x| x.is_finite() && *x >= 0.0);
        if !(all_pos(&cfg.att_p_per_s)
            && all_pos(&cfg.max_rate_rad_s)
            && all_pos(&cfg.rate_p_per_s)
            && all_pos(&cfg.inertia_kg_m2))
        {
            return Err(bad(
                "attitude P, rate limits, rate P and inertia must be > 0",
            ));
        }
        if !(all_nonneg(&cfg.rate_i_per_s2)
            && all_nonneg(&cfg.rate_d)
            && all_nonneg(&cfg.rate_i_limit_frac))
        {
            return Err(bad("rate I, D and integrator limits must be ≥ 0"));
        }
        if !(cfg.d_cutoff_hz.is_finite() && cfg.d_cutoff_hz > 0.0) {
            return Err(bad("d_cutoff_hz must be > 0"));
        }
        let thrust = ThrustModel::new(cfg.thrust_full_scale_n, cfg.thrust_curve)
            .ok_or_else(|| bad("thrust model"))?;
        let law = match cfg.path {
            AttitudePath::Px4 | AttitudePath::Ardupilot => None,
            AttitudePath::Adaptive => Some(AttitudeLaw::new(&cfg.adaptive)?),
        };
        let ardupilot = (cfg.path == AttitudePath::Ardupilot)
            .then(|| ardupilot_att::ArdupilotAttitude::new(cfg.ardupilot.clone()));
        let mixer = Mixer::new(rotors, cfg.idle_speed_rad_s);
        // The integrator's limit in rad/s²: the fraction of the axis's torque authority
        // (one rotor pair from zero to full: d·F_max in roll/pitch, 2c·F_max in yaw) over J.
        let authority = mixer.torque_authority_n_m();
        let i_limit =
            Vector3::from_fn(|j, _| cfg.rate_i_limit_frac[j] * authority[j] / cfg.inertia_kg_m2[j]);
        let idle = mixer.mix(0.0, &Vector3::zeros());
        Ok(Self {
            period_s: 1.0 / cfg.rate_hz,
            i_limit,
            thrust,
            mixer,
            law,
            ardupilot,
            phase_s: f64::INFINITY,
            since_update_s: 0.0,
            integ: Vector3::zeros(),
            prev_rate: None,
            d_filt: Vector3::zeros(),
            last_mix: None,
            out: MotorCommand {
                motor_rad_s: idle.motor_rad_s,
                thrust_n: idle.thrust_n,
                torque_b_n_m: Vector3::zeros(),
                torque_request_b_n_m: Vector3::zeros(),
                rate_sp_b_rad_s: Vector3::zeros(),
                saturated: false,
            },
            updates: 0,
            errors: 0,
            cfg,
        })
    }

    pub fn config(&self) -> &InnerConfig {
        &self.cfg
    }

    pub fn thrust_model(&self) -> ThrustModel {
        self.thrust
    }

    /// Control updates run so far.
    pub fn update_count(&self) -> u64 {
        self.updates
    }

    /// Steps refused (bad input or a law error); the previous command was held.
    pub fn error_count(&self) -> u64 {
        self.errors
    }

    /// The adaptive attitude law, when that path is in use (for its Î, Θ̂).
    pub fn attitude_law(&self) -> Option<&AttitudeLaw> {
        self.law.as_ref()
    }

    /// Zero the integrators and the adaptive estimates (on disarm / before take-off).
    pub fn reset(&mut self) {
        self.integ = Vector3::zeros();
        self.prev_rate = None;
        self.d_filt = Vector3::zeros();
        self.phase_s = f64::INFINITY;
        if let Some(l) = self.law.as_mut() {
            l.reset();
        }
        if let Some(a) = self.ardupilot.as_mut() {
            a.reset();
        }
    }

    /// Advance by `dt_s`; recompute the command if a control period has passed (the first
    /// call always computes). Returns the command to apply over the next `dt_s`. On a bad
    /// input the previous command is held and the error returned (and counted).
    pub fn step(
        &mut self,
        sp: &AttitudeTarget,
        meas: &Measured,
        dt_s: f64,
    ) -> Result<MotorCommand, InnerError> {
        if !(dt_s.is_finite() && dt_s > 0.0) {
            self.errors += 1;
            return Err(InnerError::BadTimeStep(dt_s));
        }
        self.since_update_s += dt_s;
        let first = !self.phase_s.is_finite();
        self.phase_s = if first { 0.0 } else { self.phase_s + dt_s };
        if !first && self.phase_s + 1e-12 < self.period_s {
            return Ok(self.out);
        }
        if !first {
            self.phase_s = (self.phase_s - self.period_s).min(self.period_s);
        }
        let dt_ctrl = if first {
            self.period_s
        } else {
            self.since_update_s
        };
        match self.update(sp, meas, dt_ctrl) {
            Ok(out) => {
                self.since_update_s = 0.0;
                self.updates += 1;
                self.out = out;
                Ok(out)
            }
            Err(e) => {
                self.errors += 1;
                Err(e)
            }
        }
    }

    /// One control update of `dt_s` regardless of the rate (for callers that own the timing).
    pub fn update(
        &mut self,
        sp: &AttitudeTarget,
        meas: &Measured,
        dt_s: f64,
    ) -> Result<MotorCommand, InnerError> {
        let fin_q = |q: &UnitQuaternion<f64>| q.coords.iter().all(|x| x.is_finite());
        if !fin_q(&sp.att_w_flu) {
            return Err(InnerError::NonFinite("attitude setpoint"));
        }
        if !sp.thrust_norm.is_finite() {
            return Err(InnerError::NonFinite("thrust setpoint"));
        }
        if !fin_q(&meas.att_w_flu) {
            return Err(InnerError::NonFinite("measured attitude"));
        }
        if !meas.rate_b_rad_s.iter().all(|x| x.is_finite()) {
            return Err(InnerError::NonFinite("measured rate"));
        }
        let thrust_n = self.thrust.thrust_n(sp.thrust_norm);
        let inertia = v3(self.cfg.inertia_kg_m2);
        let limited = self.last_mix.map(|m| m.axis_limited).unwrap_or([false; 3]);
        let authority = self.mixer.torque_authority_n_m();
        let (torque_req, rate_sp) = match (self.law.as_mut(), self.ardupilot.as_mut()) {
            (_, Some(ap)) => {
                let (out, rate_sp) = ap.update(
                    &meas.att_w_flu,
                    &meas.rate_b_rad_s,
                    &sp.att_w_flu,
                    dt_s,
                    limited,
                );
                (out.component_mul(&authority), rate_sp)
            }
            (Some(law), None) => {
                let asp = AttitudeSetpoint::hold(&sp.att_w_flu);
                let out = law.update(&meas.att_w_flu, &meas.rate_b_rad_s, &asp, dt_s)?;
                (out.torque_b_n_m, Vector3::zeros())
            }
            (None, None) => {
                let rate_sp = attitude_p::rate_setpoint(
                    &meas.att_w_flu,
                    &sp.att_w_flu,
                    &v3(self.cfg.att_p_per_s),
                    &v3(self.cfg.max_rate_rad_s),
                );
                (
                    self.rate_pid(&rate_sp, &meas.rate_b_rad_s, dt_s)
                        .component_mul(&inertia),
                    rate_sp,
                )
            }
        };
        let mix = self.mixer.mix(thrust_n, &torque_req);
        self.last_mix = Some(mix);
        Ok(MotorCommand {
            motor_rad_s: mix.motor_rad_s,
            thrust_n: mix.thrust_n,
            torque_b_n_m: mix.torque_b_n_m,
            torque_request_b_n_m: torque_req,
            rate_sp_b_rad_s: rate_sp,
            saturated: mix.saturated(),
        })
    }

    /// PX4's rate controller in acceleration units: P on the error, I with anti-windup, D on
    /// the (low-passed) measured rate.
    fn rate_pid(&mut self, sp: &Vector3<f64>, rate: &Vector3<f64>, dt_s: f64) -> Vector3<f64> {
        let e = sp - rate;
        let d_raw = match self.prev_rate {
            Some(p) => (rate - p) / dt_s,
            None => Vector3::zeros(),
        };
        self.prev_rate = Some(*rate);
        let rc = 1.0 / (std::f64::consts::TAU * self.cfg.d_cutoff_hz);
        let a = dt_s / (rc + dt_s);
        self.d_filt += a * (d_raw - self.d_filt);
        let p = v3(self.cfg.rate_p_per_s).component_mul(&e);
        let d = v3(self.cfg.rate_d).component_mul(&self.d_filt);
        let out = p + self.integ - d;
        // Integrate after computing the output; freeze an axis the mixer had to cut when the
        // error would push it further into the limit (PX4's saturation flags).
        let limited = self.last_mix.map(|m| m.axis_limited).unwrap_or([false; 3]);
        for j in 0..3 {
            let req = self.last_mix.map(|m| m.torque_b_n_m[j]).unwrap_or(0.0);
            let deeper = limited[j] && e[j] * out[j] > 0.0 && req.abs() > 0.0;
            if !deeper {
                let lim = self.i_limit[j];
                // PX4 (`RateControl::updateIntegral`) integrates less of a large error: by
                // 1 − (e / 400 °/s)², so a flip's rate error does not wind the integrator up.
                let i_factor = self.cfg.i_factor_rate_rad_s.map_or(1.0, |r| {
                    let f = e[j] / r;
                    (1.0 - f * f).max(0.0)
                });
                self.integ[j] = (self.integ[j]
                    + i_factor * self.cfg.rate_i_per_s2[j] * e[j] * dt_s)
                    .clamp(-lim, lim);
            }
        }
        out
    }
}

#[cfg(test)]
mod tests;

/// The rotational inertia an autopilot tune would see for the vehicle as built: the diagonal
/// of the rotational block of M(q) with the arm locked at `eta_rad` (about the body origin,
/// which sits within a few centimetres of the composite CoM), kg·m².
pub fn locked_arm_inertia(
    model: &crate::plant::Model,
    eta_rad: &nalgebra::Vector2<f64>,
) -> [f64; 3] {
    use crate::plant::dynamics::IDX_RATE;
    let q = crate::plant::Configuration {
        pos_w_m: Vector3::zeros(),
        att_bw: UnitQuaternion::identity(),
        eta_rad: *eta_rad,
    };
    let m = model.mass_matrix(&q);
    [
        m[(IDX_RATE, IDX_RATE)],
        m[(IDX_RATE + 1, IDX_RATE + 1)],
        m[(IDX_RATE + 2, IDX_RATE + 2)],
    ]
}

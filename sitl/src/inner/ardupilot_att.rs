//! ArduPilot Copter's attitude controller as it flies GUIDED_NOGPS attitude targets
//! (`AC_AttitudeControl::input_quaternion`, `attitude_controller_run_quat`,
//! `AC_AttitudeControl_Multi::rate_controller_run`, `AC_PID::update_all`), with Copter's
//! default parameters. Its output is ArduPilot's normalised roll / pitch / yaw, which the
//! matrix mixer turns into rotor thrust: on a plus or X frame one unit is one rotor pair's
//! full-thrust torque (`AP_MotorsMatrix` normalises the factors to ±0.5), the
//! [`super::Mixer::torque_authority_n_m`] the caller multiplies by.
//!
//! Per 400 Hz loop:
//! 1. **Input shaping.** The target attitude `q_t` moves towards the desired one `q_d` at an
//!    angular velocity `ω_t`: per axis of `q_t⁻¹ q_d`'s rotation vector,
//!    `sqrt_controller(e, 1/ATC_INPUT_TC, ATC_ACCEL_x_MAX)`, slewed by `ATC_ACCEL_x_MAX`
//!    (`input_shaping_angle`); `q_t` is advanced by `ω_t dt` (`update_attitude_target`).
//! 2. **Angle P.** `ω_cmd = sqrt_controller(e_b, ATC_ANG_x_P, accel/2) + (q_b⁻¹ q_t) ω_t`,
//!    `e_b` the rotation vector of `q_b⁻¹ q_t` (ArduPilot splits it into a thrust-vector and a
//!    heading rotation first; for the tilts flown here the two agree to second order).
//! 3. **Rate PID** on the gyro (ArduPilot filters it at `INS_GYRO_FILTER`; see
//!    [`ArdupilotGains::gyro_filter_hz`] for why the default does not), one loop after
//!    the target was computed (the rate loop runs first in Copter's fast loop): target
//!    filter `FLTT`, error filter `FLTE`, D on the error through `FLTD`, I clamped to `IMAX`
//!    and frozen while the mixer limits that axis (unless the error unwinds it).
//!
//! Pure: state in, state out; no clock.

use nalgebra::{UnitQuaternion, Vector3};

/// Copter's defaults (AC_AttitudeControl.h, AC_AttitudeControl_Multi.h, AP_InertialSensor).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ArdupilotGains {
    /// ATC_ANG_RLL_P, ATC_ANG_PIT_P, ATC_ANG_YAW_P, 1/s.
    pub ang_p: [f64; 3],
    /// ATC_ACCEL_R_MAX, ATC_ACCEL_P_MAX, ATC_ACCEL_Y_MAX, rad/s² (110000, 110000, 27000
    /// cdeg/s²).
    pub accel_max_rad_s2: [f64; 3],
    /// ATC_INPUT_TC, s.
    pub input_tc_s: f64,
    /// ATC_RAT_RLL/PIT/YAW_P, _I, _D (normalised output per rad/s), _IMAX.
    pub rate_p: [f64; 3],
    pub rate_i: [f64; 3],
    pub rate_d: [f64; 3],
    pub rate_imax: [f64; 3],
    /// _FLTT, _FLTE, _FLTD, Hz (0: no filter).
    pub flt_t_hz: [f64; 3],
    pub flt_e_hz: [f64; 3],
    pub flt_d_hz: [f64; 3],
    /// A two-pole low-pass on the gyro the rate loop reads, Hz (0: none). ArduPilot's is
    /// `INS_GYRO_FILTER` (20 Hz), but flown with it this emulation oscillated where ArduPilot
    /// SITL on the same plant did not (hover-payload-steps pos RMS 0.112 m against the
    /// firmware's 0.044 m; the pick at reach swung to 46° and growing against ±22°); without
    /// it the two agree (0.047 m; the swing within 0.4–4° and 0.05 s). Some margin of the
    /// firmware's path is not modelled yet; until it is found the default leaves the filter
    /// out.
    pub gyro_filter_hz: f64,
}

impl Default for ArdupilotGains {
    fn default() -> Self {
        let cdeg = |c: f64| (c / 100.0).to_radians();
        Self {
            ang_p: [4.5, 4.5, 4.5],
            accel_max_rad_s2: [cdeg(110_000.0), cdeg(110_000.0), cdeg(27_000.0)],
            input_tc_s: 0.15,
            rate_p: [0.135, 0.135, 0.18],
            rate_i: [0.135, 0.135, 0.018],
            rate_d: [0.0036, 0.0036, 0.0],
            rate_imax: [0.5, 0.5, 0.5],
            flt_t_hz: [20.0, 20.0, 20.0],
            flt_e_hz: [0.0, 0.0, 2.5],
            flt_d_hz: [20.0, 20.0, 20.0],
            gyro_filter_hz: 0.0,
        }
    }
}

/// `AP_Math::sqrt_controller`: linear `e p` near zero, a constant deceleration `a` beyond
/// `a / p²`, and never more than closes the error in one step.
pub fn sqrt_controller(error: f64, p: f64, accel: f64, dt: f64) -> f64 {
    let correction = if accel <= 0.0 {
        error * p
    } else if p == 0.0 {
        error.signum() * (2.0 * accel * error.abs()).sqrt()
    } else {
        let linear = accel / (p * p);
        if error.abs() > linear {
            error.signum() * (2.0 * accel * (error.abs() - linear / 2.0)).sqrt()
        } else {
            error * p
        }
    };
    if dt > 0.0 {
        let cap = error.abs() / dt;
        correction.clamp(-cap, cap)
    } else {
        correction
    }
}

/// `calc_lowpass_alpha_dt`: 1 (no filter) for a cutoff of 0.
fn alpha(dt: f64, cutoff_hz: f64) -> f64 {
    if cutoff_hz <= 0.0 {
        1.0
    } else {
        dt / (dt + 1.0 / (std::f64::consts::TAU * cutoff_hz))
    }
}

/// ArduPilot's `LowPassFilter2p` (a Butterworth biquad), per axis.
#[derive(Debug, Clone, Default)]
struct Biquad2p {
    d1: Vector3<f64>,
    d2: Vector3<f64>,
    started: bool,
}

impl Biquad2p {
    fn apply(&mut self, x: &Vector3<f64>, sample_hz: f64, cutoff_hz: f64) -> Vector3<f64> {
        if cutoff_hz <= 0.0 || sample_hz <= 2.0 * cutoff_hz {
            return *x;
        }
        let ohm = (std::f64::consts::PI * cutoff_hz / sample_hz).tan();
        let k = std::f64::consts::FRAC_PI_4.cos();
        let c = 1.0 + 2.0 * k * ohm + ohm * ohm;
        let b0 = ohm * ohm / c;
        let (b1, b2) = (2.0 * b0, b0);
        let a1 = 2.0 * (ohm * ohm - 1.0) / c;
        let a2 = (1.0 - 2.0 * k * ohm + ohm * ohm) / c;
        if !self.started {
            // Start at the first sample's steady state, as ArduPilot's reset does.
            let s = x / (b0 + b1 + b2);
            self.d1 = s;
            self.d2 = s;
            self.started = true;
        }
        let d0 = x - self.d1 * a1 - self.d2 * a2;
        let y = d0 * b0 + self.d1 * b1 + self.d2 * b2;
        self.d2 = self.d1;
        self.d1 = d0;
        y
    }
}

/// The controller's state.
#[derive(Debug, Clone)]
pub struct ArdupilotAttitude {
    gains: ArdupilotGains,
    /// Attitude target and its angular velocity (target frame), `None` before the first
    /// update (ArduPilot starts the target at the vehicle's attitude).
    q_t: Option<UnitQuaternion<f64>>,
    w_t: Vector3<f64>,
    /// The rate target the rate loop will fly next (computed one loop before it is used).
    rate_cmd_next: Vector3<f64>,
    gyro: Biquad2p,
    tgt: Vector3<f64>,
    err: Vector3<f64>,
    deriv: Vector3<f64>,
    integ: Vector3<f64>,
    started: bool,
}

impl ArdupilotAttitude {
    pub fn new(gains: ArdupilotGains) -> Self {
        Self {
            gains,
            q_t: None,
            w_t: Vector3::zeros(),
            rate_cmd_next: Vector3::zeros(),
            gyro: Biquad2p::default(),
            tgt: Vector3::zeros(),
            err: Vector3::zeros(),
            deriv: Vector3::zeros(),
            integ: Vector3::zeros(),
            started: false,
        }
    }

    pub fn reset(&mut self) {
        *self = Self::new(self.gains.clone());
    }

    /// One 400 Hz loop: measured attitude and body rates (FLU), desired attitude, the axes
    /// the mixer limited last time. Returns the normalised roll, pitch, yaw output and the
    /// rate target flown.
    pub fn update(
        &mut self,
        q_b: &UnitQuaternion<f64>,
        rate_b: &Vector3<f64>,
        q_d: &UnitQuaternion<f64>,
        dt: f64,
        limited: [bool; 3],
    ) -> (Vector3<f64>, Vector3<f64>) {
        let g = self.gains.clone();
        let gyro = self.gyro.apply(rate_b, 1.0 / dt, g.gyro_filter_hz);

        // Rate loop first, on the target the attitude loop left last time.
        let cmd = self.rate_cmd_next;
        let mut out = Vector3::zeros();
        for k in 0..3 {
            let e_last = self.err[k];
            if self.started {
                self.tgt[k] += alpha(dt, g.flt_t_hz[k]) * (cmd[k] - self.tgt[k]);
                self.err[k] += alpha(dt, g.flt_e_hz[k]) * ((self.tgt[k] - gyro[k]) - self.err[k]);
                let d = (self.err[k] - e_last) / dt;
                self.deriv[k] += alpha(dt, g.flt_d_hz[k]) * (d - self.deriv[k]);
            } else {
                self.tgt[k] = cmd[k];
                self.err[k] = cmd[k] - gyro[k];
                self.deriv[k] = 0.0;
            }
            let unwinds = (self.integ[k] > 0.0 && self.err[k] < 0.0)
                || (self.integ[k] < 0.0 && self.err[k] > 0.0);
            if g.rate_i[k] == 0.0 {
                self.integ[k] = 0.0;
            } else if !limited[k] || unwinds {
                self.integ[k] = (self.integ[k] + self.err[k] * g.rate_i[k] * dt)
                    .clamp(-g.rate_imax[k], g.rate_imax[k]);
            }
            out[k] = g.rate_p[k] * self.err[k] + g.rate_d[k] * self.deriv[k] + self.integ[k];
        }
        self.started = true;

        // Attitude loop: shape the target towards the desired attitude, then the angle P.
        let mut q_t = self.q_t.unwrap_or(*q_b);
        q_t *= UnitQuaternion::from_scaled_axis(self.w_t * dt);
        let e_in = (q_t.inverse() * q_d).scaled_axis();
        for k in 0..3 {
            let des = sqrt_controller(
                e_in[k],
                1.0 / g.input_tc_s.max(0.01),
                g.accel_max_rad_s2[k],
                dt,
            );
            let step = g.accel_max_rad_s2[k] * dt;
            self.w_t[k] = des.clamp(self.w_t[k] - step, self.w_t[k] + step);
        }
        self.q_t = Some(q_t);
        let to_body = q_b.inverse() * q_t;
        let e_b = to_body.scaled_axis();
        // The angle loop's deceleration: half the shaping's, within ArduPilot's bounds
        // (40–720 °/s² roll/pitch, 10–120 °/s² yaw).
        let bound = |k: usize| {
            let (lo, hi) = if k < 2 { (40.0, 720.0) } else { (10.0, 120.0) };
            (g.accel_max_rad_s2[k] / 2.0).clamp(f64::to_radians(lo), f64::to_radians(hi))
        };
        let mut w = Vector3::from_fn(|k, _| sqrt_controller(e_b[k], g.ang_p[k], bound(k), dt));
        // The feedforward fades out between 30° and 60° of thrust-axis error, beyond which
        // the yaw rate target is the gyro's (AC_ATTITUDE_THRUST_ERROR_ANGLE_RAD).
        let ff = to_body * self.w_t;
        let thrust_err = (q_b * Vector3::z()).angle(&(q_t * Vector3::z()));
        let lim = 30f64.to_radians();
        if thrust_err > 2.0 * lim {
            w.z = gyro.z;
        } else if thrust_err > lim {
            let s = 1.0 - (thrust_err - lim) / lim;
            w.x += ff.x * s;
            w.y += ff.y * s;
            w.z = gyro.z * (1.0 - s) + (w.z + ff.z) * s;
        } else {
            w += ff;
        }
        self.rate_cmd_next = w;
        (out, cmd)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sqrt_controller_is_linear_near_zero_then_a_square_root_and_never_overshoots_a_step() {
        // p 4.5, a 9.6: linear below a/p² = 0.474 rad.
        let a = 9.6;
        assert!((sqrt_controller(0.2, 4.5, a, 0.0) - 0.9).abs() < 1e-12);
        let e: f64 = 0.8;
        let lin = a / (4.5 * 4.5);
        assert!(
            (sqrt_controller(e, 4.5, a, 0.0) - (2.0 * a * (e - lin / 2.0)).sqrt()).abs() < 1e-12
        );
        assert!(
            (sqrt_controller(-e, 4.5, a, 0.0) + (2.0 * a * (e - lin / 2.0)).sqrt()).abs() < 1e-12
        );
        // Continuous at the switch.
        let at = |x: f64| sqrt_controller(x, 4.5, a, 0.0);
        assert!((at(lin - 1e-9) - at(lin + 1e-9)).abs() < 1e-6);
        // Capped at closing the error in one step.
        assert!((sqrt_controller(0.001, 4.5, a, 0.0025) - 0.001 * 4.5).abs() < 1e-12);
        assert!((sqrt_controller(1e-6, 1e6, 0.0, 0.0025) - 1e-6 / 0.0025).abs() < 1e-12);
    }

    #[test]
    fn the_two_pole_filter_passes_dc_and_halves_the_power_at_its_cutoff() {
        let mut f = Biquad2p::default();
        let one = Vector3::new(1.0, -2.0, 0.5);
        let mut y = Vector3::zeros();
        for _ in 0..400 {
            y = f.apply(&one, 400.0, 20.0);
        }
        assert!((y - one).amax() < 1e-9);
        // A 20 Hz sine at 400 Hz: amplitude 1/√2 once settled.
        let mut f = Biquad2p::default();
        let mut peak = 0.0f64;
        for i in 0..4000 {
            let x = (std::f64::consts::TAU * 20.0 * f64::from(i) / 400.0).sin();
            let y = f.apply(&Vector3::new(x, 0.0, 0.0), 400.0, 20.0);
            if i > 2000 {
                peak = peak.max(y.x.abs());
            }
        }
        assert!(
            (peak - std::f64::consts::FRAC_1_SQRT_2).abs() < 0.01,
            "{peak}"
        );
    }

    #[test]
    fn a_pitch_step_is_shaped_then_tracked_with_the_default_gains() {
        // A rigid body with unit normalised authority per (rad/s²)·J: drive it with the
        // controller's output as angular acceleration × 30 and check it reaches a 0.2 rad
        // pitch step without overshooting it by much, slower than an unshaped P.
        let mut c = ArdupilotAttitude::new(ArdupilotGains::default());
        let dt = 0.0025;
        let q_d = UnitQuaternion::from_euler_angles(0.0, 0.2, 0.0);
        let (mut q, mut w) = (UnitQuaternion::identity(), Vector3::<f64>::zeros());
        let mut pitch = Vec::new();
        for _ in 0..800 {
            let (out, _) = c.update(&q, &w, &q_d, dt, [false; 3]);
            w += out * 300.0 * dt;
            q *= UnitQuaternion::from_scaled_axis(w * dt);
            pitch.push(q.euler_angles().1);
        }
        let at = |s: f64| pitch[(s / dt) as usize - 1];
        let max = pitch.iter().cloned().fold(f64::MIN, f64::max);
        assert!(
            at(0.1) < 0.15,
            "{} at 0.1 s: the input shaping slows the start",
            at(0.1)
        );
        assert!((at(2.0) - 0.2).abs() < 0.005, "{} at 2 s", at(2.0));
        assert!(max < 0.24, "overshoot to {max}");
    }
}

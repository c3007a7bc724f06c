//! What the flight controller's own sensors read on the plant: the IMU (specific force and
//! body rates, FRD), the magnetometer (FRD) and the barometer — the inputs of PX4's
//! HIL_SENSOR and of ArduPilot's JSON physics state.
//!
//! Specific force is what an accelerometer measures: `f = Rᵀ (a − g)` with `a` the body's
//! acceleration in the world (here: the change of the plant's velocity over the sensor
//! period) and `g = (0, 0, −9.81)` in the world's z-up frame; at rest on the ground it
//! reads 9.81 m/s² upwards, −9.81 on FRD z. Noise is white, from the world's seed.
//!
//! Both read within the range a Pixhawk's IMU is set to (±16 g, ±2000 °/s: PX4's drivers and
//! its SITL FIFO, ArduPilot's defaults). That is not cosmetic: the plant's touchdown is a
//! plastic impact, so a 0.7 m/s landing is ≈ 19 g over one 4 ms sample, and PX4 SITL
//! converts HIL_SENSOR's float to the FIFO's int16 without a clamp — measured: the sample
//! wrapped to +61 m/s² on FRD z (a *downward* jolt), EKF2 took the vehicle to be falling at
//! 1.2 m/s while it sat on the ground, AUTO.LAND raised thrust, the vehicle bounced 0.4 m and
//! came down again at 1.17 m/s. A real gear spreads the impact over milliseconds, so the
//! accelerometer delivers a velocity change beyond full scale over the following samples
//! (at most full scale each) instead of dropping it: what the autopilot integrates is still
//! the plant's velocity. The gyro saturates (only a tumble exceeds it).

use nalgebra::{UnitQuaternion, Vector3};
use osprey::frames;

use crate::motive::rng::Rng;
use crate::plant::PlantState;

/// The Earth's field where the world is, NED, gauss (inclination ≈ 63°, as at mid northern
/// latitudes; the magnetometer is not fused under mocap, it only has to be plausible).
pub const MAG_NED_GAUSS: [f64; 3] = [0.2138, 0.0093, 0.4296];
/// Altitude of the world's origin above mean sea level, m (the barometer's reference).
pub const ORIGIN_AMSL_M: f64 = 488.0;

/// The accelerometer's full scale, m/s² (±16 g).
pub const ACCEL_RANGE_M_S2: f64 = 16.0 * 9.80665;
/// The gyro's full scale, rad/s (±2000 °/s).
pub const GYRO_RANGE_RAD_S: f64 = 2000.0 * std::f64::consts::PI / 180.0;

/// White-noise levels of the sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorNoise {
    pub accel_m_s2: f64,
    pub gyro_rad_s: f64,
    pub mag_gauss: f64,
    pub baro_hpa: f64,
}

impl Default for SensorNoise {
    fn default() -> Self {
        Self {
            accel_m_s2: 0.02,
            gyro_rad_s: 0.002,
            mag_gauss: 0.001,
            baro_hpa: 0.005,
        }
    }
}

/// One sample of the autopilot's sensors.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SensorSample {
    /// Specific force, body FRD, m/s².
    pub accel_frd_m_s2: Vector3<f64>,
    /// Body rates, FRD, rad/s.
    pub gyro_frd_rad_s: Vector3<f64>,
    pub mag_frd_gauss: Vector3<f64>,
    pub pressure_hpa: f64,
    /// Pressure altitude (AMSL), m.
    pub pressure_alt_m: f64,
    pub temperature_c: f64,
    /// Attitude, body FRD → NED.
    pub q_ned_frd: UnitQuaternion<f64>,
}

/// Reads the sensors off the plant, one sample per period.
#[derive(Debug, Clone)]
pub struct Sensors {
    noise: SensorNoise,
    rng: Rng,
    gravity_m_s2: f64,
    last_vel_w: Option<Vector3<f64>>,
    /// Velocity change beyond the accelerometer's full scale not yet delivered, FRD, m/s.
    accel_carry_m_s: Vector3<f64>,
}

impl Sensors {
    pub fn new(noise: SensorNoise, seed: u64, gravity_m_s2: f64) -> Self {
        Self {
            noise,
            rng: Rng::new(seed ^ 0x0073_656e_736f_7273),
            gravity_m_s2,
            last_vel_w: None,
            accel_carry_m_s: Vector3::zeros(),
        }
    }

    /// The sample at `state`, `dt_s` after the last one (the acceleration is the velocity
    /// change over it; 0 on the first sample).
    pub fn sample(&mut self, state: &PlantState, dt_s: f64) -> SensorSample {
        let a_w = match self.last_vel_w {
            Some(v) if dt_s > 0.0 => (state.vel_w_m_s - v) / dt_s,
            _ => Vector3::zeros(),
        };
        self.last_vel_w = Some(state.vel_w_m_s);
        let g_w = Vector3::new(0.0, 0.0, -self.gravity_m_s2);
        let f_flu = state.att_bw.inverse() * (a_w - g_w);
        let n = self.noise;
        let mut accel = frames::rate_frd_from_flu(f_flu) + self.white(n.accel_m_s2);
        if dt_s > 0.0 {
            let wanted = accel + self.accel_carry_m_s / dt_s;
            accel = wanted.map(|a| a.clamp(-ACCEL_RANGE_M_S2, ACCEL_RANGE_M_S2));
            self.accel_carry_m_s = (wanted - accel) * dt_s;
        }
        let gyro = (frames::rate_frd_from_flu(state.rate_b_rad_s) + self.white(n.gyro_rad_s))
            .map(|w| w.clamp(-GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S));
        let q_ned_frd = frames::ned_frd_quat_from_world_flu(&state.att_bw);
        let mag = q_ned_frd.inverse() * Vector3::from(MAG_NED_GAUSS) + self.white(n.mag_gauss);
        let alt = ORIGIN_AMSL_M + state.pos_w_m.z;
        let pressure =
            1013.25 * (1.0 - 2.25577e-5 * alt).powf(5.25588) + n.baro_hpa * self.rng.gaussian();
        SensorSample {
            accel_frd_m_s2: accel,
            gyro_frd_rad_s: gyro,
            mag_frd_gauss: mag,
            pressure_hpa: pressure,
            pressure_alt_m: alt,
            temperature_c: 20.0,
            q_ned_frd,
        }
    }

    fn white(&mut self, sigma: f64) -> Vector3<f64> {
        if sigma <= 0.0 {
            return Vector3::zeros();
        }
        Vector3::new(
            self.rng.gaussian(),
            self.rng.gaussian(),
            self.rng.gaussian(),
        ) * sigma
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quiet() -> Sensors {
        Sensors::new(
            SensorNoise {
                accel_m_s2: 0.0,
                gyro_rad_s: 0.0,
                mag_gauss: 0.0,
                baro_hpa: 0.0,
            },
            1,
            9.80665,
        )
    }

    #[test]
    fn at_rest_level_the_accelerometer_reads_minus_g_on_frd_z_and_the_field_is_the_earths() {
        let mut s = quiet();
        let st = PlantState::at_rest(Vector3::new(0.0, 0.0, 0.2));
        s.sample(&st, 0.004);
        let x = s.sample(&st, 0.004);
        assert!((x.accel_frd_m_s2 - Vector3::new(0.0, 0.0, -9.80665)).norm() < 1e-9);
        assert!(x.gyro_frd_rad_s.norm() < 1e-12);
        // Heading north, level: body FRD = NED.
        assert!((x.mag_frd_gauss - Vector3::from(MAG_NED_GAUSS)).norm() < 1e-9);
        assert!((x.pressure_alt_m - 488.2).abs() < 1e-9);
        // ≈ 0.12 hPa per metre near the ground.
        let mut hi = st;
        hi.pos_w_m.z += 1.0;
        let dp = x.pressure_hpa - quiet().sample(&hi, 0.004).pressure_hpa;
        assert!((dp - 0.113).abs() < 0.01, "{dp} hPa per m");
    }

    #[test]
    fn climbing_faster_reads_more_than_g_and_a_yaw_rate_left_is_negative_frd_z() {
        let mut s = quiet();
        let mut st = PlantState::at_rest(Vector3::zeros());
        s.sample(&st, 0.004);
        // +1 m/s² up over 4 ms, yawing left (FLU +z) at 0.5 rad/s.
        st.vel_w_m_s.z = 0.004;
        st.rate_b_rad_s.z = 0.5;
        let x = s.sample(&st, 0.004);
        assert!(
            (x.accel_frd_m_s2.z + 10.80665).abs() < 1e-9,
            "{}",
            x.accel_frd_m_s2
        );
        assert!((x.gyro_frd_rad_s.z + 0.5).abs() < 1e-12);
        // Yawed 90° left (nose west): the field's north component appears on body −y (FRD
        // y points right = north when the nose points west).
        st.att_bw = UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2);
        let y = s.sample(&st, 0.004);
        assert!(
            (y.mag_frd_gauss.y - MAG_NED_GAUSS[0]).abs() < 1e-9,
            "{}",
            y.mag_frd_gauss
        );
    }

    #[test]
    fn a_touchdown_reads_at_most_16_g_and_keeps_its_velocity_change_and_a_tumble_saturates_the_gyro()
     {
        let mut s = quiet();
        let mut st = PlantState::at_rest(Vector3::zeros());
        st.vel_w_m_s.z = -0.7;
        s.sample(&st, 0.004);
        // The plastic impact: 0.7 m/s to rest in one 4 ms sample is ≈ 185 m/s² of specific
        // force upwards. It reads full scale upwards (FRD −z), never past it (which PX4
        // SITL's int16 FIFO would wrap to a downward reading)…
        st.vel_w_m_s.z = 0.0;
        let x = s.sample(&st, 0.004);
        assert_eq!(x.accel_frd_m_s2.z, -ACCEL_RANGE_M_S2);
        assert!((ACCEL_RANGE_M_S2 - 156.9064).abs() < 1e-3);
        // …and the rest of the velocity change comes in the next sample, so that the
        // integral of (f + g) over the impact is the 0.7 m/s the plant lost.
        let y = s.sample(&st, 0.004);
        let dv = ((-x.accel_frd_m_s2.z - 9.80665) + (-y.accel_frd_m_s2.z - 9.80665)) * 0.004;
        assert!((dv - 0.7).abs() < 1e-9, "{dv}");
        assert!(y.accel_frd_m_s2.z > -ACCEL_RANGE_M_S2 && y.accel_frd_m_s2.z < -9.9);
        // Then 1 g again.
        let z = s.sample(&st, 0.004);
        assert!((z.accel_frd_m_s2.z + 9.80665).abs() < 1e-9);
        st.rate_b_rad_s = Vector3::new(50.0, -50.0, 1.0);
        let x = s.sample(&st, 0.004);
        assert_eq!(
            x.gyro_frd_rad_s,
            Vector3::new(GYRO_RANGE_RAD_S, GYRO_RANGE_RAD_S, -1.0)
        );
    }
}

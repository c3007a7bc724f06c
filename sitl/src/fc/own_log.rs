//! The emulated autopilot's own flight log, in its firmware's format: PX4 writes ULog
//! ([`super::ulog`]), ArduPilot writes DataFlash ([`super::dataflash`]). One interface for
//! the emulator: the setpoint its controller took, its state at 100 Hz (attitude, rotor
//! outputs), the vision it fused, and its mode and arming on change.
//!
//! A log that cannot be created or written is no flight of the emulator's to stop: it is
//! left out (or stops), and said so on stderr.

use std::io;
use std::path::Path;

use ::mavlink::dialects::ardupilotmega::SET_ATTITUDE_TARGET_DATA;
use nalgebra::{UnitQuaternion, Vector3};

use super::Personality;
use super::dataflash::{DataFlashWriter, Fields};
use super::ulog::{Payload, UlogWriter};

/// The autopilot's mode and arming, as each firmware numbers them.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct Status {
    /// The MAVLink custom mode (ArduCopter's mode number as it is).
    pub custom_mode: u32,
    /// PX4's `vehicle_status.nav_state` for that mode.
    pub px4_nav_state: u8,
    pub armed: bool,
}

/// What the 100 Hz topics take from the vehicle.
pub(super) struct VehicleSample {
    /// Attitude, body FRD → NED.
    pub q_ned_frd: UnitQuaternion<f64>,
    pub rotor_rad_s: Option<Vec<f64>>,
    pub rotor_max_rad_s: Option<f64>,
}

enum Writer {
    Px4(UlogWriter),
    ArduPilot(DataFlashWriter),
}

/// The log being written.
pub(super) struct OwnLog {
    w: Writer,
    next_s: f64,
    status: Option<Status>,
    /// The last setpoint taken, z-y-x Euler in degrees (ArduPilot's GUIA and ATT.Des*).
    des_deg: [f32; 3],
}

fn us(now: f64) -> u64 {
    (now.max(0.0) * 1e6) as u64
}

/// z-y-x Euler angles (roll, pitch, yaw) of `q` in degrees, yaw in (−180, 180].
fn euler_deg(q: &UnitQuaternion<f64>) -> [f32; 3] {
    let (r, p, y) = q.euler_angles();
    [
        r.to_degrees() as f32,
        p.to_degrees() as f32,
        y.to_degrees() as f32,
    ]
}

/// Yaw in [0, 360), as ArduPilot's `ATT` logs it (`wrap_360`).
fn wrap_360(y: f32) -> f32 {
    y.rem_euclid(360.0)
}

impl OwnLog {
    /// Create the log of `personality` at `path`; `None` (said on stderr) when it cannot be.
    pub fn create(personality: Personality, path: &Path) -> Option<Self> {
        let w = match personality {
            Personality::Px4 => {
                UlogWriter::create(path, 0, &[("sys_name", "PX4"), ("ver_sw", "osprey-sitl")])
                    .map(Writer::Px4)
            }
            Personality::Ardupilot => {
                DataFlashWriter::create(path, "ArduCopter (osprey-sitl emulated)")
                    .map(Writer::ArduPilot)
            }
        };
        match w {
            Ok(w) => Some(Self {
                w,
                next_s: 0.0,
                status: None,
                des_deg: [0.0; 3],
            }),
            Err(e) => {
                eprintln!(
                    "warning: emulated {personality:?}: cannot write its flight log {}: {e}",
                    path.display()
                );
                None
            }
        }
    }

    /// The setpoint the controller takes now.
    pub fn setpoint(&mut self, now: f64, d: &SET_ATTITUDE_TARGET_DATA) -> io::Result<()> {
        let q = nalgebra::Quaternion::new(
            f64::from(d.q[0]),
            f64::from(d.q[1]),
            f64::from(d.q[2]),
            f64::from(d.q[3]),
        );
        if q.norm() > 1e-6 {
            self.des_deg = euler_deg(&UnitQuaternion::from_quaternion(q));
        }
        match &mut self.w {
            Writer::Px4(w) => w.data(
                "vehicle_attitude_setpoint",
                Payload::default()
                    .u64(us(now))
                    .f32s(&d.q)
                    .f32s(&[0.0, 0.0, -d.thrust]),
            ),
            // ArduCopter's ModeGuided::set_angle logs the target as it takes it: type 6
            // (SubMode::Angle), the angles in degrees, the body rates, the thrust.
            Writer::ArduPilot(w) => {
                let [r, p, y] = self.des_deg;
                w.write(
                    "GUIA",
                    Fields::default()
                        .q(us(now))
                        .u8(6)
                        .f(r)
                        .f(p)
                        .f(y)
                        .f(d.body_roll_rate.to_degrees())
                        .f(d.body_pitch_rate.to_degrees())
                        .f(d.body_yaw_rate.to_degrees())
                        .f(d.thrust)
                        .f(0.0),
                )
            }
        }
    }

    /// The log at `now`: attitude and outputs at 100 Hz, the status on change.
    pub fn tick(
        &mut self,
        now: f64,
        status: Status,
        vehicle: impl FnOnce() -> VehicleSample,
    ) -> io::Result<()> {
        let t = us(now);
        if now >= self.next_s {
            self.next_s = now + 0.01;
            let v = vehicle();
            match &mut self.w {
                Writer::Px4(w) => {
                    let q = &v.q_ned_frd;
                    w.data(
                        "vehicle_attitude",
                        Payload::default()
                            .u64(t)
                            .f32s(&[q.w as f32, q.i as f32, q.j as f32, q.k as f32]),
                    )?;
                    if let Some(speeds) = &v.rotor_rad_s {
                        let mut out = [0f32; 16];
                        for (o, s) in out.iter_mut().zip(speeds) {
                            *o = *s as f32;
                        }
                        let n = u32::try_from(speeds.len().min(16)).unwrap_or(16);
                        w.data(
                            "actuator_outputs",
                            Payload::default().u64(t).u32(n).f32s(&out),
                        )?;
                    }
                }
                Writer::ArduPilot(w) => {
                    let [r, p, y] = euler_deg(&v.q_ned_frd);
                    let [dr, dp, dy] = self.des_deg;
                    let (y, dy) = (wrap_360(y), wrap_360(dy));
                    w.write(
                        "ATT",
                        Fields::default()
                            .q(t)
                            .f(dr)
                            .f(r)
                            .f(dp)
                            .f(p)
                            .f(dy)
                            .f(y)
                            .u8(3),
                    )?;
                    if let (Some(speeds), Some(max)) = (&v.rotor_rad_s, v.rotor_max_rad_s) {
                        let mut f = Fields::default().q(t);
                        for i in 0..14 {
                            let pwm = speeds.get(i).map_or(0, |s| {
                                let x = (s / max).clamp(0.0, 1.0);
                                (1000.0 + 1000.0 * x * x).round() as u16
                            });
                            f = f.u16(pwm);
                        }
                        w.write("RCOU", f)?;
                    }
                }
            }
        }
        if self.status != Some(status) {
            let before = self.status.replace(status);
            match &mut self.w {
                Writer::Px4(w) => w.data(
                    "vehicle_status",
                    Payload::default()
                        .u64(t)
                        .u8(status.px4_nav_state)
                        .u8(if status.armed { 2 } else { 1 }),
                )?,
                Writer::ArduPilot(w) => {
                    if before.map(|b| b.custom_mode) != Some(status.custom_mode) {
                        let m = u8::try_from(status.custom_mode).unwrap_or(u8::MAX);
                        w.write("MODE", Fields::default().q(t).u8(m).u8(m).u8(0))?;
                    }
                    if before.map(|b| b.armed) != Some(status.armed) {
                        // AP_Logger's LogEvent: ARMED 10, DISARMED 11.
                        let id = if status.armed { 10 } else { 11 };
                        w.write("EV", Fields::default().q(t).u8(id))?;
                    }
                }
            }
        }
        Ok(())
    }

    /// A vision position fused (its own time stamp `usec`, NED m).
    pub fn vision(&mut self, now: f64, usec: u64, pos_ned: &Vector3<f64>) -> io::Result<()> {
        let p = [pos_ned.x as f32, pos_ned.y as f32, pos_ned.z as f32];
        match &mut self.w {
            Writer::Px4(w) => w.data(
                "vehicle_visual_odometry",
                Payload::default().u64(us(now)).u64(usec).f32s(&p),
            ),
            Writer::ArduPilot(w) => w.write(
                "VISP",
                Fields::default()
                    .q(us(now))
                    .q(usec)
                    .u32(u32::try_from(us(now) / 1000).unwrap_or(u32::MAX))
                    .f(p[0])
                    .f(p[1])
                    .f(p[2])
                    .f(0.0)
                    .f(0.0)
                    .f(0.0)
                    .f(0.0)
                    .f(0.0)
                    .u8(0)
                    .u8(0)
                    .u8(100),
            ),
        }
    }
}

impl Drop for OwnLog {
    /// The buffered tail is written when the emulator stops; a failure is said, not lost
    /// silently in `BufWriter`'s drop.
    fn drop(&mut self) {
        let r = match &mut self.w {
            Writer::Px4(w) => w.flush(),
            Writer::ArduPilot(w) => w.flush(),
        };
        if let Err(e) = r {
            eprintln!(
                "warning: emulated autopilot: the end of its flight log was not written: {e}"
            );
        }
    }
}

//! Real ArduPilot Copter SITL as the world's autopilot, through its JSON physics backend,
//! lockstep.
//!
//! ```text
//!  ArduPilot (arducopter --model JSON) ──servo packet (UDP 9002+10i): magic 18458, frame
//!       rate, frame count, 16 PWM µs──▶ world: rotor speeds, plant stepped one frame
//!  ArduPilot ◀── "\n{json}\n": timestamp, imu gyro / accel_body (FRD), position and
//!       velocity (NED), quaternion (body → NED) ──┘
//!  companion ◀──UDP MAVLink──▶ Relay ◀──▶ ArduPilot's SERIAL0 (udpclient to the relay)
//! ```
//!
//! ArduPilot advances one physics frame per reply, its clock set by the reply's timestamp;
//! `"no_time_sync":1` in every reply stops it pacing itself on the wall clock, so it runs as
//! fast as the world answers (the paper lemniscate, 75 s, in about 14 s here). It simulates
//! its own barometer, GPS and compass from the state (Osprey turns GPS and the compass off:
//! under mocap EKF3 fuses the companion's vision, as `hw/ardupilot.parm` configures the
//! vehicle). Before the world's first step it sits on the ground for [`PREROLL_S`] of its
//! clock, so that it is past its pre-arm checks when the companion asks to arm.
//!
//! Frame: quad "+" (`FRAME_CLASS` 1, `FRAME_TYPE` 0), the plant's geometry. ArduPilot's plus
//! motors are 1 right (CCW), 2 left (CCW), 3 front (CW), 4 back (CW) (AP_MotorsMatrix); the
//! plant's rotors 1..4 are front (CW), left (CCW), back (CW), right (CCW): plant rotor 1 ← servo
//! 3, 2 ← 2, 3 ← 4, 4 ← 1. Throttle `u = (pwm − 1000)/1000` spins the motor over ArduPilot's
//! spin range: `ω = ω_max (u − MOT_SPIN_MIN)/(MOT_SPIN_MAX − MOT_SPIN_MIN)`, thrust `k_F ω²`,
//! which `MOT_THST_EXPO` = 1 linearises, so the companion's normalised thrust means the same
//! newtons as on the emulator.
//!
//! Battery compensation off (`MOT_BAT_VOLT_MAX` 0, ArduPilot's default and the vehicle
//! file's): the autotest `copter.parm` that SITL loads first sets 12.8 V against SITL's
//! constant 12.6 V battery, which multiplies every motor output by (12.8/12.6)² = 1.032
//! (`AP_Motors_Thrust_Linearization::update_lift_max_from_batt_voltage`) — the 2.5 % more
//! thrust per unit measured at hover before (0.351 against the emulator's 0.360).

use std::io::Write as _;
use std::net::{Ipv4Addr, SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use super::lockstep::{FrameLink, Lockstep};
use super::proxy::Relay;
use super::sensors::{SensorNoise, Sensors};
use super::{Firmware, FirmwareError};
use crate::fc::plant_vehicle::PlantVehicle;
use crate::plant::PlantState;

/// The physics frame, s: ArduPilot's default SIM_RATE_HZ (1200).
pub const FRAME_S: f64 = 1.0 / 1200.0;
const MAGIC: u16 = 18458;
const INSTANCES: u16 = 16;
const SPIN_MIN: f64 = 0.15;
const SPIN_MAX: f64 = 0.95;
/// Plant rotor i ← ArduPilot servo channel (0-based) `SERVO_OF_ROTOR[i]`.
const SERVO_OF_ROTOR: [usize; 4] = [2, 1, 3, 0];

/// Osprey's parameters for the plant under mocap, over ArduPilot's copter defaults and
/// before the vehicle's own file (`hw/ardupilot.parm`).
fn frame_params() -> String {
    "FRAME_CLASS 1\nFRAME_TYPE 0\nMOT_THST_EXPO 1.0\nMOT_SPIN_MIN 0.15\nMOT_SPIN_MAX 0.95\n\
     MOT_BAT_VOLT_MAX 0\nGPS1_TYPE 0\nCOMPASS_ENABLE 0\nCOMPASS_USE 0\n"
        .to_string()
}

/// The vehicle's ArduPilot parameter file, less its serial-port settings (in SITL the
/// companion is on SERIAL0 over UDP).
fn vehicle_file() -> String {
    const FILE: &str = include_str!("../../../hw/ardupilot.parm");
    FILE.lines()
        .filter(|l| !l.trim_start().starts_with("SERIAL"))
        .map(|l| format!("{l}\n"))
        .collect()
}

/// A parameter's value in the vehicle's ArduPilot file (`NAME value` lines), e.g. for the
/// emulated ArduPilot to be configured as the vehicle is.
pub fn vehicle_file_param(name: &str) -> Option<f64> {
    vehicle_file().lines().find_map(|l| {
        let mut w = l.split_whitespace();
        (w.next() == Some(name))
            .then(|| w.next().and_then(|v| v.parse().ok()))
            .flatten()
    })
}

#[derive(Debug, Clone)]
pub struct ArdupilotOptions {
    /// `build/sitl/bin/arducopter` inside an ArduPilot source tree.
    pub bin: PathBuf,
    pub run_dir: PathBuf,
    /// Parameters over Osprey's and the vehicle file's.
    pub params: Vec<(String, f64)>,
    pub seed: u64,
    pub connect_timeout: Duration,
    pub answer_timeout: Duration,
}

impl ArdupilotOptions {
    pub fn new(bin: PathBuf, run_dir: PathBuf) -> Self {
        Self {
            bin,
            run_dir,
            params: Vec::new(),
            seed: 1,
            connect_timeout: Duration::from_secs(60),
            answer_timeout: Duration::from_secs(2),
        }
    }
}

#[derive(Debug, Clone, Default, PartialEq)]
pub struct ArdupilotStats {
    pub frames: u64,
    /// Frames ArduPilot did not send within `answer_timeout` (the world stepped on).
    pub unanswered: u64,
    pub bad_packets: u64,
    pub keepalive_steps: u64,
}

struct JsonLink {
    sock: UdpSocket,
    ap: Option<SocketAddr>,
    sensors: Sensors,
    omega_max: f64,
    motors_rad_s: [f64; 4],
    stats: ArdupilotStats,
    answer_timeout: Duration,
    /// Unanswered frames in a row: ArduPilot hung (a `PANIC:` in SITL hangs, not exits).
    silent_in_row: u32,
    log: PathBuf,
}

/// Unanswered frames in a row after which ArduPilot counts as gone (with the default
/// 2 s answer timeout: 6 s of silence).
const SILENT_FRAMES_GONE: u32 = 3;

pub struct ArdupilotSitl {
    child: Option<Child>,
    /// The plant, stepped at every JSON frame (ArduPilot's clock offset, its idle phase).
    lockstep: Lockstep<JsonLink>,
    relay: Relay,
    run_dir: PathBuf,
}

fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> FirmwareError {
    move |source| FirmwareError::Io { what, source }
}

impl ArdupilotSitl {
    pub fn launch(opts: &ArdupilotOptions, vehicle: PlantVehicle) -> Result<Self, FirmwareError> {
        let bin = opts.bin.canonicalize().map_err(|e| {
            FirmwareError::Launch(format!("ArduPilot binary {}: {e}", opts.bin.display()))
        })?;
        // build/sitl/bin/arducopter → the source tree's Tools/autotest/default_params.
        let defaults = bin
            .ancestors()
            .nth(4)
            .map(|src| src.join("Tools/autotest/default_params/copter.parm"))
            .filter(|p| p.is_file())
            .ok_or_else(|| {
                FirmwareError::Launch(format!(
                    "{}: no Tools/autotest/default_params/copter.parm in its source tree \
                     (give the arducopter of build/sitl/bin inside an ArduPilot checkout)",
                    bin.display()
                ))
            })?;
        std::fs::create_dir_all(&opts.run_dir).map_err(io("create ArduPilot's run directory"))?;
        // Absolute: ArduPilot runs in the run directory and reads `--defaults` from there.
        let run_dir = opts
            .run_dir
            .canonicalize()
            .map_err(io("resolve ArduPilot's run directory"))?;
        let opts = &ArdupilotOptions {
            run_dir,
            ..opts.clone()
        };
        let mut parm = frame_params() + &vehicle_file();
        for (n, v) in &opts.params {
            parm.push_str(&format!("{n} {v}\n"));
        }
        let osprey_parm = opts.run_dir.join("osprey.parm");
        std::fs::write(&osprey_parm, parm).map_err(io("write osprey.parm"))?;
        // The first instance whose JSON port and a relay port are free.
        // (ArduPilot also listens on TCP 5760 + 10i for its SERIAL1/2: an instance whose
        // ports another ArduPilot holds would fail to bind them and hang.)
        let tcp_free = |i: u16| {
            (0..4).all(|k| {
                std::net::TcpListener::bind((Ipv4Addr::UNSPECIFIED, 5760 + 10 * i + k)).is_ok()
            })
        };
        let (instance, sock) = (0..INSTANCES)
            .find_map(|i| {
                if !tcp_free(i) {
                    return None;
                }
                UdpSocket::bind((Ipv4Addr::LOCALHOST, 9002 + 10 * i))
                    .ok()
                    .map(|s| (i, s))
            })
            .ok_or_else(|| FirmwareError::Launch("no free ArduPilot JSON port 9002+10i".into()))?;
        let fw_side =
            UdpSocket::bind((Ipv4Addr::LOCALHOST, 0)).map_err(io("bind the MAVLink relay"))?;
        let fw_port = fw_side.local_addr().map_err(io("relay address"))?.port();
        let log = std::fs::File::create(opts.run_dir.join("arducopter.log"))
            .map_err(io("create arducopter.log"))?;
        let log2 = log.try_clone().map_err(io("arducopter.log"))?;
        let child = Command::new(&bin)
            .current_dir(&opts.run_dir)
            .arg("--model")
            .arg("JSON")
            .arg("-I")
            .arg(instance.to_string())
            .arg("--defaults")
            .arg(format!("{},{}", defaults.display(), osprey_parm.display()))
            .arg("--serial0")
            .arg(format!("udpclient:127.0.0.1:{fw_port}"))
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2)
            .spawn()
            .map_err(|e| FirmwareError::Launch(format!("start {}: {e}", bin.display())))?;
        let relay = Relay::start(fw_side, None).map_err(io("start the MAVLink relay"))?;
        sock.set_read_timeout(Some(Duration::from_millis(200)))
            .map_err(io("JSON socket"))?;
        let g = vehicle.plant().env().gravity_m_s2;
        let mut link = JsonLink {
            sock,
            ap: None,
            sensors: Sensors::new(SensorNoise::default(), opts.seed, g),
            omega_max: vehicle.plant().params().rotors.speed_max_rad_s,
            motors_rad_s: [0.0; 4],
            stats: ArdupilotStats::default(),
            answer_timeout: opts.answer_timeout,
            silent_in_row: 0,
            log: opts.run_dir.join("arducopter.log"),
        };
        let mut me = Some(child);
        // Wait for ArduPilot's first servo packet.
        let deadline = Instant::now() + opts.connect_timeout;
        let mut buf = [0u8; 256];
        loop {
            match link.sock.recv_from(&mut buf) {
                Ok((n, from)) if n >= 40 && u16::from_le_bytes([buf[0], buf[1]]) == MAGIC => {
                    link.ap = Some(from);
                    break;
                }
                Ok(_) => link.stats.bad_packets += 1,
                Err(_) => {}
            }
            if let Some(c) = me.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                return Err(FirmwareError::Launch(format!(
                    "arducopter exited ({status}) before its first servo packet; see {}",
                    opts.run_dir.join("arducopter.log").display()
                )));
            }
            if let Some(why) = panicked(&opts.run_dir.join("arducopter.log")) {
                if let Some(mut c) = me.take() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                return Err(FirmwareError::Launch(format!(
                    "arducopter stopped: {why} (see {})",
                    opts.run_dir.join("arducopter.log").display()
                )));
            }
            if Instant::now() > deadline {
                if let Some(mut c) = me.take() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                return Err(FirmwareError::Launch(format!(
                    "arducopter sent no servo packet within {:?}; see {}",
                    opts.connect_timeout,
                    opts.run_dir.join("arducopter.log").display()
                )));
            }
        }
        // Answer that first packet, then idle at the wall clock's pace until the world's
        // first step (ArduPilot's MAVLink runs on its simulated clock).
        let at_rest = *vehicle.plant().state();
        link.reply(FRAME_S, &at_rest)?;
        // The whole pre-roll here, before the companion can connect: ArduPilot's clock runs
        // many times the wall's meanwhile, and a companion heartbeat then seemed seconds
        // apart to its GCS failsafe (measured: "Arm: GCS failsafe on").
        let mut t = FRAME_S;
        while t < PREROLL_S {
            link.receive_outputs()?;
            link.motors_rad_s = [0.0; 4];
            t += FRAME_S;
            link.reply(t, &at_rest)?;
        }
        let lockstep = Lockstep::start("ArduPilot", link, t, FRAME_S, vehicle)?;
        Ok(Self {
            child: me,
            lockstep,
            relay,
            run_dir: opts.run_dir.clone(),
        })
    }

    pub fn stats(&self) -> &ArdupilotStats {
        self.lockstep.stats()
    }
}

impl Firmware for ArdupilotSitl {
    fn time_s(&self) -> f64 {
        self.lockstep.time_s()
    }

    fn advance_to(&mut self, to_s: f64) -> Result<(), FirmwareError> {
        self.lockstep.advance_to(to_s)?;
        self.relay.set_time(self.lockstep.time_s());
        Ok(())
    }

    fn keepalive_step(&mut self) -> Result<(), FirmwareError> {
        self.lockstep.keepalive_step()?;
        self.relay.set_time(self.lockstep.time_s());
        Ok(())
    }

    fn relay(&self) -> &Relay {
        &self.relay
    }

    fn vehicle(&self) -> &PlantVehicle {
        self.lockstep.vehicle()
    }

    fn vehicle_mut(&mut self) -> &mut PlantVehicle {
        self.lockstep.vehicle_mut()
    }

    fn run_dir(&self) -> &Path {
        &self.run_dir
    }
}

impl FrameLink for JsonLink {
    type Stats = ArdupilotStats;

    /// ArduPilot's outputs for the last state, before the plant moves one frame on: one
    /// frame per reply.
    fn before_frame(&mut self) -> Result<(), FirmwareError> {
        self.receive_outputs()
    }

    fn after_frame(&mut self, t_fw: f64, state: &PlantState) -> Result<(), FirmwareError> {
        self.reply(t_fw, state)
    }

    /// At rest whatever ArduPilot asks (it is disarmed; its outputs are only read to keep
    /// the frames paired).
    fn idle_frame(&mut self, t_fw: f64, at_rest: &PlantState) -> Result<(), FirmwareError> {
        self.receive_outputs()?;
        self.motors_rad_s = [0.0; 4];
        self.reply(t_fw, at_rest)
    }

    fn motors_rad_s(&self) -> [f64; 4] {
        self.motors_rad_s
    }

    fn stats(&self, keepalive_steps: u64) -> ArdupilotStats {
        ArdupilotStats {
            keepalive_steps,
            ..self.stats.clone()
        }
    }
}

impl JsonLink {
    /// The next servo packet: the motor speeds it asks for.
    fn receive_outputs(&mut self) -> Result<(), FirmwareError> {
        let started = Instant::now();
        let mut buf = [0u8; 256];
        loop {
            match self.sock.recv_from(&mut buf) {
                Ok((n, from)) if n >= 40 && u16::from_le_bytes([buf[0], buf[1]]) == MAGIC => {
                    self.ap = Some(from);
                    let pwm = |ch: usize| {
                        f64::from(u16::from_le_bytes([buf[8 + 2 * ch], buf[9 + 2 * ch]]))
                    };
                    self.motors_rad_s = std::array::from_fn(|i| {
                        let u = (pwm(SERVO_OF_ROTOR[i]) - 1000.0) / 1000.0;
                        let spin = ((u - SPIN_MIN) / (SPIN_MAX - SPIN_MIN)).clamp(0.0, 1.0);
                        if u.is_finite() && u > SPIN_MIN {
                            spin * self.omega_max
                        } else {
                            0.0
                        }
                    });
                    self.stats.frames += 1;
                    self.silent_in_row = 0;
                    return Ok(());
                }
                Ok(_) => self.stats.bad_packets += 1,
                Err(e)
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) => {}
                Err(e) => return Err(io("read ArduPilot's servo packet")(e)),
            }
            if started.elapsed() > self.answer_timeout {
                self.stats.unanswered += 1;
                self.silent_in_row += 1;
                if self.silent_in_row >= SILENT_FRAMES_GONE {
                    let why = panicked(&self.log).unwrap_or_else(|| "no PANIC line".into());
                    return Err(FirmwareError::Exited(format!(
                        "ArduPilot stopped answering ({} frames unanswered in a row): {why}; \
                         see {}",
                        self.silent_in_row,
                        self.log.display()
                    )));
                }
                return Ok(());
            }
        }
    }

    /// The state at ArduPilot time `t` as the JSON backend reads it (no spaces: its parser
    /// wants `"key":value`).
    fn reply(&mut self, t: f64, state: &PlantState) -> Result<(), FirmwareError> {
        let s = self.sensors.sample(state, FRAME_S);
        let p = osprey::frames::ned_from_world(state.pos_w_m);
        let v = osprey::frames::ned_from_world(state.vel_w_m_s);
        let q = s.q_ned_frd.quaternion();
        let mut out = Vec::with_capacity(320);
        let _ = write!(
            out,
            "\n{{\"timestamp\":{t:.6},\"no_time_sync\":1,\"imu\":{{\"gyro\":[{:.6},{:.6},{:.6}],\"accel_body\":[{:.6},{:.6},{:.6}]}},\
             \"position\":[{:.6},{:.6},{:.6}],\"velocity\":[{:.6},{:.6},{:.6}],\
             \"quaternion\":[{:.8},{:.8},{:.8},{:.8}]}}\n",
            s.gyro_frd_rad_s.x,
            s.gyro_frd_rad_s.y,
            s.gyro_frd_rad_s.z,
            s.accel_frd_m_s2.x,
            s.accel_frd_m_s2.y,
            s.accel_frd_m_s2.z,
            p.x,
            p.y,
            p.z,
            v.x,
            v.y,
            v.z,
            q.w,
            q.i,
            q.j,
            q.k
        );
        if let Some(to) = self.ap {
            self.sock
                .send_to(&out, to)
                .map_err(io("send ArduPilot its state"))?;
        }
        Ok(())
    }
}

/// ArduPilot's `PANIC:` line, if its log has one (it then hangs rather than exits).
fn panicked(log: &Path) -> Option<String> {
    let text = std::fs::read_to_string(log).ok()?;
    text.lines()
        .find(|l| l.starts_with("PANIC"))
        .map(|l| l.trim().to_string())
}

/// Simulated time ArduPilot sits on the ground before the world starts, as fast as it
/// runs: its EKF aligns and its IMU consistency checks settle. Before that it refuses to arm
/// ("AHRS: EKF3 not started", "EKF attitude is bad", then "Accels inconsistent" and "Gyros
/// inconsistent": each IMU check must pass for 10 s of its clock, and the gyro check is
/// reached only once the accelerometer check passes — measured: ArduPilot boots about 3 s
/// in, the gyros count from about 15 s, so arming is possible from about 25 s).
pub const PREROLL_S: f64 = 40.0;

impl Drop for ArdupilotSitl {
    fn drop(&mut self) {
        // ArduPilot ignores SIGTERM while it waits for physics: SIGKILL.
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
        // (The idle stepper, if it still runs, stops as the lockstep drops, after this.)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plus_frame_maps_ardupilots_motors_onto_the_plants_rotors() {
        // Plant: 1 front, 2 left, 3 back, 4 right. ArduPilot plus: servo 1 right, 2 left,
        // 3 front, 4 back.
        assert_eq!(SERVO_OF_ROTOR, [2, 1, 3, 0]);
        let p = frame_params();
        assert!(
            p.contains("FRAME_CLASS 1\n") && p.contains("FRAME_TYPE 0\n"),
            "{p}"
        );
        // Battery compensation off as on the vehicle (copter.parm, loaded first, turns it on).
        assert!(frame_params().contains("MOT_BAT_VOLT_MAX 0\n"));
        let v = vehicle_file();
        assert!(v.contains("GUID_OPTIONS 8"), "{v}");
        assert!(v.contains("ATC_ANGLE_BOOST 0"), "{v}");
        assert_eq!(vehicle_file_param("ATC_ANGLE_BOOST"), Some(0.0));
        assert!(!v.contains("SERIAL2_PROTOCOL"), "{v}");
    }
}

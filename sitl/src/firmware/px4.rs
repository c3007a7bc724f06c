//! Real PX4 SITL firmware as the world's autopilot, through PX4's `simulator_mavlink`
//! interface, lockstep.
//!
//! ```text
//!  plant ──sensors──▶ HIL_SENSOR (TCP 4560+i, every 4 ms of world time) ──▶ PX4 (bin/px4)
//!  plant ◀─ω = u·ω_max── HIL_ACTUATOR_CONTROLS (u 0..1 per motor, PX4 motor order) ◀─┘
//!  companion ◀──UDP MAVLink──▶ Relay ◀──▶ PX4's offboard link (14580+i; it sends to 14540+i)
//! ```
//!
//! PX4 runs in lockstep: its clock is the `time_usec` of the last HIL_SENSOR, and it answers
//! each one with HIL_ACTUATOR_CONTROLS once its controllers have run on it; the world waits
//! for that answer before it moves the plant on. The plant moves between the 4 ms sensor
//! instants too (frames, payload events) on the last motor command.
//!
//! Airframe: `10016_none_iris` (PX4's quad for external simulators), its geometry replaced by
//! the plant's through `PX4_PARAM_*` (PX4's startup script applies every such variable):
//! `CA_ROTOR{0..3}_PX/PY/KM` are the plant's rotors 1..4 (the paper's "+": front, left, back,
//! right; rotors 1 and 3 turn clockwise seen from above, `KM` < 0), so PX4's control `i`
//! drives plant rotor `i + 1`. `THR_MDL_FAC` = 1: thrust is quadratic in the output (the
//! plant's `F = k_F ω²` with `ω = u ω_max`), which PX4 then linearises — so the companion's
//! normalised thrust means the same newtons as on the emulated autopilot (`4 k_F ω_max²`
//! full scale). EKF2 fuses only the companion's vision (no GPS, baro or magnetometer).

use std::io::Write;
use std::net::{Ipv4Addr, SocketAddr, TcpListener, TcpStream, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use ::mavlink::dialects::ardupilotmega::{
    HIL_SENSOR_DATA, HIL_STATE_QUATERNION_DATA, HilSensorUpdatedFlags, MavMessage, MavModeFlag,
};
use ::mavlink::{MavHeader, MavlinkReader, Message};

use super::lockstep::{FrameLink, Lockstep};
use super::proxy::Relay;
use super::sensors::{SensorNoise, Sensors};
use super::{Firmware, FirmwareError};
use crate::fc::plant_vehicle::PlantVehicle;
use crate::plant::PlantState;

/// PX4's sensor period in lockstep (the IMU rate of its Gazebo models), s.
pub const HIL_STEP_S: f64 = 0.004;
/// Instances tried for free ports (4560 + i, 14540 + i).
const INSTANCES: u32 = 32;
/// The wait for an answer before PX4 has given its first one.
const FIRST_ANSWER_POLL: Duration = Duration::from_millis(50);

/// How to start PX4.
#[derive(Debug, Clone)]
pub struct Px4Options {
    /// `build/px4_sitl_default/bin/px4`.
    pub bin: PathBuf,
    /// PX4's working directory (its parameters, logs); its console output goes to
    /// `px4.log` there.
    pub run_dir: PathBuf,
    /// Parameters over the airframe's (after Osprey's own, so they win).
    pub params: Vec<(String, f64)>,
    pub seed: u64,
    /// How long PX4 may take to boot and connect to the simulator (wall).
    pub connect_timeout: Duration,
    /// How long one lockstep answer may take (wall) before the world steps on without it.
    pub answer_timeout: Duration,
}

impl Px4Options {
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

/// Counters of the lockstep exchange.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Px4Stats {
    pub hil_steps: u64,
    /// Sensor messages PX4 did not answer within `answer_timeout` (the world stepped on).
    pub unanswered: u64,
    /// Steps the world took while the companion had not answered a frame (it was waiting
    /// on PX4, whose threads run on the simulated clock).
    pub keepalive_steps: u64,
    pub actuator_msgs: u64,
    /// Wall time spent waiting for PX4's answers, s.
    pub wait_wall_s: f64,
}

/// The parameters that make PX4's `none_iris` the plant's vehicle under mocap, given the
/// plant's rotor arm `d` (m), moment ratio `k_M / k_F` (m) and hover thrust (collective at
/// which it hovers, 0..1).
///
/// `MPC_THR_HOVER` matters beyond the position modes: PX4's hover-thrust estimator does not
/// run while the companion flies attitude setpoints, and a LAND without a position estimate
/// (the mocap lost) is PX4's Descend, which commands hover thrust less 0.3 m/s² *blind*.
/// Left at its default 0.5 on a vehicle that hovers at 0.35, that climbs at about 4 m/s²:
/// measured in this SITL, the vehicle was 271 m up 29 s after the mocap went.
pub fn vehicle_params(arm_m: f64, km_ratio_m: f64, hover_thrust: f64) -> Vec<(String, f64)> {
    let mut p: Vec<(String, f64)> = vec![
        // Vision: EV position, velocity, yaw and height (the height reference); no GPS or
        // magnetometer. The barometer stays on as the fallback height, as
        // hw/px4-params.params leaves it: with the companion gone (no vision either) PX4's
        // failsafe then descends on a height; with it off PX4 ended 6.9 m up (measured).
        ("EKF2_EV_CTRL".into(), 15.0),
        ("EKF2_HGT_REF".into(), 3.0),
        ("EKF2_GPS_CTRL".into(), 0.0),
        ("EKF2_BARO_CTRL".into(), 1.0),
        ("EKF2_MAG_TYPE".into(), 5.0),
        ("SYS_HAS_MAG".into(), 0.0),
        ("SYS_HAS_GPS".into(), 0.0),
        ("THR_MDL_FAC".into(), 1.0),
        ("CA_ROTOR_COUNT".into(), 4.0),
        ("MPC_THR_HOVER".into(), hover_thrust),
    ];
    // Plant rotors 1..4 at +x, +y, −x, −y (FLU) = FRD (d, 0), (0, −d), (−d, 0), (0, d);
    // 1 and 3 clockwise from above (reaction torque yaws the body left: KM < 0 in PX4's
    // convention, where KM > 0 is a counter-clockwise rotor).
    let rotors = [
        (arm_m, 0.0, -km_ratio_m),
        (0.0, -arm_m, km_ratio_m),
        (-arm_m, 0.0, -km_ratio_m),
        (0.0, arm_m, km_ratio_m),
    ];
    for (i, (px, py, km)) in rotors.iter().enumerate() {
        p.push((format!("CA_ROTOR{i}_PX"), nonzero(*px)));
        p.push((format!("CA_ROTOR{i}_PY"), nonzero(*py)));
        p.push((format!("CA_ROTOR{i}_KM"), *km));
    }
    p
}

/// PX4's startup script applies `PX4_PARAM_*` *before* the airframe's `param set-default`
/// lines, and `param set` to a parameter's compiled default leaves it unmarked: the
/// airframe then moves it. A rotor coordinate of exactly 0 (compiled default 0) was so
/// replaced by the iris's 0.245 m — PX4 flew a geometry that was not there (constant
/// unallocated pitch torque, a 5° estimator tilt error, 8 cm hover RMS). A micrometre is 0
/// for the allocation and sticks.
fn nonzero(x: f64) -> f64 {
    if x == 0.0 { 1e-6 } else { x }
}

/// The simulator end of PX4's lockstep link: sensor messages out, motor outputs in.
/// Movable, so that an idle thread can keep PX4's clock running while the companion
/// connects.
struct HilLink {
    reader: MavlinkReader<TcpStream>,
    writer: TcpStream,
    sensors: Sensors,
    seq: u8,
    omega_max: f64,
    answer_timeout: Duration,
    motors_rad_s: [f64; 4],
    stats: Px4Stats,
    run_dir: PathBuf,
}

/// The idle thread: PX4 stepped at the wall clock's pace on the plant at rest.
/// PX4 running, connected, and the plant it flies.
pub struct Px4Sitl {
    child: Option<Child>,
    instance: u32,
    /// The plant, stepped at every HIL_SENSOR instant (PX4's clock offset, its idle phase).
    lockstep: Lockstep<HilLink>,
    relay: Relay,
    run_dir: PathBuf,
}

fn io(what: &'static str) -> impl FnOnce(std::io::Error) -> FirmwareError {
    move |source| FirmwareError::Io { what, source }
}

/// The first instance whose simulator port and offboard port are both free.
fn free_instance() -> Result<(u32, TcpListener, UdpSocket), FirmwareError> {
    for i in 0..INSTANCES {
        let Ok(tcp) = TcpListener::bind((Ipv4Addr::LOCALHOST, 4560 + i as u16)) else {
            continue;
        };
        let Ok(udp) = UdpSocket::bind((Ipv4Addr::LOCALHOST, 14540 + i as u16)) else {
            continue;
        };
        return Ok((i, tcp, udp));
    }
    Err(FirmwareError::Launch(format!(
        "no free PX4 instance: TCP 4560..{} and UDP 14540..{} are all taken",
        4560 + INSTANCES,
        14540 + INSTANCES
    )))
}

impl Px4Sitl {
    /// Start PX4 on `vehicle`'s plant and wait until it is connected as the simulator's
    /// client. The plant does not move until [`Px4Sitl::advance_to`].
    pub fn launch(opts: &Px4Options, vehicle: PlantVehicle) -> Result<Self, FirmwareError> {
        let bin = opts.bin.canonicalize().map_err(|e| {
            FirmwareError::Launch(format!("PX4 binary {}: {e}", opts.bin.display()))
        })?;
        let etc = bin
            .parent()
            .and_then(Path::parent)
            .map(|b| b.join("etc"))
            .filter(|e| e.join("init.d-posix").is_dir())
            .ok_or_else(|| {
                FirmwareError::Launch(format!(
                    "{}: no etc/init.d-posix beside bin/ (give the px4 of a \
                     build/px4_sitl_default tree)",
                    bin.display()
                ))
            })?;
        std::fs::create_dir_all(&opts.run_dir).map_err(io("create PX4's run directory"))?;
        let (instance, listener, offboard) = free_instance()?;
        let log =
            std::fs::File::create(opts.run_dir.join("px4.log")).map_err(io("create px4.log"))?;
        let log2 = log.try_clone().map_err(io("px4.log"))?;
        let p = vehicle.plant().params().rotors.clone();
        let mut cmd = Command::new(&bin);
        cmd.arg("-d")
            .arg("-i")
            .arg(instance.to_string())
            .arg("-w")
            .arg(&opts.run_dir)
            .arg(&etc)
            .env("PX4_SYS_AUTOSTART", "10016")
            .env("PX4_SIM_MODEL", "none_iris")
            .stdin(Stdio::null())
            .stdout(log)
            .stderr(log2);
        // THR_MDL_FAC 1: PX4's collective is proportional to thrust, all rotors at full
        // speed being 1.
        let weight_n = vehicle.plant().total_mass_kg() * vehicle.plant().env().gravity_m_s2;
        let hover = weight_n / (4.0 * p.k_f * p.speed_max_rad_s.powi(2));
        for (name, value) in vehicle_params(p.arm_m, p.k_m / p.k_f, hover)
            .iter()
            .chain(&opts.params)
        {
            cmd.env(format!("PX4_PARAM_{name}"), format!("{value}"));
        }
        let child = cmd
            .spawn()
            .map_err(|e| FirmwareError::Launch(format!("start {}: {e}", bin.display())))?;
        let mut me_child = Some(child);
        // PX4 connects to us (simulator_mavlink is the TCP client).
        listener
            .set_nonblocking(true)
            .map_err(io("simulator listener"))?;
        let deadline = Instant::now() + opts.connect_timeout;
        let stream = loop {
            match listener.accept() {
                Ok((s, _)) => break s,
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
                Err(e) => return Err(io("accept PX4's simulator connection")(e)),
            }
            if let Some(c) = me_child.as_mut()
                && let Ok(Some(status)) = c.try_wait()
            {
                return Err(FirmwareError::Launch(format!(
                    "PX4 exited ({status}) before connecting; see {}",
                    opts.run_dir.join("px4.log").display()
                )));
            }
            if Instant::now() > deadline {
                if let Some(mut c) = me_child.take() {
                    let _ = c.kill();
                    let _ = c.wait();
                }
                return Err(FirmwareError::Launch(format!(
                    "PX4 did not connect to the simulator port {} within {:?}; see {}",
                    4560 + instance,
                    opts.connect_timeout,
                    opts.run_dir.join("px4.log").display()
                )));
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        stream
            .set_nonblocking(false)
            .map_err(io("simulator socket"))?;
        stream.set_nodelay(true).map_err(io("simulator socket"))?;
        // PX4 does not answer its first few sensor messages (its modules are still
        // starting): short waits until it does, then the full bound.
        stream
            .set_read_timeout(Some(FIRST_ANSWER_POLL))
            .map_err(io("simulator socket"))?;
        let writer = stream.try_clone().map_err(io("simulator socket"))?;
        let relay = Relay::start(
            offboard,
            Some(SocketAddr::from((
                Ipv4Addr::LOCALHOST,
                14580 + instance as u16,
            ))),
        )
        .map_err(io("start the MAVLink relay"))?;
        let g = vehicle.plant().env().gravity_m_s2;
        let link = HilLink {
            reader: MavlinkReader::new(stream),
            writer,
            sensors: Sensors::new(SensorNoise::default(), opts.seed, g),
            seq: 0,
            omega_max: p.speed_max_rad_s,
            answer_timeout: opts.answer_timeout,
            motors_rad_s: [0.0; 4],
            stats: Px4Stats::default(),
            run_dir: opts.run_dir.clone(),
        };
        // Until the world's first step PX4 runs on the wall clock's pace with the vehicle at
        // rest: it boots, and its MAVLink link answers the companion's handshake (in
        // lockstep its threads wait on the simulator's time).
        let lockstep = Lockstep::start("PX4", link, 0.0, HIL_STEP_S, vehicle)?;
        Ok(Self {
            child: me_child,
            instance,
            lockstep,
            relay,
            run_dir: opts.run_dir.clone(),
        })
    }

    pub fn instance(&self) -> u32 {
        self.instance
    }

    pub fn run_dir(&self) -> &Path {
        &self.run_dir
    }

    /// Where the companion's MAVLink connects (`udpout:` this).
    pub fn companion_addr(&self) -> SocketAddr {
        self.relay.companion_addr()
    }

    pub fn relay(&self) -> &Relay {
        &self.relay
    }

    pub fn stats(&self) -> &Px4Stats {
        self.lockstep.stats()
    }

    pub fn time_s(&self) -> f64 {
        self.lockstep.time_s()
    }

    pub fn vehicle(&self) -> &PlantVehicle {
        self.lockstep.vehicle()
    }

    pub fn vehicle_mut(&mut self) -> &mut PlantVehicle {
        self.lockstep.vehicle_mut()
    }

    /// Move the world to `to_s`: the plant on the last motor command, and a sensor
    /// exchange with PX4 at every 4 ms instant on the way.
    pub fn advance_to(&mut self, to_s: f64) -> Result<(), FirmwareError> {
        self.lockstep.advance_to(to_s)?;
        self.relay.set_time(self.lockstep.time_s());
        Ok(())
    }

    /// One sensor period on, with nobody's answer awaited (see the world's lockstep wait).
    pub fn keepalive_step(&mut self) -> Result<(), FirmwareError> {
        self.lockstep.keepalive_step()?;
        self.relay.set_time(self.lockstep.time_s());
        Ok(())
    }

    /// PX4's motor outputs as last applied, rad/s (plant order).
    pub fn motor_cmd_rad_s(&self) -> [f64; 4] {
        self.lockstep.motors_rad_s()
    }
}

impl FrameLink for HilLink {
    type Stats = Px4Stats;

    fn before_frame(&mut self) -> Result<(), FirmwareError> {
        // PX4 answered the last HIL_SENSOR before the world moved on.
        Ok(())
    }

    fn after_frame(&mut self, t_fw: f64, state: &PlantState) -> Result<(), FirmwareError> {
        self.exchange(t_fw, state)
    }

    fn idle_frame(&mut self, t_fw: f64, at_rest: &PlantState) -> Result<(), FirmwareError> {
        self.exchange(t_fw, at_rest)
    }

    fn motors_rad_s(&self) -> [f64; 4] {
        self.motors_rad_s
    }

    fn stats(&self, keepalive_steps: u64) -> Px4Stats {
        Px4Stats {
            keepalive_steps,
            ..self.stats.clone()
        }
    }
}

impl HilLink {
    fn send(&mut self, msg: &MavMessage) -> Result<(), FirmwareError> {
        let header = MavHeader {
            system_id: 1,
            component_id: 51,
            sequence: self.seq,
        };
        self.seq = self.seq.wrapping_add(1);
        let mut out = Vec::with_capacity(128);
        ::mavlink::write_v2_msg(&mut out, header, msg)
            .map_err(|e| FirmwareError::Launch(format!("encode {}: {e}", msg.message_name())))?;
        self.writer
            .write_all(&out)
            .map_err(io("send to PX4's simulator link"))
    }

    /// HIL_SENSOR at PX4 time `t` for the plant in `state`, then PX4's motor outputs.
    fn exchange(&mut self, t: f64, state: &PlantState) -> Result<(), FirmwareError> {
        let time_usec = (t * 1e6).round() as u64;
        let s = self.sensors.sample(state, HIL_STEP_S);
        let f = |x: f64| x as f32;
        let sensor = HIL_SENSOR_DATA {
            time_usec,
            xacc: f(s.accel_frd_m_s2.x),
            yacc: f(s.accel_frd_m_s2.y),
            zacc: f(s.accel_frd_m_s2.z),
            xgyro: f(s.gyro_frd_rad_s.x),
            ygyro: f(s.gyro_frd_rad_s.y),
            zgyro: f(s.gyro_frd_rad_s.z),
            xmag: f(s.mag_frd_gauss.x),
            ymag: f(s.mag_frd_gauss.y),
            zmag: f(s.mag_frd_gauss.z),
            abs_pressure: f(s.pressure_hpa),
            diff_pressure: 0.0,
            pressure_alt: f(s.pressure_alt_m),
            temperature: f(s.temperature_c),
            // Accelerometer, gyro, magnetometer, absolute pressure, pressure altitude and
            // temperature (0x1BFF): no airspeed.
            fields_updated: HilSensorUpdatedFlags::from_bits_truncate(0x1BFF),
            id: 0,
        };
        self.send(&MavMessage::HIL_SENSOR(sensor))?;
        // Ground truth, for PX4's own log (12.5 Hz).
        if self.stats.hil_steps % 20 == 0 {
            let st = *state;
            let q = s.q_ned_frd.quaternion();
            let v_ned = osprey::frames::ned_from_world(st.vel_w_m_s);
            let rate = osprey::frames::rate_frd_from_flu(st.rate_b_rad_s);
            let cm = |x: f64| (x * 100.0).clamp(-32767.0, 32767.0) as i16;
            self.send(&MavMessage::HIL_STATE_QUATERNION(
                HIL_STATE_QUATERNION_DATA {
                    time_usec,
                    attitude_quaternion: [f(q.w), f(q.i), f(q.j), f(q.k)],
                    rollspeed: f(rate.x),
                    pitchspeed: f(rate.y),
                    yawspeed: f(rate.z),
                    lat: 0,
                    lon: 0,
                    alt: ((super::sensors::ORIGIN_AMSL_M + st.pos_w_m.z) * 1000.0) as i32,
                    vx: cm(v_ned.x),
                    vy: cm(v_ned.y),
                    vz: cm(v_ned.z),
                    ind_airspeed: 0,
                    true_airspeed: 0,
                    xacc: 0,
                    yacc: 0,
                    zacc: 0,
                },
            ))?;
        }
        self.stats.hil_steps += 1;
        // PX4 stamps its answer with the lockstep time it ran on: wait for this step's.
        let started = Instant::now();
        let answered = loop {
            match self.reader.read_any_message::<MavMessage>() {
                Ok((_, MavMessage::HIL_ACTUATOR_CONTROLS(a))) => {
                    if self.stats.actuator_msgs == 0 {
                        let _ = self
                            .reader
                            .get_ref()
                            .set_read_timeout(Some(self.answer_timeout));
                    }
                    self.stats.actuator_msgs += 1;
                    let armed = a.mode.contains(MavModeFlag::MAV_MODE_FLAG_SAFETY_ARMED);
                    self.motors_rad_s = std::array::from_fn(|i| {
                        let u = f64::from(a.controls[i]);
                        if armed && u.is_finite() {
                            u.clamp(0.0, 1.0) * self.omega_max
                        } else {
                            0.0
                        }
                    });
                    if a.time_usec >= time_usec {
                        break true;
                    }
                }
                Ok(_) => {}
                Err(::mavlink::error::MessageReadError::Io(e))
                    if matches!(
                        e.kind(),
                        std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                    ) =>
                {
                    break false;
                }
                Err(::mavlink::error::MessageReadError::Io(e)) => {
                    return Err(FirmwareError::Exited(format!(
                        "PX4's simulator link closed ({e}); see {}",
                        self.run_dir.join("px4.log").display()
                    )));
                }
                Err(_) => {}
            }
            let bound = if self.stats.actuator_msgs == 0 {
                FIRST_ANSWER_POLL
            } else {
                self.answer_timeout
            };
            if started.elapsed() > bound {
                break false;
            }
        };
        self.stats.wait_wall_s += started.elapsed().as_secs_f64();
        if !answered {
            self.stats.unanswered += 1;
        }
        Ok(())
    }
}

impl Drop for Px4Sitl {
    fn drop(&mut self) {
        if let Some(mut c) = self.child.take() {
            // SIGTERM first: PX4 closes its log; then make sure.
            unsafe {
                libc::kill(c.id() as i32, libc::SIGTERM);
            }
            let deadline = Instant::now() + Duration::from_secs(3);
            while Instant::now() < deadline {
                if let Ok(Some(_)) = c.try_wait() {
                    return;
                }
                std::thread::sleep(Duration::from_millis(20));
            }
            let _ = c.kill();
            let _ = c.wait();
        }
    }
}

impl Firmware for Px4Sitl {
    fn time_s(&self) -> f64 {
        Px4Sitl::time_s(self)
    }
    fn advance_to(&mut self, to_s: f64) -> Result<(), FirmwareError> {
        Px4Sitl::advance_to(self, to_s)
    }
    fn keepalive_step(&mut self) -> Result<(), FirmwareError> {
        Px4Sitl::keepalive_step(self)
    }
    fn relay(&self) -> &Relay {
        Px4Sitl::relay(self)
    }
    fn vehicle(&self) -> &PlantVehicle {
        Px4Sitl::vehicle(self)
    }
    fn vehicle_mut(&mut self) -> &mut PlantVehicle {
        Px4Sitl::vehicle_mut(self)
    }
    fn run_dir(&self) -> &Path {
        Px4Sitl::run_dir(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_plants_geometry_goes_to_px4_with_no_parameter_at_its_compiled_default_of_zero() {
        let p = vehicle_params(0.225, 0.0166, 0.35);
        let get = |n: &str| p.iter().find(|(k, _)| k == n).map(|(_, v)| *v).unwrap();
        // "+": front, left (FRD y < 0), back, right; 1 and 3 clockwise (KM < 0).
        assert_eq!(get("CA_ROTOR0_PX"), 0.225);
        assert_eq!(get("CA_ROTOR1_PY"), -0.225);
        assert_eq!(get("CA_ROTOR2_PX"), -0.225);
        assert_eq!(get("CA_ROTOR3_PY"), 0.225);
        assert!(get("CA_ROTOR0_KM") < 0.0 && get("CA_ROTOR1_KM") > 0.0);
        for n in [
            "CA_ROTOR0_PY",
            "CA_ROTOR1_PX",
            "CA_ROTOR2_PY",
            "CA_ROTOR3_PX",
        ] {
            assert!(get(n) != 0.0 && get(n).abs() < 1e-5, "{n} = {}", get(n));
        }
    }
}

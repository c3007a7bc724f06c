//! Building the world ([`SimWorld::spawn`]): the plant as the seed draws it, the servo bus on
//! a pty driving its joints, the autopilot flying it on the simulated clock (the emulator, or
//! real PX4 / ArduPilot SITL firmware), and the emulated Motive with the thread that answers
//! its commands — all on ephemeral loopback ports, with the [`Endpoints`] the companion
//! connects to.
//!
//! Each part is its own function so that `spawn` reads as the order things are built in;
//! that order matters once (the autopilot's mixer is configured before a scenario's thrust
//! loss is applied to the plant: the autopilot is not told of it).

use std::collections::VecDeque;
use std::net::{Ipv4Addr, SocketAddr};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::Duration;

use nalgebra::Vector3;
use osprey::config::{MocapConfig, MocapTransport};

use super::autopilot::Autopilot;
use super::faults::FaultState;
use super::{Endpoints, SimWorld, WorldConfig, WorldError, WorldStats, io};
use crate::coupling::{ServoJoints, lock};
use crate::fast::Scenario;
use crate::fc::plant_vehicle::{PlantVehicle, PlantVehicleConfig};
use crate::fc::{FcConfig, FlightController, Personality};
use crate::motive::Transport;
use crate::motive::{Body, MotiveConfig, MotiveServer, ObjectBody, PlantBodies, SourcePose};
use crate::plant::{EnvironmentParams, Plant};
use crate::servo::{EmulatedBus, EmulatorConfig, Physics, PhysicsClock};

/// The emulated Motive as the world holds it.
struct Motive {
    server: Arc<Mutex<MotiveServer>>,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<()>,
    /// The poses the next frame publishes (the stepper fills it).
    slot: Arc<Mutex<Vec<SourcePose>>>,
    bodies: PlantBodies,
    command_addr: SocketAddr,
}

impl SimWorld {
    pub fn spawn(cfg: WorldConfig) -> Result<Self, WorldError> {
        let seed = cfg.seed.unwrap_or(cfg.scenario.seed);
        // The seed's draws of the scenario's [randomize] table: the world flown (the
        // companion is built from the nominal scenario and is told none of it).
        let (drawn, _) = cfg.scenario.for_seed(seed)?;
        let sc = &drawn;
        let mut plant = world_plant(sc, cfg.quad_mass_kg)?;
        let eta0 = plant.state().eta_rad;

        // The servo bus on a pty, driving the plant's joints.
        let servo = EmulatedBus::spawn(EmulatorConfig {
            mounts: cfg.servo_mounts.to_vec(),
            initial_joint_rad: vec![eta0[0], eta0[1]],
            physics: Physics::External,
            baud: cfg.servo_baud,
            // The plant moves the joints (External): neither clock drives them.
            clock: PhysicsClock::default(),
        })?;
        let joints = ServoJoints::new(servo.shared())?;

        // The autopilot flying the plant on the simulated clock.
        let vcfg = vehicle_config(&plant, sc, cfg.personality, seed);
        // After the mixer's config is taken: the autopilot is not told of a thrust loss.
        plant.set_rotor_thrust_loss(sc.plant.thrust_loss);
        let end_effector0 = plant.end_effector_w();
        let vehicle = PlantVehicle::new(plant, vcfg, Some(joints))?;
        let fc = launch_autopilot(&cfg, sc, seed, vehicle)?;

        // Motive, unicast on an ephemeral command port; frames are sent by the stepper.
        let motive = spawn_motive(&cfg, sc, seed, end_effector0)?;
        let endpoints = endpoints(&cfg, sc.mocap.rate_hz, &fc, &servo, motive.command_addr);
        let m = &sc.mocap;
        Ok(Self {
            fc,
            motive: motive.server,
            motive_stop: motive.stop,
            motive_thread: Some(motive.thread),
            servo,
            endpoints,
            slot: motive.slot,
            bodies: motive.bodies,
            rate_hz: m.rate_hz,
            latency_s: m.latency_s,
            substep_s: 1.0 / sc.plant_rate_hz,
            scenario: sc.clone(),
            pacing: cfg.pacing,
            next_frame: 0,
            history: VecDeque::new(),
            next_exposure: 0,
            next_event: 0,
            setpoints_at_publish: 0,
            wall_start: None,
            stats: WorldStats::default(),
            faults: cfg.faults,
            fault_state: FaultState::default(),
            recent: VecDeque::new(),
            base_packet_loss: m.drop_prob,
            vehicle_body: cfg.vehicle_body,
            publish_clock: cfg.publish_clock,
        })
    }
}

/// The plant of the drawn scenario, with the frame mass `osprey tune` asks for.
fn world_plant(sc: &Scenario, quad_mass_kg: Option<f64>) -> Result<Plant, WorldError> {
    let mut params = sc.plant_params()?;
    if let Some(m) = quad_mass_kg {
        params.quad.mass_kg = m;
        params
            .validate()
            .map_err(|e| WorldError::Setup(format!("quad_mass_kg = {m}: {e}")))?;
    }
    let env = EnvironmentParams {
        wind: sc.wind.clone(),
        ..EnvironmentParams::default()
    };
    Ok(Plant::new(params, env)?)
}

/// How the autopilot's side of the plant flies: the scenario's attitude path (the
/// personality's own cascade), gyro noise, and the personality's landing.
fn vehicle_config(
    plant: &Plant,
    sc: &Scenario,
    personality: Personality,
    seed: u64,
) -> PlantVehicleConfig {
    let mut vcfg = PlantVehicleConfig::for_plant(plant);
    vcfg.inner.path = sc.autopilot.attitude;
    // The firmware's own cascade is the personality's: ArduPilot's attitude controller
    // for the ArduPilot personality (`inner::ardupilot_att`).
    if personality == Personality::Ardupilot && vcfg.inner.path == crate::inner::AttitudePath::Px4 {
        vcfg.inner.path = crate::inner::AttitudePath::Ardupilot;
    }
    vcfg.step_s = 1.0 / sc.plant_rate_hz;
    vcfg.gyro_sigma_rad_s = sc.autopilot.gyro_sigma_rad_s;
    vcfg.seed = seed;
    // Each firmware's landing as flown in its SITL on this plant (sitl/firmware/README.md,
    // "land detection"): PX4's AUTO.LAND descends at MPC_LAND_SPEED 0.7 m/s and its land
    // detector says landed 1.4 s after the touchdown; ArduPilot descends at LAND_SPEED
    // 0.5 m/s and is land-complete (and disarms) 2.35 s after it — the throttle winding
    // down to its floor, then LAND_DETECTOR_TRIGGER_SEC.
    match personality {
        Personality::Px4 => {
            vcfg.land_speed_m_s = 0.7;
            vcfg.land_detect_s = 1.4;
        }
        Personality::Ardupilot => {
            vcfg.land_speed_m_s = 0.5;
            vcfg.land_detect_s = 2.35;
        }
    }
    vcfg
}

/// The emulated autopilot's configuration: the scenario's setpoint latency, the world's
/// recording, log and signing, and the parameters over the personality's defaults.
fn fc_config(cfg: &WorldConfig, sc: &Scenario) -> FcConfig {
    let mut fcfg = FcConfig::new(cfg.personality, SocketAddr::from((Ipv4Addr::LOCALHOST, 0)));
    fcfg.setpoint_latency_s = sc.autopilot.setpoint_latency_s;
    fcfg.record = cfg.record_traffic;
    fcfg.log_path = cfg.autopilot_log_path.clone();
    fcfg.signing = cfg.fc_signing.clone();
    if cfg.personality == Personality::Ardupilot
        && !cfg.fc_params.iter().any(|(n, _)| n == "GUID_OPTIONS")
    {
        fcfg = fcfg.with_param("GUID_OPTIONS", 8.0);
    }
    // The emulated ArduPilot watches the companion's heartbeat as the vehicle file sets
    // real ArduPilot up to (FS_GCS_ENABLE 5 with the companion as its GCS), and reads
    // the thrust without angle boost as the file says.
    if cfg.personality == Personality::Ardupilot {
        for name in [
            "FS_GCS_ENABLE",
            "FS_GCS_TIMEOUT",
            "MAV_GCS_SYSID",
            "ATC_ANGLE_BOOST",
        ] {
            if let Some(v) = crate::firmware::ardupilot::vehicle_file_param(name) {
                fcfg = fcfg.with_param(name, v);
            }
        }
    }
    for (n, v) in &cfg.fc_params {
        fcfg = fcfg.with_param(n, *v);
    }
    fcfg
}

/// The autopilot flying `vehicle`: the emulator, or the firmware `cfg.firmware` names.
fn launch_autopilot(
    cfg: &WorldConfig,
    sc: &Scenario,
    seed: u64,
    vehicle: PlantVehicle,
) -> Result<Autopilot, WorldError> {
    Ok(match &cfg.firmware {
        None => Autopilot::Emulated(
            FlightController::spawn_simulated(fc_config(cfg, sc), Box::new(vehicle))
                .map_err(io("start the emulated autopilot"))?,
        ),
        Some(fw) => match &fw.spec {
            crate::firmware::FirmwareSpec::Px4Sitl(bin) => {
                let mut o = crate::firmware::px4::Px4Options::new(bin.clone(), fw.run_dir.clone());
                o.params = fw.params.clone();
                o.seed = seed;
                Autopilot::Firmware(Box::new(crate::firmware::px4::Px4Sitl::launch(
                    &o, vehicle,
                )?))
            }
            crate::firmware::FirmwareSpec::ArdupilotSitl(bin) => {
                let mut o = crate::firmware::ardupilot::ArdupilotOptions::new(
                    bin.clone(),
                    fw.run_dir.clone(),
                );
                o.params = fw.params.clone();
                o.seed = seed;
                Autopilot::Firmware(Box::new(crate::firmware::ardupilot::ArdupilotSitl::launch(
                    &o, vehicle,
                )?))
            }
        },
    })
}

/// Motive streaming the vehicle (and the object, at rest at the end effector's starting
/// point `end_effector0` until the plant holds a payload), with its command thread running.
fn spawn_motive(
    cfg: &WorldConfig,
    sc: &Scenario,
    seed: u64,
    end_effector0: Vector3<f64>,
) -> Result<Motive, WorldError> {
    let m = &sc.mocap;
    let mut bodies_cfg = vec![Body {
        name: cfg.vehicle_body.clone(),
        id: 1,
    }];
    let mut bodies = PlantBodies::vehicle(cfg.vehicle_body.clone());
    if let Some(name) = &cfg.object_body {
        bodies_cfg.push(Body {
            name: name.clone(),
            id: 2,
        });
        bodies = bodies.with_object(
            name.clone(),
            ObjectBody::Payload {
                resting_pos_w_m: end_effector0,
                resting_q_w_flu: nalgebra::UnitQuaternion::identity(),
            },
        );
    }
    let mcfg = MotiveConfig {
        addr: Ipv4Addr::LOCALHOST,
        command_port: 0,
        transport: Transport::Unicast,
        version: cfg.natnet_version,
        up_axis: cfg.up_axis,
        rate_hz: m.rate_hz,
        system_latency_s: m.latency_s,
        software_latency_s: m.latency_s.min(0.001),
        pos_noise_m: m.pos_sigma_m,
        rot_noise_rad: m.att_sigma_rad,
        packet_loss: m.drop_prob,
        clock_steps: cfg.faults.clock_steps(),
        duplicate_sends: u32::from(cfg.mocap_duplicates),
        seed: seed ^ 0x6d6f_7469_7665,
        bodies: bodies_cfg,
        ..MotiveConfig::default()
    };
    let slot: Arc<Mutex<Vec<SourcePose>>> = Arc::new(Mutex::new(Vec::new()));
    let src = Arc::clone(&slot);
    let server = MotiveServer::bind(mcfg, move |_t: f64, out: &mut Vec<SourcePose>| {
        out.extend(lock(&src).iter().cloned());
    })
    .map_err(io("bind the emulated Motive"))?;
    let command_addr = server
        .command_addr()
        .map_err(io("emulated Motive address"))?;
    let cmd_sock = server
        .command_socket()
        .map_err(io("emulated Motive command socket"))?;
    let server = Arc::new(Mutex::new(server));
    let stop = Arc::new(AtomicBool::new(false));
    let thread = {
        let (m, stop) = (Arc::clone(&server), Arc::clone(&stop));
        std::thread::Builder::new()
            .name("motive-commands".into())
            .spawn(move || serve_motive_commands(&cmd_sock, &m, &stop))
            .map_err(io("start the Motive command thread"))?
    };
    Ok(Motive {
        server,
        stop,
        thread,
        slot,
        bodies,
        command_addr,
    })
}

/// Where the companion connects: the autopilot's MAVLink address, a `[mocap]` section for
/// this Motive, the servo bus's pty.
fn endpoints(
    cfg: &WorldConfig,
    mocap_rate_hz: f64,
    fc: &Autopilot,
    servo: &EmulatedBus,
    natnet_command: SocketAddr,
) -> Endpoints {
    let mavlink_addr = match fc {
        Autopilot::Emulated(e) => e.local_addr(),
        Autopilot::Firmware(p) => p.companion_addr(),
    };
    let mocap = MocapConfig {
        server_addr: Ipv4Addr::LOCALHOST,
        local_addr: Ipv4Addr::LOCALHOST,
        transport: MocapTransport::Unicast,
        command_port: natnet_command.port(),
        up_axis: cfg.up_axis,
        vehicle_body: cfg.vehicle_body.clone(),
        target_body: cfg.object_body.clone(),
        expected_rate_hz: mocap_rate_hz,
        ..MocapConfig::default()
    };
    Endpoints {
        mavlink: format!("udpout:{mavlink_addr}"),
        mavlink_addr,
        natnet_command,
        mocap,
        servo_port: servo.path().to_path_buf(),
    }
}

/// Answer Motive commands as they arrive (the stepper sends the frames).
fn serve_motive_commands(
    sock: &std::net::UdpSocket,
    server: &Mutex<MotiveServer>,
    stop: &AtomicBool,
) {
    while !stop.load(Ordering::Relaxed) {
        let mut pfd = libc::pollfd {
            fd: sock.as_raw_fd(),
            events: libc::POLLIN,
            revents: 0,
        };
        // SAFETY: one valid pollfd for a socket this thread holds open.
        let ready = unsafe { libc::poll(&mut pfd, 1, 50) };
        if ready > 0 && lock(server).serve_commands(Duration::ZERO).is_err() {
            std::thread::sleep(Duration::from_millis(5));
        }
    }
}

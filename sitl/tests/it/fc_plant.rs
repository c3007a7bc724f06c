//! The emulated flight controller flying the coupled plant (issue 5's last item), over real
//! UDP on loopback with Osprey's own MAVLink `Link` as the companion, on the wall clock.
//!
//! Per personality: connect, stream level setpoints, engage OFFBOARD / GUIDED_NOGPS, arm;
//! hover thrust + 15 % → the plant lifts off and climbs; a world-frame nose-down pitch
//! (positive rotation about y_W, which the link sends as a negative MAVLink pitch) → the plant
//! accelerates towards +x_W; the stream stops → the autopilot's failsafe levels the plant,
//! descends it at the land speed and disarms on touchdown.
//!
//! The test plays Motive too: the vision pose it forwards is the plant's true pose (read
//! from the emulator), as the mocap would give.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::AutopilotProfile;
use osprey::frames::{EulerZxy, EulerZyx};
use osprey::io::mavlink::setpoint::{AttitudeSetpoint, VisionPose};
use osprey::io::mavlink::{Endpoint, FlightMode, Link, LinkEvent, LinkOptions};
use osprey_sitl::coupling::ServoJoints;
use osprey_sitl::fc::plant_vehicle::{PlantVehicle, PlantVehicleConfig};
use osprey_sitl::fc::{FcConfig, FlightController, Personality};
use osprey_sitl::plant::{ARM_DOWN_RAD, Contact, EnvironmentParams, Plant, VehicleParams};
use osprey_sitl::servo::protocol::{Instruction, inst};
use osprey_sitl::servo::{Bus, JointMount, Physics};

const T: Duration = Duration::from_secs(5);

/// The servo bus (no pty here: the driver side is not under test) with torque on, holding
/// the arm where it hangs.
fn servo_joints(plant: &Plant) -> ServoJoints {
    let mounts = [
        JointMount {
            servo_id: 1,
            zero_ticks: 2048,
            zero_angle_rad: ARM_DOWN_RAD,
            direction: 1.0,
        },
        JointMount {
            servo_id: 2,
            zero_ticks: 2048,
            zero_angle_rad: 0.0,
            direction: 1.0,
        },
    ];
    let eta = plant.state().eta_rad;
    let bus = Arc::new(Mutex::new(Bus::new(
        &mounts,
        &[eta[0], eta[1]],
        Physics::External,
    )));
    for id in [1, 2] {
        bus.lock().unwrap().handle(&Instruction {
            id,
            instruction: inst::WRITE,
            params: vec![64, 0, 1],
        });
    }
    ServoJoints::new(bus).unwrap()
}

#[derive(Debug, Clone, Copy)]
struct Truth {
    pos_w_m: Vector3<f64>,
    vel_w_m_s: Vector3<f64>,
    att: UnitQuaternion<f64>,
    contact: Contact,
    eta_rad: [f64; 2],
}

fn truth(fc: &FlightController) -> Truth {
    fc.with_vehicle_as(|v: &mut PlantVehicle| {
        let s = v.plant().state();
        Truth {
            pos_w_m: s.pos_w_m,
            vel_w_m_s: s.vel_w_m_s,
            att: s.att_bw,
            contact: v.plant().contact(),
            eta_rad: [s.eta_rad[0], s.eta_rad[1]],
        }
    })
    .expect("the emulator flies a PlantVehicle")
}

fn send(link: &Link, fc: &FlightController, sp: &AttitudeSetpoint) {
    link.send_attitude_target(sp).unwrap();
    let t = truth(fc);
    link.send_vision(&VisionPose {
        capture: osprey::time::Clock::now(link.options().clock.as_ref()),
        pos_w_m: t.pos_w_m,
        q_w_flu: t.att,
        pos_var_m2: 1e-6,
        att_var_rad2: 1e-5,
        reset_counter: 0,
        quality_pct: 100,
    })
    .unwrap();
}

/// Stream `sp` at 50 Hz for `secs` (wall), or until `stop` says so.
fn stream_for(
    link: &Link,
    fc: &FlightController,
    secs: f64,
    sp: impl Fn() -> AttitudeSetpoint,
    stop: impl Fn() -> bool,
) {
    let end = Instant::now() + Duration::from_secs_f64(secs);
    while Instant::now() < end && !stop() {
        send(link, fc, &sp());
        std::thread::sleep(Duration::from_millis(20));
    }
}

/// The emulated autopilot runs on the wall clock here (its offboard entry counts setpoints
/// in the last second, its loss timeouts are wall time): judged on an attempt the host ran
/// through.
fn fly_and_failsafe(p: Personality, profile: AutopilotProfile) {
    osprey_sitl::host::unless_host_paused(&format!("fly_and_failsafe {p:?}"), 3, || {
        fly_and_failsafe_once(p, profile)
    });
}

fn fly_and_failsafe_once(p: Personality, profile: AutopilotProfile) {
    let plant = Plant::new(VehicleParams::default(), EnvironmentParams::default()).unwrap();
    let ground_z = plant.state().pos_w_m.z;
    let eta0 = plant.state().eta_rad;
    let joints = servo_joints(&plant);
    let vcfg = PlantVehicleConfig::for_plant(&plant);
    let vehicle = PlantVehicle::new(plant, vcfg, Some(joints)).unwrap();
    let hover = vehicle.hover_thrust_norm();
    assert!(hover > 0.2 && hover < 0.8, "hover thrust {hover}");

    let cfg = FcConfig::new(p, "127.0.0.1:0".parse().unwrap());
    let cfg = match p {
        Personality::Px4 => cfg,
        Personality::Ardupilot => cfg
            .with_param("GUID_OPTIONS", 8.0)
            .with_param("GUID_TIMEOUT", 1.0),
    };
    let fc = FlightController::spawn(cfg, Box::new(vehicle)).unwrap();
    let link = Link::open(LinkOptions::new(
        Endpoint::UdpOut {
            peer: fc.local_addr(),
        },
        profile,
    ))
    .unwrap();
    link.wait_for_autopilot(T).unwrap();
    link.request_streams().unwrap();

    // Given a level setpoint stream at zero thrust, the companion engages and arms.
    let level = AttitudeSetpoint {
        q_w_flu: UnitQuaternion::identity(),
        thrust_norm: 0.0,
    };
    std::thread::scope(|s| {
        s.spawn(|| stream_for(&link, &fc, 20.0, || level, || link.status().armed));
        std::thread::sleep(Duration::from_millis(300));
        link.engage().unwrap();
        link.arm().unwrap();
    });
    assert!(fc.armed());
    assert_eq!(
        truth(&fc).contact,
        Contact::Grounded,
        "zero thrust: still down"
    );

    // When the thrust is hover + 15 %, then the plant lifts off and climbs, level.
    let climb = AttitudeSetpoint {
        q_w_flu: UnitQuaternion::identity(),
        thrust_norm: hover * 1.15,
    };
    stream_for(&link, &fc, 1.5, || climb, || false);
    let t_climb = truth(&fc);
    assert_eq!(t_climb.contact, Contact::Airborne);
    assert!(
        t_climb.pos_w_m.z > ground_z + 0.2 && t_climb.vel_w_m_s.z > 0.3,
        "after 1.5 s of climb thrust: z = {:.3} m, vz = {:.3} m/s",
        t_climb.pos_w_m.z,
        t_climb.vel_w_m_s.z
    );
    assert!(osprey::frames::tilt_rad(&t_climb.att) < 0.05);
    // A disarm while it flies is refused, as both firmwares refuse one (measured in their
    // SITLs: PX4 "Disarming denied: not landed", TEMPORARILY_REJECTED; ArduPilot FAILED):
    // the vehicle flies on, armed.
    let refused = link.disarm().unwrap_err().to_string();
    let want = match p {
        Personality::Px4 => "TEMPORARILY_REJECTED",
        Personality::Ardupilot => "MAV_RESULT_FAILED",
    };
    assert!(refused.contains(want), "{refused}");
    assert!(fc.armed());
    if p == Personality::Px4 {
        assert!(
            fc.statustexts_sent()
                .iter()
                .any(|t| t.contains("Disarming denied: not landed"))
        );
    }
    // The servos held the arm where it hung.
    assert!(
        (t_climb.eta_rad[0] - eta0[0]).abs() < 0.05,
        "{:?}",
        t_climb.eta_rad
    );

    // When the setpoint pitches the nose down by 0.15 rad in the world frame (the link sends
    // it as MAVLink pitch −0.15), with the thrust raised to hold the height, then the plant
    // pitches nose down and accelerates towards +x_W.
    let pitch = 0.15f64;
    let nose_down = AttitudeSetpoint {
        q_w_flu: EulerZxy::new(0.0, pitch, 0.0).to_quaternion(),
        thrust_norm: hover / pitch.cos(),
    };
    let x0 = truth(&fc).pos_w_m.x;
    let vx0 = truth(&fc).vel_w_m_s.x;
    stream_for(&link, &fc, 1.0, || nose_down, || false);
    let t_pitch = truth(&fc);
    // Body x (the nose) points below the horizon.
    let nose_w = t_pitch.att * Vector3::x();
    assert!(nose_w.z < -0.1, "nose {nose_w:?}");
    assert!(
        t_pitch.vel_w_m_s.x > vx0 + 0.5 && t_pitch.pos_w_m.x > x0 + 0.2,
        "vx {:.3} → {:.3} m/s, x {:.3} → {:.3} m",
        vx0,
        t_pitch.vel_w_m_s.x,
        x0,
        t_pitch.pos_w_m.x
    );
    assert_eq!(t_pitch.contact, Contact::Airborne);
    // What the autopilot reports back is the plant: ATTITUDE_QUATERNION (50 Hz) is its
    // attitude in NED/FRD, nose down = negative MAVLink pitch; LOCAL_POSITION_NED is the
    // vision input (the plant's position, sent by this test) in NED.
    let tel = link.telemetry();
    let att = tel.attitude.expect("ATTITUDE_QUATERNION streamed");
    let reported = osprey::frames::world_flu_quat_from_ned_frd(&att.q_ned_frd);
    assert!(
        reported.angle_to(&t_pitch.att) < 0.03,
        "reported {:?} vs plant {:?}",
        reported.euler_angles(),
        t_pitch.att.euler_angles()
    );
    let pitch_mav = EulerZyx::from_ned_frd(&att.q_ned_frd).pitch_rad;
    assert!(pitch_mav < -0.1, "MAVLink pitch {pitch_mav}");
    let lp = tel.local_position.expect("LOCAL_POSITION_NED streamed");
    let ned = osprey::frames::ned_from_world(t_pitch.pos_w_m);
    // The vision pose and the report are each a few tens of ms old (more on a loaded
    // machine: wall-clock streams); allow what the plant moves in 150 ms. A frame or sign
    // error would be metres off (z alone is −3.4 m).
    let allowed = 0.05 + 0.15 * t_pitch.vel_w_m_s.norm();
    assert!(
        (lp.pos_ned_m - ned).amax() < allowed,
        "{:?} vs {ned:?}",
        lp.pos_ned_m
    );

    // When the stream stops, then PX4 falls back to Position (COM_OBL_RC_ACT's default;
    // without a remote its failsafe setpoint descends at the land speed and holds zero
    // horizontal velocity); ArduPilot, after GUID_TIMEOUT, levels and holds its altitude in
    // GUIDED_NOGPS (no announcement, no mode change) until a LAND (here: the companion's).
    let stopped = Instant::now();
    let cursor = link.event_cursor();
    match p {
        Personality::Px4 => {
            link.wait_event(
                cursor,
                Duration::from_secs(10),
                |e| matches!(e, LinkEvent::ModeChanged { to, .. } if to.name() == "POSCTL"),
            )
            .expect("the companion sees the failsafe's mode change");
        }
        Personality::Ardupilot => {
            let deadline = Instant::now() + Duration::from_secs(10);
            while fc.failsafes().is_empty() {
                assert!(Instant::now() < deadline, "no GUID_TIMEOUT");
                std::thread::sleep(Duration::from_millis(20));
            }
            assert!(fc.failsafes()[0].reason.contains("GUID_TIMEOUT"));
            // The climb the last setpoint left it in is arrested (climb rate 0 at ≤ 2.5 m/s
            // of correction), then it holds: level, at one height, still in GUIDED_NOGPS.
            std::thread::sleep(Duration::from_secs(2));
            let z0 = truth(&fc).pos_w_m.z;
            std::thread::sleep(Duration::from_secs(1));
            let t = truth(&fc);
            assert!(osprey::frames::tilt_rad(&t.att) < 0.05, "{:?}", t.att);
            assert!(
                (t.pos_w_m.z - z0).abs() < 0.2 && t.vel_w_m_s.z.abs() < 0.2,
                "z {z0:.3} → {:.3} m, vz {:.3} m/s",
                t.pos_w_m.z,
                t.vel_w_m_s.z
            );
            assert_eq!(fc.custom_mode(), 20, "still GUIDED_NOGPS");
            assert!(fc.armed());
            link.set_mode(FlightMode::Land).unwrap();
        }
    }
    let mut max_descent = 0.0f64;
    let mut levelled = false;
    let deadline = Instant::now() + Duration::from_secs(60);
    while fc.armed() {
        assert!(
            Instant::now() < deadline,
            "never disarmed: {:?}",
            truth(&fc)
        );
        let t = truth(&fc);
        if t.contact == Contact::Airborne {
            max_descent = max_descent.max(-t.vel_w_m_s.z);
        }
        levelled |= osprey::frames::tilt_rad(&t.att) < 0.02;
        std::thread::sleep(Duration::from_millis(20));
    }
    let down = truth(&fc);
    assert_eq!(down.contact, Contact::Grounded);
    assert!(
        (down.pos_w_m.z - ground_z).abs() < 1e-6,
        "z = {}",
        down.pos_w_m.z
    );
    assert!(levelled, "the failsafe levelled the plant");
    // A safe descent: near the 0.5 m/s land speed, never a fall.
    assert!(max_descent < 0.9, "descent rate up to {max_descent} m/s");
    let fs = fc.failsafes();
    assert_eq!(fs.len(), 1, "{fs:?}");
    assert!(
        fc.statustexts_sent()
            .iter()
            .any(|t| t.contains("Landing detected"))
    );
    link.wait_event(cursor, T, |e| {
        matches!(e, LinkEvent::ArmedChanged { armed: false })
    })
    .expect("the companion sees the disarm");
    // Disarmed = motors off (from the autopilot's next step on).
    let motors = || {
        fc.with_vehicle_as(|v: &mut PlantVehicle| v.motor_cmd_rad_s())
            .unwrap()
    };
    let deadline = Instant::now() + T;
    while motors() != [0.0; 4] {
        assert!(
            Instant::now() < deadline,
            "motors {:?} after disarm",
            motors()
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    eprintln!(
        "{p:?}: failsafe landing took {:.1} s wall, peak descent {max_descent:.2} m/s",
        stopped.elapsed().as_secs_f64()
    );
}

#[test]
fn px4_offboard_flies_the_plant_and_offboard_loss_descends_it_in_position() {
    fly_and_failsafe(Personality::Px4, AutopilotProfile::Px4);
}

#[test]
fn ardupilot_guided_nogps_flies_the_plant_guid_timeout_holds_it_and_land_lands_it() {
    fly_and_failsafe(Personality::Ardupilot, AutopilotProfile::Ardupilot);
}

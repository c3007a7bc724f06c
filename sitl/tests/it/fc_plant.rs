//! The emulated flight controller flying the coupled plant, over real UDP on loopback with
//! Osprey's own MAVLink `Link` as the companion, on the emulator's simulated clock: the test
//! advances it 20 ms at a time once the emulator has received that step's setpoint, so every
//! run is the same run however loaded the host is (no wall-clock sleep, no retry).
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
use osprey::io::mavlink::{Endpoint, FlightMode, Link, LinkEvent, LinkOptions, Telemetry};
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

/// The emulator on its simulated clock, stepped by the test at 50 Hz of that clock.
/// The link's telemetry once it has caught up with the emulator: each report at most
/// `max_age_ms` behind the emulator's clock (50 ms: the 30 Hz LOCAL_POSITION_NED period and a
/// sub-step). The emulator sent them as its clock moved; the link's thread reads them off the
/// socket in wall time, and on a loaded machine a report read at once was found 0.17 m behind
/// the plant it described.
fn caught_up_telemetry(link: &Link, fc: &FlightController, max_age_ms: u32) -> Telemetry {
    let now_ms = (fc.time_s() * 1e3) as u32;
    let deadline = Instant::now() + Duration::from_secs(10);
    loop {
        let tel = link.telemetry();
        let fresh = |ms: Option<u32>| ms.is_some_and(|ms| ms + max_age_ms >= now_ms);
        if fresh(tel.attitude.map(|a| a.time_boot_ms))
            && fresh(tel.local_position.map(|p| p.time_boot_ms))
        {
            return tel;
        }
        assert!(
            Instant::now() < deadline,
            "telemetry never caught up with the emulator's {now_ms} ms: {tel:?}"
        );
        std::thread::sleep(Duration::from_millis(1));
    }
}

struct Sim<'a> {
    link: &'a Link,
    fc: &'a FlightController,
    t_s: f64,
}

/// The control step, s, and the emulator's sub-step (the plant at 400 Hz).
const STEP_S: f64 = 0.02;
const SUBSTEP_S: f64 = 0.0025;

impl Sim<'_> {
    /// One step with `sp` streamed: the vision pose (the plant's truth, as the mocap would
    /// give) and the setpoint go out, the emulator has received them, then its clock moves.
    fn step(&mut self, sp: &AttitudeSetpoint) {
        let t = truth(self.fc);
        self.link
            .send_vision(&VisionPose {
                capture: osprey::time::Stamp::from_secs_f64(self.t_s),
                pos_w_m: t.pos_w_m,
                q_w_flu: t.att,
                pos_var_m2: 1e-6,
                att_var_rad2: 1e-5,
                reset_counter: 0,
                quality_pct: 100,
            })
            .unwrap();
        // One socket, in order: the setpoint received means the vision pose was too.
        let n = self.fc.setpoints_received();
        self.link.send_attitude_target(sp).unwrap();
        assert!(self.fc.wait_for_setpoint(n, T), "setpoint not received");
        self.idle();
    }

    /// One step without a setpoint (the stream has stopped).
    fn idle(&mut self) {
        self.t_s += STEP_S;
        self.fc.advance_to(self.t_s, SUBSTEP_S).unwrap();
    }

    /// Stream `sp` for `secs` of the emulator's time.
    fn stream_for(&mut self, secs: f64, sp: &AttitudeSetpoint) {
        for _ in 0..(secs / STEP_S).round() as usize {
            self.step(sp);
        }
    }

    /// Idle until `done`, for at most `secs` of the emulator's time.
    fn idle_until(&mut self, secs: f64, what: &str, mut done: impl FnMut(&Self) -> bool) {
        let end = self.t_s + secs;
        while !done(self) {
            assert!(self.t_s < end, "{what}: not within {secs} s");
            self.idle();
        }
    }
}

fn fly_and_failsafe(p: Personality, profile: AutopilotProfile) {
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
    let fc = FlightController::spawn_simulated(cfg, Box::new(vehicle)).unwrap();
    let link = Link::open(LinkOptions::new(
        Endpoint::UdpOut {
            peer: fc.local_addr(),
        },
        profile,
    ))
    .unwrap();
    // (The emulator greets a new peer with a heartbeat: its clock need not move for it.)
    link.wait_for_autopilot(T).unwrap();
    link.request_streams().unwrap();
    let mut sim = Sim {
        link: &link,
        fc: &fc,
        t_s: 0.0,
    };

    // Given a level setpoint stream at zero thrust, the companion engages and arms (PX4
    // enters OFFBOARD only with a stream already running).
    let level = AttitudeSetpoint {
        q_w_flu: UnitQuaternion::identity(),
        thrust_norm: 0.0,
    };
    sim.stream_for(0.5, &level);
    link.engage().unwrap();
    link.arm().unwrap();
    sim.stream_for(0.1, &level);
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
    sim.stream_for(1.5, &climb);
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
    sim.stream_for(1.0, &nose_down);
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
    let tel = caught_up_telemetry(&link, &fc, 50);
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
    // The vision pose and the report are each a step or two old; allow what the plant moves
    // in 60 ms. A frame or sign error would be metres off (z alone is −3.4 m).
    let allowed = 0.02 + 0.06 * t_pitch.vel_w_m_s.norm();
    assert!(
        (lp.pos_ned_m - ned).amax() < allowed,
        "{:?} vs {ned:?}",
        lp.pos_ned_m
    );

    // When the stream stops, then PX4 falls back to Position (COM_OBL_RC_ACT's default;
    // without a remote its failsafe setpoint descends at the land speed and holds zero
    // horizontal velocity); ArduPilot, after GUID_TIMEOUT, levels and holds its altitude in
    // GUIDED_NOGPS (no announcement, no mode change) until a LAND (here: the companion's).
    let stopped_s = sim.t_s;
    let cursor = link.event_cursor();
    match p {
        Personality::Px4 => {
            sim.idle_until(10.0, "PX4's offboard-loss failsafe", |s| {
                !s.fc.failsafes().is_empty()
            });
            link.wait_event(
                cursor,
                T,
                |e| matches!(e, LinkEvent::ModeChanged { to, .. } if to.name() == "POSCTL"),
            )
            .expect("the companion sees the failsafe's mode change");
        }
        Personality::Ardupilot => {
            sim.idle_until(10.0, "GUID_TIMEOUT", |s| !s.fc.failsafes().is_empty());
            assert!(fc.failsafes()[0].reason.contains("GUID_TIMEOUT"));
            // The climb the last setpoint left it in is arrested (climb rate 0 at ≤ 2.5 m/s
            // of correction), then it holds: level, at one height, still in GUIDED_NOGPS.
            let from = sim.t_s;
            sim.idle_until(2.1, "", |s| s.t_s >= from + 2.0 - 1e-9);
            let z0 = truth(&fc).pos_w_m.z;
            sim.idle_until(3.1, "", |s| s.t_s >= from + 3.0 - 1e-9);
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
    sim.idle_until(60.0, "the failsafe's landing and disarm", |s| {
        let t = truth(s.fc);
        if t.contact == Contact::Airborne {
            max_descent = max_descent.max(-t.vel_w_m_s.z);
        }
        levelled |= osprey::frames::tilt_rad(&t.att) < 0.02;
        !s.fc.armed()
    });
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
    let motors = || {
        fc.with_vehicle_as(|v: &mut PlantVehicle| v.motor_cmd_rad_s())
            .unwrap()
    };
    // Disarmed = motors off, from the autopilot's next step on.
    sim.idle();
    assert_eq!(motors(), [0.0; 4], "motors after disarm");
    eprintln!(
        "{p:?}: failsafe landing took {:.1} s of the emulator's time, peak descent \
         {max_descent:.2} m/s",
        sim.t_s - stopped_s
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

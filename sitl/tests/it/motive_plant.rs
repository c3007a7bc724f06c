//! The plant as the emulated Motive's pose source: plant pose (world, z up) → `PlantSource`
//! → NatNet datagrams in Y-up or Z-up → the real `NatNetClient` over loopback multicast →
//! `world_pose` — equal to the plant's pose, position and orientation, to float precision.
//!
//! The plant tumbles in free space (every axis turning, the arm swinging) while a real-time
//! loop steps it; every step is recorded. Each received pose must equal one recorded step —
//! the motion moves the body by ≥ 0.3 mm and 1 mrad per 1 ms step, far above the f32 precision
//! of the wire, so "equal to one step" pins the step down — and the vehicle and the object in
//! one frame must come from the same step.

use std::net::Ipv4Addr;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Rotation3, UnitQuaternion, Vector2, Vector3};
use osprey::config::{MocapConfig, MocapTransport, UpAxis};
use osprey::io::natnet::{ClientOptions, NatNetClient, world_pose};
use osprey::time::MonotonicClock;
use osprey_sitl::coupling::{RealTimeConfig, RealTimePlant};
use osprey_sitl::motive::{
    Body, MotiveConfig, MotiveServer, ObjectBody, PlantBodies, PlantSource, Transport,
};
use osprey_sitl::plant::{ARM_DOWN_RAD, EnvironmentParams, Plant, PlantState, VehicleParams};

#[derive(Debug, Clone, Copy)]
struct Truth {
    vehicle: (Vector3<f64>, UnitQuaternion<f64>),
    object: (Vector3<f64>, UnitQuaternion<f64>),
}

fn tumbling_plant() -> Plant {
    let mut s = PlantState::at_rest(Vector3::new(0.4, -0.3, 1.2));
    s.att_bw = UnitQuaternion::from_euler_angles(0.2, -0.3, 0.9);
    s.vel_w_m_s = Vector3::new(0.3, -0.2, 0.15);
    s.rate_b_rad_s = Vector3::new(0.9, -0.7, 1.3);
    s.eta_rad = Vector2::new(ARM_DOWN_RAD + 0.3, 0.4);
    s.eta_rate_rad_s = Vector2::new(1.2, -0.8);
    Plant::with_state(VehicleParams::default(), EnvironmentParams::free_space(), s).unwrap()
}

/// The object carried at the end effector, oriented as link 2 — computed here from the
/// plant's end effector and η, apart from `PlantBodies`.
fn truth(p: &Plant) -> Truth {
    let s = p.state();
    let a = s.eta_rad[0] + s.eta_rad[1];
    // Link 2 frame in the body: z along the link, u(a) = (cos a, 0, sin a); y = body y.
    let z = Vector3::new(a.cos(), 0.0, a.sin());
    let y = Vector3::y();
    let link = Rotation3::from_basis_unchecked(&[y.cross(&z), y, z]);
    Truth {
        vehicle: (s.pos_w_m, s.att_bw),
        object: (
            p.end_effector_w(),
            s.att_bw * UnitQuaternion::from_rotation_matrix(&link),
        ),
    }
}

fn run(up: UpAxis, port: u16, group: u8) {
    let record: Arc<Mutex<Vec<Truth>>> = Arc::new(Mutex::new(Vec::new()));
    let rec = Arc::clone(&record);
    let plant = RealTimePlant::spawn(
        Arc::new(Mutex::new(tumbling_plant())),
        None,
        |_| [0.0; 4],
        move |p: &Plant| rec.lock().unwrap().push(truth(p)),
        RealTimeConfig::default(),
    )
    .unwrap();
    {
        // The starting state too: a frame may be built before the first step.
        let p = plant.plant();
        let t = truth(&p.lock().unwrap());
        record.lock().unwrap().insert(0, t);
    }
    let group = Ipv4Addr::new(239, 255, 42, group);
    let scfg = MotiveConfig {
        command_port: port,
        data_port: port + 1,
        transport: Transport::Multicast {
            group,
            interface: Ipv4Addr::LOCALHOST,
        },
        up_axis: up,
        bodies: vec![
            Body {
                name: "osprey".into(),
                id: 1,
            },
            Body {
                name: "object".into(),
                id: 7,
            },
        ],
        ..MotiveConfig::default()
    };
    let source = PlantSource::new(
        plant.plant(),
        PlantBodies::vehicle("osprey").with_object("object", ObjectBody::EndEffector),
    );
    let server = MotiveServer::bind(scfg.clone(), source).unwrap().spawn();
    let ccfg = MocapConfig {
        server_addr: Ipv4Addr::LOCALHOST,
        local_addr: Ipv4Addr::LOCALHOST,
        command_port: port,
        data_port: port + 1,
        up_axis: up,
        transport: MocapTransport::Multicast,
        multicast_group: group,
        target_body: Some("object".into()),
        ..MocapConfig::default()
    };
    let mut client = NatNetClient::connect(
        &ccfg,
        ClientOptions::default(),
        Arc::new(MonotonicClock::new()),
    )
    .unwrap();
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut frames = Vec::new();
    while frames.len() < 60 && Instant::now() < deadline {
        if let Some(r) = client.recv_frame(Duration::from_millis(200)).unwrap() {
            frames.push(r);
        }
    }
    server.stop().unwrap();
    plant.stop().unwrap();
    assert_eq!(frames.len(), 60, "{:?}", client.counters());
    let record = record.lock().unwrap().clone();

    let mut last_step = 0;
    for r in &frames {
        let sample = client.sample(r);
        let v = sample.vehicle.unwrap();
        let o = sample.target.unwrap().unwrap();
        assert!(v.tracking_valid && o.tracking_valid);
        let dist = |t: &Truth| (t.vehicle.0 - v.pos_w_m).norm() + t.vehicle.1.angle_to(&v.q_w_flu);
        let (step, best) = record
            .iter()
            .enumerate()
            .min_by(|a, b| dist(a.1).total_cmp(&dist(b.1)))
            .unwrap();
        let pos_err = (best.vehicle.0 - v.pos_w_m).norm();
        let ang_err = best.vehicle.1.angle_to(&v.q_w_flu);
        assert!(
            pos_err < 1e-5 && ang_err < 1e-5,
            "{up:?}: vehicle off the plant by {pos_err:e} m, {ang_err:e} rad"
        );
        let (opos, oq) = best.object;
        assert!(
            (opos - o.pos_w_m).norm() < 1e-5 && oq.angle_to(&o.q_w_flu) < 1e-5,
            "{up:?}: object off the plant's end effector at the same step"
        );
        assert!(step >= last_step, "frames go forward in plant time");
        last_step = step;
        // The raw pose can only equal the plant's after the frame conversion: with the wrong
        // up axis it is far off (so the check above can fail).
        let other = if up == UpAxis::Y {
            UpAxis::Z
        } else {
            UpAxis::Y
        };
        let raw = r.frame.rigid_bodies.iter().find(|b| b.id == 1).unwrap();
        let wrong = world_pose(raw, other).unwrap();
        assert!((wrong.pos_w_m - best.vehicle.0).norm() > 0.1);
    }
    // The motion is resolved: the 60 frames matched many different steps (120 Hz vs 1 kHz).
    assert!(last_step > 300, "matched up to step {last_step} only");
}

#[test]
fn y_up_stream_of_the_plant_decodes_to_the_plants_world_pose() {
    run(UpAxis::Y, 28110, 121);
}

#[test]
fn z_up_stream_of_the_plant_decodes_to_the_plants_world_pose() {
    run(UpAxis::Z, 28120, 122);
}

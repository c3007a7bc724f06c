//! The lockstep world with a hand-written companion made of Osprey's own drivers: the NatNet
//! client (unicast, from `SimWorld::endpoints`), the MAVLink `Link` (PX4 profile) and the
//! Dynamixel `Arm` driver on the world's pty. A simple hover law (PD on the frame's
//! position, thrust vector → attitude + normalised thrust) takes off and hovers at 1 m
//! while the arm swings out; two runs with the same seed give the same trajectory.
//!
//! The companion keeps to the lockstep rule of `osprey_sitl::world` (module docs,
//! "Determinism"): for each frame it does its commands (engage and arm, on one frame) and
//! its servo exchange (goal write, then a state read, which cannot complete before the goal
//! write was handled) *before* it sends that frame's SET_ATTITUDE_TARGET.

use std::time::{Duration, Instant};

use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::{ArmConfig, AutopilotProfile};
use osprey::io::dynamixel::arm::Arm;
use osprey::io::mavlink::setpoint::{AttitudeSetpoint, VisionPose};
use osprey::io::mavlink::{Endpoint, Link, LinkOptions};
use osprey::io::natnet::{ClientOptions, NatNetClient};
use osprey::time::MonotonicClock;
use osprey_sitl::fast::Scenario;
use osprey_sitl::fc::Personality;
use osprey_sitl::plant::{Contact, PlantState};
use osprey_sitl::world::{Answer, Pacing, SimWorld, WorldConfig};
use std::sync::Arc;

const SCENARIO: &str = r#"
name = "world-hover"
duration_s = 6.0
seed = 7
[takeoff]
height_m = 1.0
duration_s = 3.0
[figure]
kind = "hover"
[arm]
knots = [[0.0, 4.71, 0.0]]
[wind]
mean_w_m_s = [0.5, 0.0, 0.0]
gust_sigma_m_s = [0.2, 0.2, 0.0]
seed = 3
"#;

/// Frames: 6 s at 120 Hz.
const FRAMES: u64 = 720;
/// Engage OFFBOARD and arm on this frame (0.5 s), climb from 1 s to 4 s.
const ENGAGE_FRAME: i32 = 60;
const CLIMB_START_S: f64 = 1.0;
const CLIMB_S: f64 = 3.0;
const HOVER_Z_M: f64 = 1.0;
/// η1 goal after 2 s: the arm swings 0.3 rad forward.
const ARM_OUT_RAD: f64 = 4.71 + 0.3;

struct Run {
    states: Vec<PlantState>,
    last_contact: Contact,
    wall_s: f64,
    timeouts: u64,
    answered: u64,
}

fn smoothstep(u: f64) -> f64 {
    let u = u.clamp(0.0, 1.0);
    u * u * (3.0 - 2.0 * u)
}

/// What the companion saw of one frame.
#[derive(Debug, Clone, Copy)]
struct Seen {
    frame: i32,
    pos_w_m: Vector3<f64>,
    latency_s: Option<f64>,
}

/// The companion: frame in, vision + servo exchange + setpoint out.
fn companion(
    mut natnet: NatNetClient,
    link: Link,
    mut arm: Arm,
    hover_norm: f64,
    ground_z: f64,
    last_frame: i32,
    silent: std::ops::Range<i32>,
) -> Vec<Seen> {
    let g = 9.80665;
    let mut prev: Option<(f64, Vector3<f64>)> = None;
    let mut vel = Vector3::zeros();
    let mut seen = Vec::new();
    loop {
        let Some(r) = natnet.recv_frame(Duration::from_secs(10)).unwrap() else {
            return seen;
        };
        let t = r.frame.suffix.timestamp_s;
        let sample = natnet.sample(&r);
        let pose = sample.vehicle.unwrap();
        let p = pose.pos_w_m;
        if let Some((t0, p0)) = prev {
            let dt = t - t0;
            if dt > 0.0 {
                // A light low-pass on the finite difference (0.5 mm mocap noise).
                vel += 0.3 * ((p - p0) / dt - vel);
            }
        }
        prev = Some((t, p));

        // A silent link: the frame is read, nothing goes out (no vision, no setpoint).
        if silent.contains(&r.frame.frame_number) {
            continue;
        }
        if r.frame.frame_number == ENGAGE_FRAME {
            link.engage().unwrap();
            link.arm().unwrap();
        }
        let goal = if t > 2.0 { ARM_OUT_RAD } else { 4.71 };
        arm.write_goals([goal, 0.0]).unwrap();
        arm.read_state().unwrap();

        let sp = if t < CLIMB_START_S {
            AttitudeSetpoint {
                q_w_flu: UnitQuaternion::identity(),
                thrust_norm: 0.0,
            }
        } else {
            let u = (t - CLIMB_START_S) / CLIMB_S;
            let z_ref = ground_z + (HOVER_Z_M - ground_z) * smoothstep(u);
            let p_ref = Vector3::new(0.0, 0.0, z_ref);
            let (kp, kd) = (Vector3::new(3.0, 3.0, 6.0), Vector3::new(3.0, 3.0, 4.5));
            let a = (p_ref - p).component_mul(&kp) - vel.component_mul(&kd);
            let f = a + Vector3::new(0.0, 0.0, g);
            let mut b3 = f.normalize();
            // Tilt limit 0.35 rad.
            let tilt = b3.z.clamp(-1.0, 1.0).acos();
            if tilt > 0.35 {
                let h = Vector3::new(b3.x, b3.y, 0.0).normalize();
                b3 = h * 0.35f64.sin() + Vector3::z() * 0.35f64.cos();
            }
            let q = UnitQuaternion::rotation_between(&Vector3::z(), &b3)
                .unwrap_or_else(UnitQuaternion::identity);
            AttitudeSetpoint {
                q_w_flu: q,
                thrust_norm: (hover_norm * f.dot(&b3) / g).clamp(0.0, 1.0),
            }
        };
        link.send_vision(&VisionPose {
            capture: osprey::time::Clock::now(link.options().clock.as_ref()),
            pos_w_m: p,
            q_w_flu: pose.q_w_flu,
            pos_var_m2: 1e-6,
            att_var_rad2: 1e-5,
            reset_counter: 0,
            quality_pct: 100,
        })
        .unwrap();
        link.send_attitude_target(&sp).unwrap();
        seen.push(Seen {
            frame: r.frame.frame_number,
            pos_w_m: p,
            latency_s: sample.system_latency_s,
        });
        if r.frame.frame_number >= last_frame {
            return seen;
        }
    }
}

/// A world for the scenario and a companion connected to it (not yet running).
fn world_and_companion(
    cfg: WorldConfig,
) -> (
    SimWorld,
    impl FnOnce(i32, std::ops::Range<i32>) -> Vec<Seen> + Send + 'static,
) {
    let params = cfg.scenario.vehicle_params().unwrap();
    let hover_norm = params.total_mass_kg() * 9.80665
        / (4.0 * params.rotors.k_f * params.rotors.speed_max_rad_s.powi(2));
    let profile = match cfg.personality {
        Personality::Px4 => AutopilotProfile::Px4,
        Personality::Ardupilot => AutopilotProfile::Ardupilot,
    };
    let world = SimWorld::spawn(cfg).unwrap();
    let ep = world.endpoints().clone();
    assert!(
        ep.mavlink.starts_with("udpout:127.0.0.1:"),
        "{}",
        ep.mavlink
    );
    let ground_z = world.truth().state.pos_w_m.z;

    // Connect the companion while the simulated clock stands still.
    let natnet = NatNetClient::connect(
        &ep.mocap,
        ClientOptions {
            reply_timeout: Duration::from_secs(5),
            ..ClientOptions::default()
        },
        Arc::new(MonotonicClock::new()),
    )
    .unwrap();
    let link = Link::open(LinkOptions::new(
        Endpoint::parse(&ep.mavlink).unwrap(),
        profile,
    ))
    .unwrap();
    link.wait_for_autopilot(Duration::from_secs(5)).unwrap();
    let arm_cfg = ArmConfig {
        port: ep.servo_port.display().to_string(),
        timeout_ms: 2000,
        ..ArmConfig::default()
    };
    let mut arm = Arm::open(&arm_cfg, None, None).unwrap();
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    assert_eq!(world.time_s(), 0.0, "connecting did not move the clock");
    let run = move |last_frame, silent| {
        companion(natnet, link, arm, hover_norm, ground_z, last_frame, silent)
    };
    (world, run)
}

fn run_once() -> Run {
    let scenario = Scenario::from_toml_str("world-hover", SCENARIO).unwrap();
    let (mut world, companion) = world_and_companion(WorldConfig::new(scenario));
    let wall = Instant::now();
    let comp = std::thread::spawn(move || companion(FRAMES as i32 - 1, 0..0));
    let mut states = Vec::with_capacity(FRAMES as usize);
    for _ in 0..FRAMES {
        world.step_mocap_period().unwrap();
        // Generous: the companion's engage + arm exchange happens inside one wait.
        if world.wait_for_answer(Duration::from_secs(10)) == Answer::TimedOut {
            break;
        }
        states.push(world.truth().state);
    }
    let answered = comp.join().unwrap().len() as u64;
    let wall_s = wall.elapsed().as_secs_f64();
    let truth = world.truth();
    assert!(truth.armed);
    assert!(world.failsafes().is_empty(), "{:?}", world.failsafes());
    assert_eq!(answered, FRAMES);
    Run {
        states,
        last_contact: truth.contact,
        wall_s,
        timeouts: world.stats().timeouts,
        answered: world.stats().answered,
    }
}

#[test]
fn lockstep_world_takes_off_hovers_and_is_deterministic() {
    let a = run_once();
    // Given the lockstep world and the hand-written companion, then every frame was answered
    // and the vehicle took off to 1 m and hovers there, the arm out.
    assert_eq!(a.timeouts, 0);
    assert_eq!(a.answered, FRAMES);
    assert_eq!(a.states.len(), FRAMES as usize);
    assert_eq!(a.last_contact, Contact::Airborne);
    let end = a.states.last().unwrap();
    assert!(
        (end.pos_w_m.z - HOVER_Z_M).abs() < 0.05,
        "z at the end {}",
        end.pos_w_m.z
    );
    // The 0.5 m/s wind pushes; the PD without integrator holds within a few centimetres.
    assert!(end.pos_w_m.xy().norm() < 0.15, "xy {:?}", end.pos_w_m.xy());
    assert!(end.vel_w_m_s.norm() < 0.1, "v {:?}", end.vel_w_m_s);
    assert!(
        (end.eta_rad[0] - ARM_OUT_RAD).abs() < 0.02,
        "η {:?}",
        end.eta_rad
    );

    // When flown again with the same seed, then the trajectory is the same to 1e-9.
    let b = run_once();
    assert_eq!(b.timeouts, 0);
    assert_eq!(b.states.len(), a.states.len());
    let mut worst = 0.0f64;
    for (x, y) in a.states.iter().zip(&b.states) {
        worst = worst
            .max((x.pos_w_m - y.pos_w_m).amax())
            .max((x.vel_w_m_s - y.vel_w_m_s).amax())
            .max((x.att_bw.coords - y.att_bw.coords).amax())
            .max((x.eta_rad - y.eta_rad).amax());
    }
    let identical = a
        .states
        .iter()
        .zip(&b.states)
        .filter(|(x, y)| x == y)
        .count();
    eprintln!(
        "lockstep: {FRAMES} frames ({:.1} s simulated) in {:.2} s and {:.2} s wall; largest difference between runs {worst:e}; {identical} of {FRAMES} states bit-identical",
        FRAMES as f64 / 120.0,
        a.wall_s,
        b.wall_s
    );
    assert!(worst <= 1e-9, "runs differ by {worst}");
}

/// Fly to 1 m, go silent, and check PX4's setpoint-loss failsafe (`timeout_s` of simulated
/// time after the last setpoint) lands and disarms the plant.
fn silent_companion_failsafe(personality: Personality, timeout_s: f64) {
    let scenario = Scenario::from_toml_str("world-hover", SCENARIO).unwrap();
    let mut cfg = WorldConfig::new(scenario);
    cfg.personality = personality;
    // This stub companion's link heartbeats on the wall clock, once in the 4 s of lockstep
    // flight, which ArduPilot's GCS failsafe (on, as `hw/ardupilot.parm` sets it) would take
    // for a lost companion at 5 s, before GUID_TIMEOUT: off here, tested in `fc_loopback`.
    if personality == Personality::Ardupilot {
        cfg.fc_params.push(("FS_GCS_ENABLE".into(), 0.0));
    }
    let (mut world, companion) = world_and_companion(cfg);
    // Given a companion that flies to 1 m and goes silent after frame 480 (4 s)...
    let last = 480;
    let comp = std::thread::spawn(move || companion(last, 0..0));
    for _ in 0..=last {
        world.step_mocap_period().unwrap();
        assert_eq!(
            world.wait_for_answer(Duration::from_secs(10)),
            Answer::Setpoint
        );
    }
    assert_eq!(comp.join().unwrap().len(), last as usize + 1);
    let up = world.truth();
    assert!(
        up.armed && up.state.pos_w_m.z > 0.8,
        "{:?}",
        up.state.pos_w_m
    );
    // ...when the world keeps stepping with a short bound, then every wait times out and is
    // counted, and COM_OF_LOSS_T / GUID_TIMEOUT (simulated time) after the last setpoint the
    // autopilot lands the plant and disarms.
    let mut frames = 0;
    let mut z_at_failsafe = None;
    while world.truth().armed {
        world.step_mocap_period().unwrap();
        assert_eq!(
            world.wait_for_answer(Duration::from_millis(2)),
            Answer::TimedOut
        );
        frames += 1;
        if z_at_failsafe.is_none() && !world.failsafes().is_empty() {
            z_at_failsafe = Some(world.truth().state.pos_w_m.z);
        }
        assert!(
            frames < 120 * 20,
            "not disarmed after 20 s: {:?}",
            world.truth()
        );
    }
    assert_eq!(world.stats().timeouts, frames);
    let fs = world.failsafes();
    assert_eq!(fs.len(), 1, "{fs:?}");
    let last_setpoint_s = (last as f64) / 120.0 + 0.008;
    assert!(
        (fs[0].t_s - last_setpoint_s - timeout_s).abs() < 0.02,
        "failsafe at {} s, last setpoint at {last_setpoint_s} s",
        fs[0].t_s
    );
    let down = world.truth();
    assert_eq!(down.contact, Contact::Grounded);
    // Down at the personality's land speed from where the failsafe found it, then its land
    // detector and disarm delay, as its firmware measured (PX4: 0.7 m/s, landed 1.4 s after
    // the touchdown, disarmed `COM_DISARM_LAND` 2 s later; ArduPilot: 0.5 m/s, disarmed
    // 2.35 s after it) — and up to 1 s to arrest what the last setpoint left it doing.
    let (speed, after_touchdown) = match personality {
        Personality::Px4 => (0.7, 1.4 + 2.0),
        Personality::Ardupilot => (0.5, 2.35),
    };
    let drop_m = z_at_failsafe.unwrap() - down.state.pos_w_m.z;
    let landing_s = down.t_s - fs[0].t_s;
    let nominal = drop_m / speed + after_touchdown;
    assert!(
        landing_s > nominal - 0.3 && landing_s < nominal + 1.0,
        "landing took {landing_s} s for {drop_m} m (nominal {nominal} s)"
    );
    // Disarmed = motors off from the next step on.
    world.step_mocap_period().unwrap();
    assert_eq!(world.truth().motor_cmd_rad_s, [0.0; 4]);
}

#[test]
fn px4_lockstep_companion_that_stops_answering_times_out_and_offboard_loss_lands() {
    // COM_OF_LOSS_T default 1 s.
    silent_companion_failsafe(Personality::Px4, 1.0);
}

/// ArduPilot after GUID_TIMEOUT (3 s; GUIDED_NOGPS with GUID_OPTIONS = 8, the world's
/// default): no announcement and no mode change; level at its heading, climb rate 0, in
/// GUIDED_NOGPS until a target comes (`ModeGuided::angle_control_run`). Real ArduPilot SITL
/// did that with the companion gone (and drifted 41 m in 126 s); only its GCS failsafe
/// lands it (`fc_loopback`, `firmware_failsafes`), off here: this stub companion heartbeats
/// on the wall clock, once in its 4 s of lockstep flight.
#[test]
fn ardupilot_lockstep_companion_that_stops_answering_then_guid_timeout_levels_and_holds() {
    let scenario = Scenario::from_toml_str("world-hover", SCENARIO).unwrap();
    let mut cfg = WorldConfig::new(scenario);
    cfg.personality = Personality::Ardupilot;
    cfg.fc_params.push(("FS_GCS_ENABLE".into(), 0.0));
    let (mut world, companion) = world_and_companion(cfg);
    let last = 480;
    let comp = std::thread::spawn(move || companion(last, 0..0));
    for _ in 0..=last {
        world.step_mocap_period().unwrap();
        assert_eq!(
            world.wait_for_answer(Duration::from_secs(10)),
            Answer::Setpoint
        );
    }
    assert_eq!(comp.join().unwrap().len(), last as usize + 1);
    let last_setpoint_s = (last as f64) / 120.0 + 0.008;
    let mut at_timeout = None;
    // 8 s of silence.
    for _ in 0..960 {
        world.step_mocap_period().unwrap();
        let _ = world.wait_for_answer(Duration::from_millis(2));
        if at_timeout.is_none() && !world.failsafes().is_empty() {
            at_timeout = Some(world.truth());
        }
    }
    let fs = world.failsafes();
    assert_eq!(fs.len(), 1, "{fs:?}");
    assert!(fs[0].reason.contains("GUID_TIMEOUT"), "{fs:?}");
    assert!(
        (fs[0].t_s - last_setpoint_s - 3.0).abs() < 0.02,
        "GUID_TIMEOUT at {} s, last setpoint at {last_setpoint_s} s",
        fs[0].t_s
    );
    let at = at_timeout.unwrap();
    let end = world.truth();
    eprintln!(
        "GUID_TIMEOUT: z {:.3} m at the timeout, {:.3} m 5 s later; tilt {:.4} rad",
        at.state.pos_w_m.z,
        end.state.pos_w_m.z,
        osprey::frames::tilt_rad(&end.state.att_bw)
    );
    assert!(end.armed, "still flying");
    assert_eq!(end.custom_mode, 20, "still GUIDED_NOGPS");
    assert_eq!(end.contact, Contact::Airborne);
    assert!(
        (end.state.pos_w_m.z - at.state.pos_w_m.z).abs() < 0.15,
        "height {:.3} → {:.3} m",
        at.state.pos_w_m.z,
        end.state.pos_w_m.z
    );
    assert!(
        end.state.vel_w_m_s.z.abs() < 0.1,
        "{:?}",
        end.state.vel_w_m_s
    );
    assert!(osprey::frames::tilt_rad(&end.state.att_bw) < 0.05);
}

#[test]
fn realtime_pacing_follows_the_wall_clock() {
    let scenario = Scenario::from_toml_str("world-hover", SCENARIO).unwrap();
    let mut cfg = WorldConfig::new(scenario);
    cfg.pacing = Pacing::Realtime;
    let mut world = SimWorld::spawn(cfg).unwrap();
    let wall = Instant::now();
    let mut last = None;
    for _ in 0..36 {
        last = Some(world.step_mocap_period().unwrap());
    }
    let elapsed = wall.elapsed().as_secs_f64();
    let f = last.unwrap();
    // Frame 35 is published at 35/120 + 8 ms latency = 0.2997 s of simulated time, which
    // realtime pacing does not publish before the same wall time (a loaded machine may be
    // later, never earlier).
    assert!((f.t_s - (35.0 / 120.0 + 0.008)).abs() < 1e-12);
    assert!(elapsed >= f.t_s - 1e-3, "{elapsed} s wall for {} s", f.t_s);
    assert_eq!(world.motive_stats().frames, 36);
}

/// A world that could not run for 400 ms (its thread descheduled, its host paused) drops that
/// time instead of racing through the overdue frames: simulated time goes on one period per
/// frame, the frames after it keep the wall-clock pace again (no burst: the autopilot would
/// fly 400 ms with no chance for the companion to answer), and the drop is counted.
#[test]
fn given_a_realtime_world_that_fell_behind_then_it_drops_the_time_and_paces_on() {
    let scenario = Scenario::from_toml_str("world-hover", SCENARIO).unwrap();
    let mut cfg = WorldConfig::new(scenario);
    cfg.pacing = Pacing::Realtime;
    let mut world = SimWorld::spawn(cfg).unwrap();
    for _ in 0..6 {
        world.step_mocap_period().unwrap();
    }
    assert_eq!(world.stats().fell_behind, 0);
    // The stall under test, not a wait for anything: the world is not stepped for 400 ms of
    // the wall clock its realtime pacing follows.
    std::thread::sleep(Duration::from_millis(400));
    let f = world.step_mocap_period().unwrap();
    assert!(f.late_s >= 0.39, "late {} s", f.late_s);
    assert!((f.t_s - (6.0 / 120.0 + 0.008)).abs() < 1e-12, "{}", f.t_s);
    let s = world.stats().clone();
    assert_eq!(s.fell_behind, 1);
    assert!(s.dropped_s >= 0.39 && s.dropped_s < 1.0, "{s:?}");
    // Twelve more frames: paced by the wall again, not published at once.
    let wall = Instant::now();
    for k in 7..19 {
        let f = world.step_mocap_period().unwrap();
        assert!((f.t_s - (k as f64 / 120.0 + 0.008)).abs() < 1e-12);
    }
    let took = wall.elapsed().as_secs_f64();
    assert!(took >= 11.0 / 120.0, "12 frames in {took:.3} s: a burst");
}

#[test]
fn scenario_payload_events_change_the_true_mass_at_their_times() {
    let text = format!(
        "{SCENARIO}\n[[payload]]\nt_s = 0.1\naction = \"pick\"\nmass_kg = 0.2\n\n[[payload]]\nt_s = 0.2\naction = \"drop\"\n"
    );
    let scenario = Scenario::from_toml_str("world-payload", &text).unwrap();
    let mut world = SimWorld::spawn(WorldConfig::new(scenario)).unwrap();
    let base = world.truth().total_mass_kg;
    let mut seen = Vec::new();
    for _ in 0..36 {
        let f = world.step_mocap_period().unwrap();
        let t = world.truth();
        seen.push((f.t_s, t.total_mass_kg, t.payload_held));
    }
    for (t, m, held) in seen {
        let inside = (0.1..0.2).contains(&t);
        assert_eq!(held, inside, "at {t} s");
        let want = if inside { base + 0.2 } else { base };
        assert!((m - want).abs() < 1e-12, "mass {m} at {t} s");
    }
}

#[test]
fn a_frame_is_the_plant_at_its_exposure_published_one_latency_later() {
    // Given a mocap latency of exactly one period and no noise, frame k's exposure (k/120 s)
    // is the publication instant of frame k − 1: the pose the companion decodes from frame k
    // must be the plant's state the world reported after publishing frame k − 1 (to f32),
    // and the frame's stamps must carry the latency.
    let period = 1.0 / 120.0;
    let text = SCENARIO.replace(
        "[wind]",
        &format!(
            "[mocap]\nlatency_s = {period:?}\npos_sigma_m = 0.0\natt_sigma_rad = 0.0\n\n[wind]"
        ),
    );
    let scenario = Scenario::from_toml_str("world-latency", &text).unwrap();
    assert_eq!(scenario.mocap.latency_s, period);
    let (mut world, companion) = world_and_companion(WorldConfig::new(scenario));
    let last = 300;
    let comp = std::thread::spawn(move || companion(last, 0..0));
    let mut published = Vec::new();
    for k in 0..=last {
        let f = world.step_mocap_period().unwrap();
        assert_eq!(f.number, k as u64);
        assert!((f.t_s - f.exposure_t_s - period).abs() < 1e-12);
        assert_eq!(
            world.wait_for_answer(Duration::from_secs(10)),
            Answer::Setpoint
        );
        published.push(world.truth().state.pos_w_m);
    }
    let seen = comp.join().unwrap();
    assert_eq!(seen.len(), last as usize + 1);
    let mut moving = 0;
    for s in seen.iter().skip(1) {
        let k = s.frame as usize;
        let before = published[k - 1];
        assert!(
            (s.pos_w_m - before).amax() < 2e-6,
            "frame {k}: decoded {:?}, plant at its exposure {:?}",
            s.pos_w_m,
            before
        );
        // (The vehicle climbs from 1 s on: the check is not one of a standing plant.)
        if (published[k] - before).norm() > 1e-4 {
            moving += 1;
        }
        let lat = s.latency_s.expect("the server announces its clock");
        assert!((lat - period).abs() < 1e-6, "latency {lat}");
    }
    assert!(moving > 100, "only {moving} frames with motion");
}

#[test]
fn the_object_body_and_the_vehicle_decode_to_the_plant_around_a_pick() {
    // Given a world that streams an object body and picks it up at 0.1 s...
    let text = format!("{SCENARIO}\n[[payload]]\nt_s = 0.1\naction = \"pick\"\nmass_kg = 0.2\n");
    let scenario = Scenario::from_toml_str("world-object", &text).unwrap();
    let mut cfg = WorldConfig::new(scenario);
    cfg.object_body = Some("object".into());
    let mut world = SimWorld::spawn(cfg).unwrap();
    let ep = world.endpoints().clone();
    assert_eq!(ep.mocap.target_body.as_deref(), Some("object"));
    let mut natnet = NatNetClient::connect(
        &ep.mocap,
        ClientOptions {
            reply_timeout: Duration::from_secs(5),
            ..ClientOptions::default()
        },
        Arc::new(MonotonicClock::new()),
    )
    .unwrap();
    let rest = world.truth().end_effector_w_m;
    // ...when frames before and after the pick are decoded by the companion's client, then
    // the vehicle is where the plant is and the object where the end effector is (on the
    // ground it does not move: resting before the pick, carried after — `PlantBodies`'s unit
    // tests check the carried pose in motion), and the pick happened at its time.
    for _ in 0..24 {
        let f = world.step_mocap_period().unwrap();
        let truth = world.truth();
        let r = natnet
            .recv_frame(Duration::from_secs(5))
            .unwrap()
            .expect("a frame");
        assert_eq!(i64::from(r.frame.frame_number), f.number as i64);
        let s = natnet.sample(&r);
        let vehicle = s.vehicle.unwrap();
        assert!(
            (vehicle.pos_w_m - truth.state.pos_w_m).amax() < 2e-3,
            "noise ≤ 0.5 mm σ"
        );
        let object = s.target.expect("target body configured").unwrap();
        assert!((object.pos_w_m - rest).amax() < 2e-3);
        assert_eq!(truth.payload_held, f.t_s >= 0.1, "at {} s", f.t_s);
        assert!((object.pos_w_m - truth.end_effector_w_m).amax() < 2e-3);
    }
}

/// PX4 SITL with the MAVLink link silent 3 s (`firmware_failsafes`, its ULog): offboard lost
/// after COM_OF_LOSS_T, nav state Position (COM_OBL_RC_ACT's default), whose flight task
/// cannot run without a remote, so the failsafe setpoint descended it at MPC_LAND_SPEED;
/// when the setpoints came back it was in OFFBOARD again by itself and climbed back. The
/// emulated PX4 does the same.
#[test]
fn px4_lockstep_link_silent_2_s_falls_back_to_position_descends_and_resumes_offboard() {
    let scenario = Scenario::from_toml_str("world-hover", SCENARIO).unwrap();
    let mut cfg = WorldConfig::new(scenario);
    cfg.personality = Personality::Px4;
    let (mut world, companion) = world_and_companion(cfg);
    // Given a companion at 1 m that sends nothing for frames 481..720 (2 s) and then answers
    // again until frame 1199 (10 s)...
    let (silent, last) = (481..721, 1199);
    let comp = std::thread::spawn(move || companion(last, silent));
    let mut fallback_at = None;
    let mut fastest_descent = 0.0f64;
    let mut low = f64::INFINITY;
    let mut resumed_at = None;
    for frame in 0..=last {
        world.step_mocap_period().unwrap();
        let quiet = (481..721).contains(&frame);
        let bound = Duration::from_millis(if quiet { 2 } else { 10_000 });
        let answer = world.wait_for_answer(bound);
        assert_eq!(
            answer == Answer::TimedOut,
            quiet,
            "frame {frame}: {answer:?}"
        );
        let t = world.truth();
        if fallback_at.is_none() && t.custom_mode == 3 << 16 && frame > 481 {
            fallback_at = Some(t.t_s);
        }
        if fallback_at.is_some() && resumed_at.is_none() {
            fastest_descent = fastest_descent.max(-t.state.vel_w_m_s.z);
            low = low.min(t.state.pos_w_m.z);
            if t.custom_mode == 6 << 16 {
                resumed_at = Some(t.t_s);
            }
        }
    }
    comp.join().unwrap();
    eprintln!(
        "link silent 2 s: Position at {fallback_at:?} s, descent up to {fastest_descent:.3} m/s, down to {low:.3} m, OFFBOARD again at {resumed_at:?} s"
    );
    // ...then PX4 fell back to Position COM_OF_LOSS_T (1 s) after the last setpoint...
    let fs = world.failsafes();
    assert_eq!(fs.len(), 1, "{fs:?}");
    assert_eq!(fs[0].new_mode, 3 << 16);
    assert!(
        fs[0].reason.contains("offboard control lost: Position"),
        "{fs:?}"
    );
    let last_setpoint_s = 480.0 / 120.0 + 0.008;
    let at = fallback_at.unwrap();
    assert!(
        (at - last_setpoint_s - 1.0).abs() < 0.02,
        "fallback at {at} s"
    );
    // ...descended level towards the land speed (0.7 m/s; the vision stopped with the link,
    // so no velocity hold)...
    assert!(
        fastest_descent > 0.4 && fastest_descent < 0.75,
        "descent up to {fastest_descent} m/s"
    );
    assert!(low < 0.8 && low > 0.2, "down to {low} m");
    // ...and was in OFFBOARD again with the first setpoint back, armed, no second failsafe;
    // the companion flew it back to 1 m.
    let back = resumed_at.unwrap();
    let first_back_s = 721.0 / 120.0 + 0.008;
    assert!(
        back >= first_back_s - 1e-9 && back < first_back_s + 0.01,
        "OFFBOARD again at {back} s"
    );
    let end = world.truth();
    assert!(end.armed);
    assert_eq!(end.custom_mode, 6 << 16);
    assert!(
        (end.state.pos_w_m.z - HOVER_Z_M).abs() < 0.05,
        "{:?}",
        end.state.pos_w_m
    );
    assert_eq!(world.failsafes().len(), 1);
}

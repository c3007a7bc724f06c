//! The real Dynamixel driver (`osprey::io::dynamixel::Arm`) over a real pseudo-terminal,
//! against the emulated XH430 bus whose servos drive the coupled plant's joints
//! (`osprey_sitl::coupling::ServoJoints`).
//!
//! * Zero gravity, free flight, the plant stepping in real time
//!   (`osprey_sitl::coupling::RealTimePlant`): the arm follows a trajectory streamed in wall
//!   time, the driver reads the plant's joint angles to within half an encoder tick at the
//!   time of each read, and the body pitches as conservation of angular momentum predicts —
//!   predicted here from the vehicle's masses and inertias alone (a planar zero-momentum
//!   solve), not from the plant's code. This is the test of the real-time coupling, so it
//!   runs on the wall clock; it waits for the arm to come to rest by watching it, with a
//!   deadline, never for a fixed time.
//! * On the ground, in gravity, with both servos mounted reversed and offset: the servos hold
//!   the arm against its weight, and the current they report is the gravity torque. A matter
//!   of statics, so the test steps the plant itself on a simulated clock (lockstep): the
//!   driver reads the state after exactly 1.2 s of plant time, however loaded the machine.

use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use nalgebra::{Matrix3, Vector3};
use osprey::config::ArmConfig;
use osprey::io::dynamixel::{Arm, xh430};
use osprey_sitl::coupling::{RealTimeConfig, RealTimePlant, ServoJoints};
use osprey_sitl::plant::{ARM_DOWN_RAD, EnvironmentParams, Plant, PlantState, VehicleParams};
use osprey_sitl::servo::{EmulatedBus, EmulatorConfig, JointMount, Physics, PhysicsClock};

const TICK: f64 = xh430::RAD_PER_TICK;

/// What the plant thread saw after each step.
#[derive(Debug, Clone, Copy)]
struct Sample {
    at: Instant,
    eta: [f64; 2],
    eta_rate: [f64; 2],
    pitch_rad: f64,
    roll_rad: f64,
    yaw_rad: f64,
    momentum: f64,
}

struct Rig {
    _emu: EmulatedBus,
    plant: RealTimePlant,
    samples: Arc<Mutex<Vec<Sample>>>,
    arm: Arm,
}

fn mounts(c: &ArmConfig) -> Vec<JointMount> {
    [&c.joint1, &c.joint2]
        .iter()
        .map(|j| JointMount {
            servo_id: j.servo_id,
            zero_ticks: j.zero_ticks,
            zero_angle_rad: j.zero_angle_rad,
            direction: f64::from(j.direction),
        })
        .collect()
}

/// The servo bus (mounted as `config` says, i.e. the driver's calibration is right), its
/// joints at `eta`, and the real driver on it, configured and with torque on. The plant
/// that moves the joints is the caller's.
fn bus_and_driver(config: &ArmConfig, eta: nalgebra::Vector2<f64>) -> (EmulatedBus, Arm) {
    // Up to three threads per test (plant, pty, driver) and tests in parallel on two cores: a
    // generous exchange timeout, so a descheduled pty thread is not a failed read (timeouts
    // themselves are tested in tests/dynamixel_pty.rs).
    let config = &ArmConfig {
        timeout_ms: 200,
        ..config.clone()
    };
    let emu = EmulatedBus::spawn(EmulatorConfig {
        mounts: mounts(config),
        initial_joint_rad: vec![eta[0], eta[1]],
        physics: Physics::External,
        baud: None,
        // The plant moves the joints: the bus has no clock of its own to run.
        clock: PhysicsClock::default(),
    })
    .unwrap();
    let mut arm = Arm::open(config, Some(emu.path()), None).unwrap();
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    (emu, arm)
}

/// Plant stepping in real time + [`bus_and_driver`].
fn rig(config: &ArmConfig, plant: Plant) -> Rig {
    let (emu, arm) = bus_and_driver(config, plant.state().eta_rad);
    let joints = ServoJoints::new(emu.shared()).unwrap();
    let samples = Arc::new(Mutex::new(Vec::with_capacity(8000)));
    let record = Arc::clone(&samples);
    let plant = RealTimePlant::spawn(
        Arc::new(Mutex::new(plant)),
        Some(joints),
        |_| [0.0; 4],
        move |p: &Plant| {
            let s = p.state();
            let e = s.euler();
            let sample = Sample {
                at: Instant::now(),
                eta: [s.eta_rad[0], s.eta_rad[1]],
                eta_rate: [s.eta_rate_rad_s[0], s.eta_rate_rad_s[1]],
                pitch_rad: e.pitch_rad,
                roll_rad: e.roll_rad,
                yaw_rad: e.yaw_rad,
                momentum: p.linear_momentum_w().norm() + p.angular_momentum_w().norm(),
            };
            record.lock().unwrap().push(sample);
        },
        RealTimeConfig::default(),
    )
    .unwrap();
    Rig {
        _emu: emu,
        plant,
        samples,
        arm,
    }
}

/// The body's pitch rate (about +y, rad/s) that keeps the total linear and angular momentum
/// of quadrotor + links at zero while the joints move at `eta_rate` (planar motion in the
/// body x–z plane). Link direction u(a) = (cos a, sin a) in (x, z), a₁ = η₁, a₂ = η₁ + η₂;
/// a growing a turns a link about −y, so link k turns at ω − ȧ_k.
fn zero_momentum_pitch_rate(p: &VehicleParams, eta: [f64; 2], eta_rate: [f64; 2]) -> f64 {
    let (l1, l2) = (&p.arm.link1, &p.arm.link2);
    let mount = [p.arm.mount_b_m[0], p.arm.mount_b_m[2]];
    let u = |a: f64| [a.cos(), a.sin()];
    let du = |a: f64| [-a.sin(), a.cos()];
    let (a1, a2) = (eta[0], eta[0] + eta[1]);
    let (a1d, a2d) = (eta_rate[0], eta_rate[0] + eta_rate[1]);
    // (mass, position, velocity relative to the body, inertia about y, joint rate ȧ)
    let links = [
        (
            l1.mass_kg,
            [
                mount[0] + l1.com_m * u(a1)[0],
                mount[1] + l1.com_m * u(a1)[1],
            ],
            [l1.com_m * du(a1)[0] * a1d, l1.com_m * du(a1)[1] * a1d],
            l1.inertia_kg_m2[1],
            a1d,
        ),
        (
            l2.mass_kg,
            [
                mount[0] + l1.length_m * u(a1)[0] + l2.com_m * u(a2)[0],
                mount[1] + l1.length_m * u(a1)[1] + l2.com_m * u(a2)[1],
            ],
            [
                l1.length_m * du(a1)[0] * a1d + l2.com_m * du(a2)[0] * a2d,
                l1.length_m * du(a1)[1] * a1d + l2.com_m * du(a2)[1] * a2d,
            ],
            l2.inertia_kg_m2[1],
            a2d,
        ),
    ];
    let total = p.total_mass_kg();
    let (mut sx, mut sz, mut pr_x, mut pr_z) = (0.0, 0.0, 0.0, 0.0);
    let (mut i_total, mut h_rel) = (p.quad.inertia_kg_m2[1], 0.0);
    for (m, r, rd, iy, ad) in links {
        sx += m * r[0];
        sz += m * r[1];
        pr_x += m * rd[0];
        pr_z += m * rd[1];
        i_total += m * (r[0] * r[0] + r[1] * r[1]) + iy;
        h_rel += m * (r[1] * rd[0] - r[0] * rd[1]) - iy * ad;
    }
    // Unknowns (V_x, V_z, ω): body-origin velocity (body axes) and pitch rate.
    // v = V + ω ŷ×r + ṙ with ŷ×r = (r_z, −r_x);  H_y = Σ m (r_z v_x − r_x v_z) + Σ I ω_k.
    let a = Matrix3::new(
        total, 0.0, sz, //
        0.0, total, -sx, //
        sz, -sx, i_total,
    );
    let b = Vector3::new(-pr_x, -pr_z, -h_rel);
    a.lu().solve(&b).unwrap()[2]
}

/// Samples bracketing [t0, t1]. The servos measure the plant at the start of each 0.5 ms
/// sub-step and samples are taken after each 1 ms step, so a reply sent in [t0, t1] carries
/// the plant's η somewhere between the second-to-last sample before t0 and the first one
/// after t1.
fn bracket(samples: &[Sample], t0: Instant, t1: Instant) -> &[Sample] {
    let lo = samples.partition_point(|s| s.at < t0).saturating_sub(2);
    let hi = (samples.partition_point(|s| s.at <= t1) + 1).min(samples.len());
    &samples[lo..hi]
}

/// Read until the arm holds `goal` to within 3 ticks on five reads in a row (10 ms apart: at
/// rest, not passing through), and return the last read; fails after 10 s of wall time
/// (a loaded machine may stretch the plant's time, the servos still get there).
fn wait_for_rest(arm: &mut Arm, goal: [f64; 2]) -> osprey::io::dynamixel::ArmState {
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut in_a_row = 0;
    loop {
        let s = arm.read_state().unwrap();
        let near = s
            .angles_rad()
            .iter()
            .zip(goal)
            .all(|(got, want)| (got - want).abs() < 3.0 * TICK);
        in_a_row = if near { in_a_row + 1 } else { 0 };
        if in_a_row == 5 {
            return s;
        }
        assert!(
            Instant::now() < deadline,
            "the arm did not come to rest at {goal:?} within 10 s: last read {:?}",
            s.angles_rad()
        );
        std::thread::sleep(Duration::from_millis(10));
    }
}

/// η₁d = 4.71 + 0.7 s, η₂d = 0.7 s up to t = 1 s, then back, then hold: the paper's joint
/// trajectory shape (Sec. IV-A), 40× faster.
fn trajectory(t: f64) -> [f64; 2] {
    let s = if t < 1.0 { t } else { (2.0 - t).max(0.0) };
    [ARM_DOWN_RAD + 0.7 * s, 0.7 * s]
}

#[test]
fn in_zero_g_the_arm_follows_the_driver_and_the_body_pitches_against_it() {
    // Timing against the wall clock: judged on an attempt the host ran through.
    osprey_sitl::host::unless_host_paused(
        "in_zero_g_the_arm_follows_the_driver_and_the_body_pitches_against_it",
        3,
        in_zero_g_the_arm_follows_the_driver_and_the_body_pitches_against_it_once,
    );
}

fn in_zero_g_the_arm_follows_the_driver_and_the_body_pitches_against_it_once() {
    // Free space is a vacuum too: frame drag would be an external force on the body.
    let mut params = VehicleParams::default();
    params.aero.linear_drag_b_n_s_m = [0.0; 3];
    let plant = Plant::with_state(
        params.clone(),
        EnvironmentParams::free_space(),
        PlantState::at_rest(Vector3::zeros()),
    )
    .unwrap();
    let config = ArmConfig::default();
    let mut rig = rig(&config, plant);

    let start = Instant::now();
    let mut reads = Vec::new();
    // (previous goal, when it was written, time of the read, what was read)
    let mut follows = Vec::new();
    let mut previous_goal = trajectory(0.0);
    let mut previous_write = Instant::now();
    let mut peak_goal_eta1: f64 = 0.0;
    loop {
        let t = start.elapsed().as_secs_f64();
        if t > 2.6 {
            break;
        }
        let goal = trajectory(t);
        peak_goal_eta1 = peak_goal_eta1.max(goal[0]);
        rig.arm.write_goals(goal).unwrap();
        let t0 = Instant::now();
        let s = rig.arm.read_state().unwrap();
        let t1 = Instant::now();
        follows.push((
            previous_goal,
            previous_write,
            t1,
            [s.joints[0].pos_rad, s.joints[1].pos_rad],
        ));
        previous_write = t0;
        reads.push((t0, t1, s.angles_rad()));
        previous_goal = goal;
        // The stream's period (about 100 Hz, as the companion streams), not a wait for the
        // emulator: the goal is a function of wall time and each cycle reads what it got.
        std::thread::sleep(Duration::from_millis(10));
    }
    let rest = wait_for_rest(&mut rig.arm, trajectory(2.6));
    let stats = rig.plant.stop().unwrap();
    let samples = rig.samples.lock().unwrap().clone();
    // Lag behind the goal sent one cycle earlier, beyond what the goal itself moved (≤ 0.7
    // rad/s) between that write and this read: a cycle the loaded machine stretched lets the
    // arm legitimately be that much further away. Likewise the time the plant thread had not
    // stepped for when the read came back (descheduled on a loaded machine): the servos
    // report the last stepped state, and the arm did not move in that time.
    //
    // At t = 1 s the goal reverses. A servo doing +0.7 rad/s must decelerate and come back
    // at the profile's 15 rad/s²: it reaches −0.7 rad/s after 2·0.7/15 = 93 ms, by when it
    // is up to 2·0.7²/15 = 0.065 rad from a goal that reversed at once. Whether the loaded
    // machine's timing shows that transient depends on where the cycles fall; reads in that
    // window get that much more room, and none elsewhere.
    let reversal_allowance = |read_at: Instant| {
        let since = read_at.duration_since(start).as_secs_f64() - 1.0;
        if (0.0..2.0 * 0.7 / 15.0 + 0.05).contains(&since) {
            2.0 * 0.7 * 0.7 / 15.0
        } else {
            0.0
        }
    };
    let mut worst_follow = [0.0f64; 2];
    let mut worst_stall_s: f64 = 0.0;
    for (goal, written, read_at, pos) in &follows {
        let last_step = samples.partition_point(|s| s.at <= *read_at);
        let stall_s = last_step
            .checked_sub(1)
            .map(|i| (read_at.duration_since(samples[i].at).as_secs_f64() - 1e-3).max(0.0))
            .unwrap_or(0.0);
        worst_stall_s = worst_stall_s.max(stall_s);
        let moved = 0.7 * (read_at.duration_since(*written).as_secs_f64() + stall_s);
        for j in 0..2 {
            let lag = (pos[j] - goal[j]).abs() - moved - reversal_allowance(*read_at);
            worst_follow[j] = worst_follow[j].max(lag);
        }
    }
    eprintln!(
        "{} driver cycles, {} plant steps, {:.3} s of wall time dropped, longest plant stall at a read {:.1} ms; follow error {worst_follow:?} rad",
        reads.len(),
        stats.steps,
        stats.dropped_s,
        1e3 * worst_stall_s
    );

    // The arm did the trajectory: it got near the peak and came back.
    assert!(reads.len() > 150, "only {} cycles", reads.len());
    let peak_read = reads.iter().map(|r| r.2[0]).fold(f64::MIN, f64::max);
    assert!(
        (peak_read - peak_goal_eta1).abs() < 0.05,
        "peak η₁ {peak_read}"
    );
    // Within the profile (2 rad/s, 15 rad/s²) of the goal sent one cycle earlier, beyond
    // what the goal itself moved in that cycle; wall time the real-time plant had to drop
    // (it fell behind on a loaded machine) is time the arm did not move either.
    let allowed = 0.04 + 0.7 * stats.dropped_s;
    assert!(
        worst_follow[0] < allowed && worst_follow[1] < allowed,
        "follow error {worst_follow:?}"
    );
    for (got, want) in rest.angles_rad().iter().zip(trajectory(2.6)) {
        assert!((got - want).abs() < 3.0 * TICK, "{rest:?}");
    }

    // What the driver read is the plant's joint angle, to half a tick, at the time of the read.
    for (t0, t1, angles) in &reads {
        let around = bracket(&samples, *t0, *t1);
        assert!(!around.is_empty());
        for (j, read) in angles.iter().enumerate() {
            let lo = around.iter().map(|s| s.eta[j]).fold(f64::MAX, f64::min);
            let hi = around.iter().map(|s| s.eta[j]).fold(f64::MIN, f64::max);
            assert!(
                *read >= lo - 0.5 * TICK - 1e-9 && *read <= hi + 0.5 * TICK + 1e-9,
                "joint {}: driver read {read} while the plant was in [{lo}, {hi}]",
                j + 1,
            );
        }
    }
    let last = samples.last().unwrap();
    for j in 0..2 {
        assert!(
            (rest.joints[j].pos_rad - last.eta[j]).abs() <= 0.5 * TICK + 1e-9,
            "at rest: driver {} vs plant {}",
            rest.joints[j].pos_rad,
            last.eta[j]
        );
    }

    // Reaction: the servo torques are internal, so momentum stays zero, and the body turns
    // the way zero angular momentum demands.
    let worst_momentum = samples.iter().map(|s| s.momentum).fold(0.0, f64::max);
    assert!(worst_momentum < 1e-9, "momentum {worst_momentum}");
    let mut predicted = 0.0;
    let mut worst_gap: f64 = 0.0;
    let mut peak_pitch: f64 = 0.0;
    for w in samples.windows(2) {
        let (a, b) = (&w[0], &w[1]);
        let rate = |s: &Sample| zero_momentum_pitch_rate(&params, s.eta, s.eta_rate);
        // Each sample is one 1 ms plant step after the previous one.
        predicted += 0.5 * (rate(a) + rate(b)) * 1e-3;
        worst_gap = worst_gap.max((b.pitch_rad - samples[0].pitch_rad - predicted).abs());
        if b.pitch_rad.abs() > peak_pitch.abs() {
            peak_pitch = b.pitch_rad;
        }
        assert!(
            b.roll_rad.abs() < 1e-9 && b.yaw_rad.abs() < 1e-9,
            "left the plane"
        );
    }
    eprintln!(
        "peak body pitch {peak_pitch:.4} rad; worst gap to the zero-momentum prediction {worst_gap:.2e} rad"
    );
    // The arm swinging forward (η₁ up: about −y) turns the body about +y: nose down, which
    // is positive pitch in FLU.
    assert!(peak_pitch > 0.05, "peak pitch {peak_pitch}");
    assert!(
        worst_gap < 0.01 * peak_pitch,
        "gap {worst_gap} vs {peak_pitch}"
    );
}

/// Gravity torque the servos must supply to hold the arm still on a level, grounded body:
/// ∂V/∂η with V = g Σ m z.
fn gravity_torque(p: &VehicleParams, g: f64, eta: [f64; 2]) -> [f64; 2] {
    let (l1, l2) = (&p.arm.link1, &p.arm.link2);
    let (c1, c12) = (eta[0].cos(), (eta[0] + eta[1]).cos());
    [
        g * (l1.mass_kg * l1.com_m * c1 + l2.mass_kg * (l1.length_m * c1 + l2.com_m * c12)),
        g * l2.mass_kg * l2.com_m * c12,
    ]
}

#[test]
fn on_the_ground_reversed_servos_hold_the_arm_against_its_weight() {
    let params = VehicleParams::default();
    let env = EnvironmentParams::default();
    let g = env.gravity_m_s2;
    let mut plant = Plant::new(params.clone(), env).unwrap();
    // Both servos bolted the other way round, joint 1 with its zero somewhere else: the
    // driver's calibration says so, and the emulated bus is mounted the same way.
    let mut config = ArmConfig::default();
    config.joint1.zero_ticks = 1024;
    config.joint1.direction = -1;
    config.joint2.direction = -1;
    let (emu, mut arm) = bus_and_driver(&config, plant.state().eta_rad);
    let mut joints = ServoJoints::new(emu.shared()).unwrap();

    let goal = [ARM_DOWN_RAD + 0.8, 0.3];
    arm.write_goals(goal).unwrap();
    // A sync write has no reply: a read first makes sure the servos have the goal before the
    // plant moves; then 1.2 s of plant time, the servos driving the joints every sub-step.
    arm.read_state().unwrap();
    for _ in 0..1200 {
        joints.step(&mut plant, [0.0; 4], 1e-3).unwrap();
    }
    let s = arm.read_state().unwrap();
    let last = plant.state();
    eprintln!("{s:?}; plant η {:?}", last.eta_rad);

    let tau = gravity_torque(&params, g, [last.eta_rad[0], last.eta_rad[1]]);
    let kt = 3.4 / 2.3; // N·m per A at the output shaft (XH430-W350 stall torque / current)
    for j in 0..2 {
        let got = s.joints[j].pos_rad;
        assert!(
            (got - last.eta_rad[j]).abs() <= 0.5 * TICK + 1e-9,
            "joint {}: driver {got} vs plant {}",
            j + 1,
            last.eta_rad[j]
        );
        // Held still: Present Velocity reads 0 (measured: both joints 0 after 1.2 s).
        assert!(
            s.joints[j].vel_rad_s.abs() < xh430::RAD_S_PER_VELOCITY_UNIT,
            "joint {}: still moving at {} rad/s",
            j + 1,
            s.joints[j].vel_rad_s
        );
        // Weight pulls the arm back toward hanging: it sags below the goal, a little.
        assert!(
            got < goal[j] && got > goal[j] - 0.02,
            "joint {}: {got}",
            j + 1
        );
        // The motor carries the weight: Present Current (2.69 mA units) = τ_g / k_t.
        let want_a = tau[j] / kt;
        assert!(want_a > 0.01, "a load the current can show: {want_a} A");
        assert!(
            (s.joints[j].current_a - want_a).abs() < 2.0 * xh430::AMP_PER_CURRENT_UNIT,
            "joint {}: current {} A, gravity needs {want_a} A",
            j + 1,
            s.joints[j].current_a
        );
    }
}

/// A joint creeping backward (Present Velocity −1: `FF FF FF FF`) at a Present Position whose
/// low byte is 0xFD: the status packet carries a stuffing byte after a run of four 0xFF, which
/// `dynamixel2` 0.9.1 alone fails to remove (`osprey::io::dynamixel` repairs it). Found by the
/// zero-g test above, which hit it about every other run.
#[test]
fn feedback_with_a_stuffing_byte_after_a_run_of_ff_reads_back() {
    let config = ArmConfig::default();
    let m = mounts(&config);
    let at = [m[0].joint_rad(0x07FD as f64 * TICK), 0.0];
    let emu = EmulatedBus::spawn(EmulatorConfig {
        mounts: m.clone(),
        initial_joint_rad: at.to_vec(),
        physics: Physics::External,
        baud: None,
        // The plant moves the joints: no clock of the bus's own.
        clock: PhysicsClock::default(),
    })
    .unwrap();
    // One firmware step with the joint moving back at 0.7 velocity units.
    let creep = -0.7 * xh430::RAD_S_PER_VELOCITY_UNIT;
    emu.bus().step_joints(1e-3, &[(at[0], creep), (at[1], 0.0)]);
    assert_eq!(emu.bus().servo(1).unwrap().table.get(132), 0x07FD);
    assert_eq!(emu.bus().servo(1).unwrap().table.get(128), -1);
    let mut arm = Arm::open(&config, Some(emu.path()), None).unwrap();
    let s = arm.read_state().unwrap();
    assert_eq!(s.joints[0].ticks, 0x07FD);
    assert!((s.joints[0].vel_rad_s - -xh430::RAD_S_PER_VELOCITY_UNIT).abs() < 1e-12);
    assert_eq!(arm.stats().link.bad_replies, 0);
}

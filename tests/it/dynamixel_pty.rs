//! The real driver against the emulated servo bus over a real pseudo-terminal: bring-up,
//! trajectories, profile limits, clamping, and every injected fault.
//!
//! The servos move on the emulator's simulated clock ([`PhysicsClock::Simulated`]): a test
//! advances servo time explicitly and then reads, so what it reads is the state after exactly
//! that much servo time, however long the machine took to run it. Only the driver's own
//! timeout is measured in wall time (it is a wall-clock wait on a real file descriptor).

use std::time::{Duration, Instant};

use osprey::config::ArmConfig;
use osprey::io::dynamixel::{Arm, DxlError, HardwareFault, StatusError, xh430};
use osprey_sitl::servo::table::addr;
use osprey_sitl::servo::{EmulatedBus, EmulatorConfig, JointMount, Physics, PhysicsClock};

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

fn setup_with(config: ArmConfig, initial: [f64; 2]) -> (EmulatedBus, Arm) {
    let emu = EmulatedBus::spawn(EmulatorConfig {
        mounts: mounts(&config),
        initial_joint_rad: initial.to_vec(),
        physics: Physics::Standalone,
        baud: None,
        clock: PhysicsClock::Simulated,
    })
    .unwrap();
    let arm = Arm::open(&config, Some(emu.path()), None).unwrap();
    (emu, arm)
}

/// Let `dt` of servo time pass after everything sent so far has been executed: a sync write
/// has no reply, so a read of both joints first is the barrier (the emulator answers in
/// order); then the physics advances by exactly `dt`.
fn run_for(emu: &EmulatedBus, arm: &mut Arm, dt: Duration) {
    arm.read_state().unwrap();
    emu.advance(dt).unwrap();
}

/// The emulator answers from a thread on the same (possibly loaded, 2-core) machine: give
/// each exchange room to be scheduled. Servo time does not pass meanwhile (it is simulated);
/// the timeout itself is tested with its own setting below.
fn test_arm_config() -> ArmConfig {
    ArmConfig {
        timeout_ms: 250,
        ..ArmConfig::default()
    }
}

fn setup(initial: [f64; 2]) -> (EmulatedBus, Arm) {
    setup_with(test_arm_config(), initial)
}

#[test]
fn configure_writes_mode_limits_profile_and_reads_back_the_pose() {
    let (emu, mut arm) = setup([4.71, 0.3]);
    arm.configure().unwrap();
    let s = arm.read_state().unwrap();
    assert!((s.joints[0].pos_rad - 4.71).abs() < 0.002, "{s:?}");
    assert!((s.joints[1].pos_rad - 0.3).abs() < 0.002, "{s:?}");
    let c = test_arm_config();
    let bus = emu.bus();
    let s1 = bus.servo(1).unwrap();
    assert_eq!(s1.table.get(11), 3, "position mode");
    assert_eq!(s1.table.get(9), 0, "return delay 0 µs");
    let (lo, hi) = arm.joints()[0].tick_limits();
    assert_eq!(
        (s1.table.get(52), s1.table.get(48)),
        (i64::from(lo), i64::from(hi))
    );
    assert_eq!(
        s1.table.get(112),
        i64::from(xh430::velocity_units(c.profile_velocity_rad_s))
    );
    assert_eq!(
        s1.table.get(108),
        i64::from(xh430::accel_units(c.profile_accel_rad_s2))
    );
    assert!(!s1.torque_on(), "configure leaves torque off");
}

#[test]
fn configure_rejects_a_wrong_model_naming_the_id() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    // Model Number is read-only on the wire; the emulator can still play another model.
    emu.bus().servo_mut(2).unwrap().table.set(0, 1060);
    let e = arm.configure().unwrap_err();
    assert!(
        matches!(
            e,
            DxlError::WrongModel {
                id: 2,
                model: 1060,
                ..
            }
        ),
        "{e}"
    );
}

/// The paper's joint trajectory (Sec. IV-A) played 20× faster, 2 s of servo time:
/// η1d = 4.71 + 0.35 t, η2d = 0.35 t up to t = 1 s, then back.
fn paper_trajectory(t: f64) -> [f64; 2] {
    let s = if t < 1.0 { t } else { (2.0 - t).max(0.0) };
    [4.71 + 0.35 * s, 0.35 * s]
}

#[test]
fn both_joints_follow_a_trajectory_streamed_at_100_hz() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    let cycle = Duration::from_millis(10);
    // Worst lag while the goal runs one way, and worst over the whole run (the reversal at
    // t = 1 s included, where the servo decelerates at 15 rad/s² past a goal that turned).
    let mut worst_steady = [0.0f64; 2];
    let mut worst = [0.0f64; 2];
    let mut samples = 0;
    let mut previous_goal = paper_trajectory(0.0);
    // Cycle k at servo time t = k·10 ms: send the goal, read (which also makes sure the
    // emulator has the goal before time moves on), then 10 ms of servo time.
    for k in 0..=220 {
        let t = f64::from(k) * cycle.as_secs_f64();
        let goal = paper_trajectory(t);
        arm.write_goals(goal).unwrap();
        let s = arm.read_state().unwrap();
        // The servo chases the goal sent one cycle ago with profile velocity 2 rad/s and
        // 15 rad/s²; at 0.35 rad/s it is within a few ticks of the last goal.
        let reversing = (1.0..1.1).contains(&t);
        for j in 0..2 {
            let err = (s.joints[j].pos_rad - previous_goal[j]).abs();
            worst[j] = worst[j].max(err);
            if !reversing {
                worst_steady[j] = worst_steady[j].max(err);
            }
        }
        previous_goal = goal;
        samples += 1;
        emu.advance(cycle).unwrap();
    }
    assert_eq!(samples, 221);
    eprintln!("tracking error {worst_steady:?} rad one way, {worst:?} rad overall");
    // Against a 0.35 rad excursion. Measured on the simulated clock (the same every run):
    // 6.7 mrad (4.4 ticks) at most outside 1.0..1.1 s (at 1.1 s, the reversal's tail; 5.9
    // mrad as the start accelerates), 13.7 mrad just after the reversal. The wall-clock
    // version allowed 50 mrad everywhere for delayed cycles; servo time is never delayed now.
    assert!(
        worst_steady[0] < 0.008 && worst_steady[1] < 0.008,
        "tracking error {worst_steady:?} rad away from the reversal"
    );
    assert!(
        worst[0] < 0.02 && worst[1] < 0.02,
        "tracking error {worst:?} rad"
    );
    // Settled back at the start after 300 ms of servo time: measured on its goal tick
    // exactly (0 ticks off; the wall-clock version allowed 3).
    run_for(&emu, &mut arm, Duration::from_millis(300));
    let s = arm.read_state().unwrap();
    let end = paper_trajectory(2.2);
    for (joint, goal) in s.joints.iter().zip(end) {
        assert!((joint.pos_rad - goal).abs() < xh430::RAD_PER_TICK, "{s:?}");
    }
    assert_eq!(arm.stats().link.timeouts, 0);
}

#[test]
fn a_step_moves_at_the_profile_velocity_not_faster() {
    let c = ArmConfig {
        profile_velocity_rad_s: 1.5,
        profile_accel_rad_s2: 10.0,
        ..test_arm_config()
    };
    let (emu, mut arm) = setup_with(c.clone(), [4.0, 0.0]);
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    arm.write_goals([5.0, 0.0]).unwrap();
    // Read every 2 ms of servo time for 2 s, from the moment the goal was executed (the first
    // read makes sure it was; each read after it sees every earlier write).
    arm.read_state().unwrap();
    let poll = Duration::from_millis(2);
    let mut peak: f64 = 0.0;
    let mut arrived = None;
    for k in 1..=1000u32 {
        emu.advance(poll).unwrap();
        let s = arm.read_state().unwrap();
        peak = peak.max(s.joints[0].vel_rad_s);
        if arrived.is_none() && (s.joints[0].pos_rad - 5.0).abs() < 0.01 {
            arrived = Some(f64::from(k) * poll.as_secs_f64());
        }
    }
    let v_profile =
        xh430::velocity_units(c.profile_velocity_rad_s) as f64 * xh430::RAD_S_PER_VELOCITY_UNIT;
    let a_profile =
        xh430::accel_units(c.profile_accel_rad_s2) as f64 * xh430::RAD_S2_PER_ACCEL_UNIT;
    // Measured: 1.559 rad/s against the register's 1.511 (3 % over, the position loop
    // overshooting the profile's velocity). Every 2 ms of servo time is read, so the cruise
    // (0.5 s long) cannot be missed: the lower bound is 2 %, not the wall-clock version's 10 %.
    assert!(
        peak <= v_profile * 1.05,
        "peak {peak} rad/s > profile {v_profile}"
    );
    assert!(
        peak >= v_profile * 0.98,
        "peak {peak} rad/s never reached the profile"
    );
    // Trapezoid with the registers' rates (1.511 rad/s, 10.11 rad/s²): 1 rad takes
    // 1/v + v/a = 0.811 s, and it is within 0.01 rad of the goal sqrt(2·0.01/a) = 44 ms
    // earlier: 0.767 s. Measured 0.764 s. The wall-clock version accepted 0.75..1.5 s.
    let expected = 1.0 / v_profile + v_profile / a_profile - (2.0 * 0.01 / a_profile).sqrt();
    let t = arrived.expect("reached the goal");
    eprintln!("peak {peak} rad/s (profile {v_profile}), arrived after {t} s ({expected} s)");
    assert!(
        (t - expected).abs() < 0.015,
        "arrived after {t} s, the profile says {expected} s"
    );
}

#[test]
fn out_of_limit_goals_are_clamped_reported_and_never_sent() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    let r = arm.write_goals([7.5, -3.0]).unwrap();
    assert!(r.any_clamped());
    assert_eq!(r.joints[0].clamped.unwrap().limit_rad, 6.25);
    assert_eq!(r.joints[1].clamped.unwrap().limit_rad, -2.6);
    // Sync write has no reply: one round trip makes sure the emulator has executed it.
    arm.read_state().unwrap();
    let (lo1, hi1) = arm.joints()[0].tick_limits();
    let goal1 = emu.bus().servo(1).unwrap().table.get(116);
    assert_eq!(goal1, i64::from(hi1));
    assert!(goal1 >= i64::from(lo1));
    assert_eq!(arm.stats().goals.clamped, 2);
    let before = emu.bus().stats.instructions;
    let e = arm.write_goals([f64::NAN, 0.0]).unwrap_err();
    assert!(matches!(e, DxlError::NonFiniteGoal { joint: 1, .. }));
    arm.read_state().unwrap();
    assert_eq!(
        emu.bus().stats.instructions,
        before + 1,
        "only the read reached the bus"
    );
    assert_eq!(emu.bus().servo(1).unwrap().table.get(116), goal1);
    assert_eq!(arm.stats().goals.rejected_non_finite, 1);
}

fn timed<T>(f: impl FnOnce() -> T) -> (T, Duration) {
    let t0 = Instant::now();
    let r = f();
    (r, t0.elapsed())
}

#[test]
fn silent_servo_times_out_naming_its_id_within_the_timeout() {
    let c = ArmConfig {
        timeout_ms: 30,
        ..test_arm_config()
    };
    let (emu, mut arm) = setup_with(c, [4.71, 0.0]);
    arm.configure().unwrap();
    let timeout = Duration::from_millis(30);
    // Slack for a loaded 2-core CI machine; what matters is that the caller is not held for
    // the library's own per-reply timeouts stacked up.
    let slack = Duration::from_millis(200);
    for silent in [2u8, 1] {
        emu.bus().servo_mut(silent).unwrap().faults.silent = true;
        let (r, took) = timed(|| arm.read_state());
        let e = r.unwrap_err();
        assert!(
            matches!(e, DxlError::Timeout { id, .. } if id == silent),
            "silent {silent}: {e}"
        );
        assert!(e.to_string().contains(&format!("servo id {silent}")), "{e}");
        // serial2 waits in whole milliseconds, so the wait may end up to 1 ms early.
        assert!(
            took + Duration::from_millis(2) >= timeout && took < timeout + slack,
            "{took:?}"
        );
        let (r, took) = timed(|| arm.link_mut().ping(silent));
        assert!(matches!(r, Err(DxlError::Timeout { id, .. }) if id == silent));
        assert!(took < timeout + slack, "{took:?}");
        emu.bus().servo_mut(silent).unwrap().faults.silent = false;
    }
    assert!(
        arm.read_state().is_ok(),
        "recovers once the servo answers again"
    );
    assert!(arm.stats().link.timeouts >= 4);
}

#[test]
fn corrupted_status_is_rejected_by_crc_and_counted() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    arm.configure().unwrap();
    let before = arm.stats().link.crc_errors;
    emu.bus().servo_mut(1).unwrap().faults.corrupt_crc = 1;
    let e = arm.read_state().unwrap_err();
    assert!(matches!(e, DxlError::Crc { id: 1, .. }), "{e}");
    assert_eq!(arm.stats().link.crc_errors, before + 1);
    // The next exchange is clean again, and the other servo's reply was not lost.
    let s = arm.read_state().unwrap();
    assert!((s.joints[0].pos_rad - 4.71).abs() < 0.002);
    emu.bus().servo_mut(2).unwrap().faults.corrupt_crc = u32::MAX;
    for _ in 0..3 {
        assert!(matches!(arm.read_state(), Err(DxlError::Crc { id: 2, .. })));
    }
    assert_eq!(arm.stats().link.crc_errors, before + 4);
}

#[test]
fn overload_is_reported_as_a_named_hardware_error_and_reboot_clears_it() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    emu.bus().servo_mut(2).unwrap().inject_overload();
    let s = arm.read_state().unwrap();
    assert!(
        s.joints[1]
            .hardware_errors
            .contains(HardwareFault::Overload)
    );
    assert!(s.joints[0].hardware_errors.is_empty());
    let e = s.check_hardware().unwrap_err();
    assert!(matches!(e, DxlError::Hardware { id: 2, .. }));
    assert_eq!(
        e.to_string(),
        "servo id 2 reports a hardware error: overload"
    );
    // The servo shut down; torque cannot be re-enabled until reboot.
    let e = arm.set_torque(true).unwrap_err();
    assert!(matches!(e, DxlError::Hardware { id: 2, .. }), "{e}");
    arm.reboot(2).unwrap();
    assert!(arm.hardware_errors(2).unwrap().is_empty());
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    assert!(arm.read_state().unwrap().check_hardware().is_ok());
    assert!(arm.stats().link.alerts >= 1);
}

#[test]
fn a_jammed_joint_trips_the_overload_by_itself() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    // An obstacle 0.05 rad ahead: the position error grows, the motor sits at its current
    // limit without moving.
    {
        let mut bus = emu.bus();
        let j = bus.joint_mut(1).unwrap();
        j.travel_rad = (f64::NEG_INFINITY, j.pos_rad + 0.05);
    }
    arm.write_goals([5.5, 0.0]).unwrap();
    let current_limit_a = emu.bus().servo(1).unwrap().table.get(addr::CURRENT_LIMIT) as f64
        * xh430::AMP_PER_CURRENT_UNIT;
    // Read every 10 ms of servo time for up to 4 s, from the moment the goal was executed:
    // when the motor first sits at its current limit without moving, and when the overload
    // latches.
    let poll = Duration::from_millis(10);
    let mut stalled = None;
    let mut tripped = None;
    arm.read_state().unwrap();
    for k in 1..=400u32 {
        emu.advance(poll).unwrap();
        let t = f64::from(k) * poll.as_secs_f64();
        let s = arm.read_state().unwrap();
        let j = &s.joints[0];
        if stalled.is_none()
            && j.vel_rad_s == 0.0
            && j.current_a >= current_limit_a - xh430::AMP_PER_CURRENT_UNIT
        {
            stalled = Some(t);
        }
        if j.hardware_errors.contains(HardwareFault::Overload) {
            tripped = Some(t);
            break;
        }
    }
    let stalled = stalled.expect("the motor reached its current limit at the obstacle");
    let tripped = tripped.expect("overload after 2 s at the torque limit");
    // Measured: at the limit from 0.10 s (the obstacle reached at 0.09 s), tripped at 2.10 s.
    // Each instant is known to one read (10 ms); the wall-clock version only asked for a
    // trip within 4 s.
    let held = tripped - stalled;
    eprintln!("at the current limit from {stalled} s, overload at {tripped} s");
    assert!(
        (held - osprey_sitl::servo::device::OVERLOAD_AFTER_S).abs() <= poll.as_secs_f64() + 1e-9,
        "overload after {held} s at the torque limit (stalled at {stalled} s, tripped at {tripped} s)"
    );
}

#[test]
fn overheating_and_low_voltage_show_in_health_and_errors() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    arm.configure().unwrap();
    let h = arm.health().unwrap();
    assert!(!h[0].hot && !h[0].low_voltage);
    assert!((h[0].input_voltage_v - 12.0).abs() < 0.05);
    emu.bus().servo_mut(1).unwrap().set_temperature_c(83.0);
    emu.bus().servo_mut(2).unwrap().set_input_voltage_v(10.0);
    // The firmware notices on its next step: one millisecond of servo time.
    emu.advance(Duration::from_millis(1)).unwrap();
    let h = arm.health().unwrap();
    assert!(h[0].hot && h[0].temperature_c == 83.0, "{h:?}");
    assert!(
        h[1].low_voltage && (h[1].input_voltage_v - 10.0).abs() < 0.05,
        "{h:?}"
    );
    let s = arm.read_state().unwrap();
    assert!(
        s.joints[0]
            .hardware_errors
            .contains(HardwareFault::Overheating)
    );
    // 10 V is inside the servo's own 9.5..16 V limits: a warning here, not a servo error.
    assert!(s.joints[1].hardware_errors.is_empty());
}

#[test]
fn reversed_mount_and_offset_map_to_the_same_joint_angles() {
    let mut c = test_arm_config();
    c.joint1.direction = -1;
    c.joint1.zero_ticks = 2500;
    c.joint2.zero_ticks = 1000;
    c.joint2.min_rad = -1.5;
    c.joint2.max_rad = 2.5;
    let (emu, mut arm) = setup_with(c, [5.2, 0.7]);
    arm.configure().unwrap();
    let s = arm.read_state().unwrap();
    assert!((s.joints[0].pos_rad - 5.2).abs() < 0.002, "{s:?}");
    assert!((s.joints[1].pos_rad - 0.7).abs() < 0.002, "{s:?}");
    arm.set_torque(true).unwrap();
    arm.write_goals([5.0, 1.0]).unwrap();
    run_for(&emu, &mut arm, Duration::from_millis(600));
    let truth = emu.bus().joint_angles_rad();
    // Measured after 600 ms of servo time: 0.05 and 0.10 ticks from the goals. One tick
    // (1.5 mrad) is the goal's own rounding to ticks and then some; the wall-clock version
    // allowed 3 mrad.
    let tick = xh430::RAD_PER_TICK;
    eprintln!(
        "{:?} ticks from the goals",
        [(truth[0] - 5.0) / tick, (truth[1] - 1.0) / tick]
    );
    assert!(
        (truth[0] - 5.0).abs() < tick && (truth[1] - 1.0).abs() < tick,
        "{truth:?}"
    );
}

#[test]
fn eeprom_is_refused_with_torque_on_as_an_access_error() {
    let (_emu, mut arm) = setup([4.71, 0.0]);
    arm.configure().unwrap();
    arm.set_torque(true).unwrap();
    let e = arm
        .link_mut()
        .write(1, xh430::OPERATING_MODE, &[3])
        .unwrap_err();
    assert!(
        matches!(
            e,
            DxlError::Status {
                id: 1,
                error: StatusError::Access,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(arm.stats().link.status_errors, 1);
    arm.set_torque(false).unwrap();
    arm.link_mut()
        .write(1, xh430::OPERATING_MODE, &[3])
        .unwrap();
}

#[test]
fn byte_stuffed_packets_cross_the_pty_both_ways() {
    let (emu, mut arm) = setup([4.71, 0.0]);
    // Goal PWM (100) = −1 and Goal Current (102) = 253 are the bytes FF FF FD 00: the header
    // pattern, which both sides must stuff and unstuff.
    let pattern = [0xFF, 0xFF, 0xFD, 0x00];
    arm.link_mut().write(1, 100, &pattern).unwrap();
    {
        let bus = emu.bus();
        let s = bus.servo(1).unwrap();
        assert_eq!((s.table.get(100), s.table.get(102)), (-1, 253));
    }
    assert_eq!(arm.link_mut().read(1, 100, 4).unwrap().data, pattern);
    assert_eq!(arm.stats().link.crc_errors, 0);
}

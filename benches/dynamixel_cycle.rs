//! One control cycle on the servo bus — sync write of both goals + sync read of both joints'
//! current/velocity/position — through the real driver and a real pty, with the emulator
//! pacing every byte as a 1 Mbps line would (10 bits per byte) plus the Return Delay Time.
//! Acceptance: at least 100 Hz, i.e. a median under 10 ms.

use criterion::{Criterion, criterion_group, criterion_main};
use osprey::config::ArmConfig;
use osprey::io::dynamixel::Arm;
use osprey_sitl::servo::{EmulatedBus, EmulatorConfig, JointMount, Physics, PhysicsClock};

fn rig(return_delay_us: u32) -> (EmulatedBus, Arm) {
    let c = ArmConfig {
        return_delay_us,
        ..ArmConfig::default()
    };
    let mounts = [&c.joint1, &c.joint2]
        .iter()
        .map(|j| JointMount {
            servo_id: j.servo_id,
            zero_ticks: j.zero_ticks,
            zero_angle_rad: j.zero_angle_rad,
            direction: f64::from(j.direction),
        })
        .collect();
    let emu = EmulatedBus::spawn(EmulatorConfig {
        mounts,
        initial_joint_rad: vec![4.71, 0.0],
        physics: Physics::Standalone,
        baud: Some(1_000_000),
        // A benchmark of the wall-clock cycle: the servos move as they would on the bench.
        clock: PhysicsClock::Wall,
    })
    .expect("emulator");
    let mut arm = Arm::open(&c, Some(emu.path()), None).expect("open pty");
    arm.configure().expect("configure");
    arm.set_torque(true).expect("torque");
    (emu, arm)
}

fn cycle(c: &mut Criterion) {
    for (name, delay) in [
        ("sync_write+sync_read 2 servos 1Mbps return_delay 0us", 0),
        (
            "sync_write+sync_read 2 servos 1Mbps return_delay 500us (factory)",
            500,
        ),
    ] {
        let (_emu, mut arm) = rig(delay);
        let mut k = 0u32;
        c.bench_function(name, |b| {
            b.iter(|| {
                k = k.wrapping_add(1);
                let wiggle = 0.05 * f64::from(k % 20) / 20.0;
                arm.write_goals([4.71 + wiggle, wiggle]).expect("goals");
                arm.read_state().expect("state")
            })
        });
        assert_eq!(arm.stats().link.timeouts, 0);
    }
}

criterion_group!(benches, cycle);
criterion_main!(benches);

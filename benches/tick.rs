//! The companion's control tick, two ways:
//!
//! * `companion_tick`: `runtime::tick::Companion::tick` alone — estimator update and
//!   prediction, the adaptive position law, all guards, the log record;
//! * `full_control_tick`: everything between a decoded NatNet frame and the
//!   SET_ATTITUDE_TARGET bytes, as `runtime::run`'s control loop does it: the arm policy's
//!   step (`PolicyGoals::track`: observation ξ, ONNX Runtime inference of the shipped
//!   `models/arm_policy.onnx`, the shield), `Companion::tick` with the policy's outcome, and
//!   the setpoint's MAVLink 2 encoding (`setpoint::attitude_target` + `FrameEncoder`).
//!   Target ≤ 20 µs median, ≤ 50 µs p99.
//!
//! Frames advance 1/120 s per iteration with a small wobble so the estimator, the law and
//! the policy really work. Criterion reports medians, not tails, so after criterion this
//! bench times `full_control_tick` call by call (`TICK_HIST_N` calls, default 100 000) and
//! prints its histogram: p50 / p90 / p99 / p99.9 / max.

use std::hint::black_box;
use std::path::Path;
use std::time::Instant;

use criterion::Criterion;
use nalgebra::{UnitQuaternion, Vector3};
use osprey::arm::ArmPolicy;
use osprey::config::Config;
use osprey::control::position::PositionSetpoint;
use osprey::control::registry;
use osprey::estimate::MocapSample;
use osprey::io::mavlink::MavMessage;
use osprey::io::mavlink::frame::{FrameEncoder, MAX_FRAME_LEN};
use osprey::io::mavlink::setpoint::{self, AttitudeSetpoint};
use osprey::runtime::guards::servo::ServoSample;
use osprey::runtime::mission::{ArmGoalSource, ArmSense};
use osprey::runtime::policy_goals::PolicyGoals;
use osprey::runtime::tick::{
    ArmInput, AutopilotInput, Companion, FlightCommand, MissionInput, TickInputs,
};
use osprey::time::Stamp;

fn inputs(k: u64) -> (Stamp, TickInputs) {
    let t = k as f64 / 120.0;
    let now = Stamp::from_secs_f64(t);
    let wobble = (k % 64) as f64 * 1e-4;
    let i = TickInputs {
        mocap: Some(MocapSample {
            stamp: Stamp::from_secs_f64(t - 0.008),
            pos_w_m: Vector3::new(wobble, -wobble, 1.0 + wobble),
            att_w_flu: UnitQuaternion::from_euler_angles(0.01, -wobble, 0.0),
        }),
        target: None,
        autopilot: AutopilotInput {
            heartbeat_last: Some(now),
            stream_hole_s: None,
            state: None,
            in_companion_mode: true,
        },
        arm: Some(ArmInput {
            present_rad: [4.71 + wobble, 0.1],
            present_vel_rad_s: [0.0; 2],
            servo: ServoSample::healthy(now),
        }),
        mission: MissionInput {
            reference: PositionSetpoint::hold(Vector3::new(0.0, 0.0, 1.0), 0.0),
            arm_goal_rad: Some([4.71, 0.0]),
            engaged: true,
            payload_held: false,
        },
        policy: None,
        policy_obs: None,
    };
    (now, i)
}

/// The full tick's state: the companion, the policy as the mission's goal source, the
/// MAVLink encoder.
struct FullTick {
    comp: Companion,
    policy: PolicyGoals,
    enc: FrameEncoder,
    buf: [u8; MAX_FRAME_LEN],
    k: u64,
    /// Ticks on which the policy acted / failed (the shield held the pose).
    acted: u64,
    failed: u64,
}

impl FullTick {
    fn new(cfg: &Config) -> Self {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("models");
        let policy = ArmPolicy::load(&root.join("arm_policy.onnx"), &root.join("arm_policy.json"))
            .expect("the shipped policy loads (ONNX Runtime provisioned)");
        let law = registry::build(registry::PRIMARY, cfg).expect("default controller");
        Self {
            comp: Companion::new(cfg, law, Stamp::ZERO).expect("default config"),
            policy: PolicyGoals::new(policy, cfg).expect("policy limits"),
            enc: FrameEncoder::new(1, 191, None),
            buf: [0u8; MAX_FRAME_LEN],
            k: 0,
            acted: 0,
            failed: 0,
        }
    }

    /// One tick; returns the encoded frame's length (0 if no setpoint). Not inlined, so
    /// callgrind can count its instructions per call (`--toggle-collect=*FullTick*tick*`).
    #[inline(never)]
    fn tick(&mut self) -> usize {
        self.k += 1;
        let (now, mut inputs) = inputs(self.k);
        let arm = inputs.arm.as_ref().map(|a| ArmSense {
            pitch_rad: -0.01,
            pitch_rate_rad_s: 0.0,
            present_rad: a.present_rad,
            present_vel_rad_s: a.present_vel_rad_s,
        });
        if let Some(arm) = arm {
            // A reach target 25 cm ahead of and below the body origin.
            let step = self.policy.track(now, &Vector3::new(0.25, 0.0, -0.2), &arm);
            if let Some(run) = &step.policy {
                match run.fallback {
                    None => self.acted += 1,
                    Some(_) => self.failed += 1,
                }
                inputs.policy = Some(run.outcome);
                inputs.policy_obs = run.obs;
            }
            if step.goal_rad.is_some() {
                inputs.mission.arm_goal_rad = step.goal_rad;
            }
        }
        let out = self.comp.tick(now, &inputs);
        match out.command {
            FlightCommand::Attitude(c) => {
                let sp = AttitudeSetpoint {
                    q_w_flu: c.att_w_flu,
                    thrust_norm: c.thrust_norm,
                };
                match setpoint::attitude_target(&sp, 1, 1, (self.k * 8) as u32) {
                    Ok(m) => self
                        .enc
                        .encode(&MavMessage::SET_ATTITUDE_TARGET(m), &mut self.buf),
                    Err(_) => 0,
                }
            }
            _ => 0,
        }
    }
}

fn criterion_runs(c: &mut Criterion, cfg: &Config) {
    let law = registry::build(registry::PRIMARY, cfg).expect("default controller");
    let mut comp = Companion::new(cfg, law, Stamp::ZERO).expect("default config");
    let mut k = 0u64;
    c.bench_function("companion_tick", |b| {
        b.iter(|| {
            k += 1;
            let (now, inputs) = inputs(k);
            black_box(comp.tick(black_box(now), black_box(&inputs)))
        })
    });
    let mut full = FullTick::new(cfg);
    c.bench_function("full_control_tick", |b| b.iter(|| black_box(full.tick())));
    assert!(full.tick() > 0, "the full tick sends a setpoint");
    println!(
        "full_control_tick (criterion): policy acted {} times, shield held {}",
        full.acted, full.failed
    );
}

fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted[i.min(sorted.len() - 1)]
}

fn main() {
    let cfg = Config::default();
    let mut c = Criterion::default().configure_from_args();
    criterion_runs(&mut c, &cfg);
    c.final_summary();

    let quick = std::env::args().any(|a| a == "--test");
    let n: usize = if quick {
        200
    } else {
        std::env::var("TICK_HIST_N")
            .ok()
            .and_then(|v| v.parse().ok())
            .unwrap_or(100_000)
    };
    let mut full = FullTick::new(&cfg);
    for _ in 0..1000.min(n) {
        black_box(full.tick());
    }
    let mut us = Vec::with_capacity(n);
    let mut sent = 0usize;
    for _ in 0..n {
        let t0 = Instant::now();
        let len = black_box(full.tick());
        us.push(t0.elapsed().as_secs_f64() * 1e6);
        sent += usize::from(len > 0);
    }
    us.sort_by(f64::total_cmp);
    println!(
        "full_control_tick (histogram): policy acted {} times, shield held {}",
        full.acted, full.failed
    );
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!(
        "full_control_tick histogram: {n} ticks timed one by one ({sent} setpoints encoded), load {}",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "  p50 {:.2} µs  p90 {:.2} µs  p99 {:.2} µs  p99.9 {:.2} µs  max {:.2} µs",
        quantile(&us, 0.5),
        quantile(&us, 0.9),
        quantile(&us, 0.99),
        quantile(&us, 0.999),
        us.last().copied().unwrap_or(0.0)
    );
    for edge in [10.0, 20.0, 50.0, 100.0, 500.0] {
        let over = us.iter().filter(|x| **x > edge).count();
        println!("  > {edge:>5} µs: {over}");
    }
}

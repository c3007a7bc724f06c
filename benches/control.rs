//! One step of each control law (target: ≤ 1 µs median each), and one update of the state
//! estimate from a mocap frame (push + predict to the tick's time, as `Companion::tick` does).
//! Inputs vary slightly per iteration so that nothing is constant-folded and the adaptation
//! and the filters really integrate.

use std::hint::black_box;

use criterion::{Criterion, criterion_group, criterion_main};
use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::PositionConfig;
use osprey::control::VehicleState;
use osprey::control::attitude::{AttitudeGains, AttitudeLaw, AttitudeSetpoint};
use osprey::control::position::{PositionLaw, PositionSetpoint};
use osprey::estimate::{EstimatorConfig, MocapEstimator, MocapSample};
use osprey::time::Stamp;

fn position_step(c: &mut Criterion) {
    let mut law = PositionLaw::new(&PositionConfig::default()).expect("default gains");
    let sp = PositionSetpoint {
        pos_w_m: Vector3::new(0.5, -0.2, 1.0),
        vel_w_m_s: Vector3::new(0.3, 0.1, 0.0),
        acc_w_m_s2: Vector3::new(-0.2, 0.4, 0.0),
        yaw_rad: 0.3,
    };
    let mut k = 0u32;
    c.bench_function("position_law_step", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let wobble = f64::from(k % 64) * 1e-4;
            let state = VehicleState {
                pos_w_m: Vector3::new(0.48 + wobble, -0.21, 0.99),
                vel_w_m_s: Vector3::new(0.28, 0.12 - wobble, 0.01),
                att_w_flu: UnitQuaternion::from_euler_angles(0.02, -0.03 + wobble, 0.3),
                rate_b_rad_s: Vector3::zeros(),
            };
            black_box(law.update(black_box(&state), black_box(&sp), black_box(1.0 / 120.0)))
        })
    });
}

fn attitude_step(c: &mut Criterion) {
    let mut law = AttitudeLaw::new(&AttitudeGains::default()).expect("paper gains");
    let sp = AttitudeSetpoint::hold(&UnitQuaternion::from_euler_angles(0.05, -0.02, 0.3));
    let mut k = 0u32;
    c.bench_function("attitude_law_step", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            let wobble = f64::from(k % 64) * 1e-4;
            let att = UnitQuaternion::from_euler_angles(0.04 + wobble, -0.01, 0.29);
            let rate = Vector3::new(0.1, -0.2 + wobble, 0.05);
            black_box(law.update(
                black_box(&att),
                black_box(&rate),
                black_box(&sp),
                black_box(1.0 / 400.0),
            ))
        })
    });
}

fn estimate_update(c: &mut Criterion) {
    let mut est = MocapEstimator::new(EstimatorConfig::default()).expect("defaults");
    let mut k = 0u64;
    c.bench_function("estimate_update", |b| {
        b.iter(|| {
            k += 1;
            let t = k as f64 / 120.0;
            // A slow circle with a little wobble: the filter sees motion, no innovation gate.
            let (s, co) = (0.3 * t).sin_cos();
            let wobble = (k % 64) as f64 * 1e-5;
            let sample = MocapSample {
                stamp: Stamp::from_secs_f64(t - 0.008),
                pos_w_m: Vector3::new(0.5 * co + wobble, 0.5 * s, 1.0),
                att_w_flu: UnitQuaternion::from_euler_angles(0.01, -wobble, 0.3 * t),
            };
            est.push(black_box(&sample)).expect("in gate");
            black_box(
                est.estimate_at(black_box(Stamp::from_secs_f64(t)))
                    .expect("initialised"),
            )
        })
    });
}

criterion_group!(benches, position_step, attitude_step, estimate_update);
criterion_main!(benches);

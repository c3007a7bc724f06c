//! The paper's Table I, reproduced: computation time per control loop of the proposed
//! decoupled adaptive/robust controller against the coupled approach of refs. [13], [14]
//! (a controller that evaluates the full 8-DoF model M(q), C(q,q̇)q̇, G(q) of eq. (2)–(3)
//! every tick: `osprey_sitl::computed_torque`, which flies the fast SITL in its tests).
//!
//! * decoupled: one step of the adaptive position law (20), (23), (27), (30) and one of the
//!   adaptive attitude law (24)–(26), (28)–(29), (31) — thrust + body torque, as in the paper;
//! * coupled: one computed-torque step — M(q) (8×8), C(q,ν)ν, G(q), τ = M ν̇_d + Cν + G,
//!   thrust vector and attitude setpoint (thrust + body torque + joint torques).
//!
//! Both are timed in the same process, interleaved (A-block, B-block, A-block, … so that the
//! other builds sharing this machine load both equally), then by criterion; the table prints
//! the medians and the ratio beside the paper's. `cargo bench -p osprey-sitl --bench table1`.

use std::hint::black_box;
use std::time::Instant;

use criterion::Criterion;
use nalgebra::{UnitQuaternion, Vector3};
use osprey::config::{Config, PositionConfig};
use osprey::control::VehicleState;
use osprey::control::attitude::{AttitudeGains, AttitudeLaw, AttitudeSetpoint};
use osprey::control::controller::PositionController;
use osprey::control::position::{PositionLaw, PositionSetpoint};
use osprey_sitl::computed_torque::{ComputedTorque, ComputedTorqueConfig};
use osprey_sitl::plant::{ARM_DOWN_RAD, VehicleParams};

/// Table I of the paper: seconds per control loop.
const PAPER_PROPOSED_S: f64 = 0.0059;
const PAPER_REF13_S: f64 = 0.1174;
const PAPER_REF14_S: f64 = 0.0206;

const DT_S: f64 = 1.0 / 120.0;

fn sp() -> PositionSetpoint {
    PositionSetpoint {
        pos_w_m: Vector3::new(0.5, -0.2, 1.0),
        vel_w_m_s: Vector3::new(0.3, 0.1, 0.0),
        acc_w_m_s2: Vector3::new(-0.2, 0.4, 0.0),
        yaw_rad: 0.3,
    }
}

/// The k-th input: a small wobble so nothing is constant-folded and the estimates move.
fn state(k: u32) -> VehicleState {
    let w = f64::from(k % 64) * 1e-4;
    VehicleState {
        pos_w_m: Vector3::new(0.48 + w, -0.21, 0.99),
        vel_w_m_s: Vector3::new(0.28, 0.12 - w, 0.01),
        att_w_flu: UnitQuaternion::from_euler_angles(0.02, -0.03 + w, 0.3),
        rate_b_rad_s: Vector3::new(0.1, -0.2 + w, 0.05),
    }
}

struct Decoupled {
    pos: PositionLaw,
    att: AttitudeLaw,
}

impl Decoupled {
    fn new() -> Self {
        Self {
            pos: PositionLaw::new(&PositionConfig::default()).expect("default gains"),
            att: AttitudeLaw::new(&AttitudeGains::default()).expect("paper gains"),
        }
    }

    // Not inlined: callgrind counts instructions per call of these two functions
    // (`--toggle-collect`), a load-independent measure on a shared machine.
    #[inline(never)]
    fn tick(&mut self, k: u32, sp: &PositionSetpoint) -> f64 {
        let s = state(k);
        let p = self.pos.update(&s, sp, DT_S).expect("position law");
        let a = self
            .att
            .update(
                &s.att_w_flu,
                &s.rate_b_rad_s,
                &AttitudeSetpoint::hold(&p.att_w_flu),
                DT_S,
            )
            .expect("attitude law");
        p.thrust_n + black_box(a).torque_b_n_m.x
    }
}

fn coupled() -> ComputedTorque {
    // The arm swinging as in the paper's Sec. IV-A (η1d = 4.71 + 0.0175 t, η2d = 0.0175 t).
    ComputedTorque::new(
        &VehicleParams::default(),
        ComputedTorqueConfig::from_config(&Config::default()),
        std::sync::Arc::new(|t| ([ARM_DOWN_RAD + 0.0175 * t, 0.0175 * t], [0.0175, 0.0175])),
    )
    .expect("computed torque")
}

#[inline(never)]
fn ct_tick(ct: &mut ComputedTorque, k: u32, sp: &PositionSetpoint) -> f64 {
    let out = ct.update(&state(k), sp, DT_S).expect("computed torque");
    out.thrust_n + ct.last_torques().map_or(0.0, |(t, _)| t.x)
}

/// Interleaved blocks: per-call mean of each block, `rounds` blocks of each.
fn interleaved(rounds: usize, per_block: u32) -> (Vec<f64>, Vec<f64>) {
    let sp = sp();
    let mut d = Decoupled::new();
    let mut ct = coupled();
    let (mut a, mut b) = (Vec::with_capacity(rounds), Vec::with_capacity(rounds));
    let mut k = 0u32;
    for _ in 0..rounds {
        let t0 = Instant::now();
        for _ in 0..per_block {
            k = k.wrapping_add(1);
            black_box(d.tick(black_box(k), &sp));
        }
        a.push(t0.elapsed().as_secs_f64() / f64::from(per_block));
        let t0 = Instant::now();
        for _ in 0..per_block {
            k = k.wrapping_add(1);
            black_box(ct_tick(&mut ct, black_box(k), &sp));
        }
        b.push(t0.elapsed().as_secs_f64() / f64::from(per_block));
    }
    (a, b)
}

fn quantile(v: &mut [f64], q: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    let i = ((v.len() - 1) as f64 * q).round() as usize;
    v[i.min(v.len() - 1)]
}

fn criterion_runs(c: &mut Criterion) {
    let sp = sp();
    let mut g = c.benchmark_group("table1");
    let mut d = Decoupled::new();
    let mut k = 0u32;
    g.bench_function("decoupled_adaptive_robust_tick", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            d.tick(black_box(k), &sp)
        })
    });
    let mut ct = coupled();
    g.bench_function("coupled_computed_torque_8dof_tick", |b| {
        b.iter(|| {
            k = k.wrapping_add(1);
            ct_tick(&mut ct, black_box(k), &sp)
        })
    });
    g.finish();
}

fn main() {
    let mut c = Criterion::default().configure_from_args();
    criterion_runs(&mut c);
    c.final_summary();

    // `cargo test --benches` / criterion's --test: one quick pass only.
    let quick = std::env::args().any(|a| a == "--test");
    let (rounds, per_block) = if quick { (4, 100) } else { (400, 2000) };
    let (mut a, mut b) = interleaved(rounds, per_block);
    let (a50, b50) = (quantile(&mut a, 0.5), quantile(&mut b, 0.5));
    let (a99, b99) = (quantile(&mut a, 0.99), quantile(&mut b, 0.99));
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!();
    println!(
        "Table I — computation time per control loop ({rounds} interleaved blocks of {per_block} ticks each; load {})",
        load.split_whitespace()
            .take(3)
            .collect::<Vec<_>>()
            .join(" ")
    );
    println!(
        "{:<44} {:>12} {:>8} {:>14} {:>14} {:>8}",
        "controller", "paper (s)", "ratio", "median (µs)", "p99 block (µs)", "ratio"
    );
    println!(
        "{:<44} {:>12.4} {:>7.1}× {:>14.3} {:>14.3} {:>7.1}×",
        "proposed: decoupled adaptive/robust",
        PAPER_PROPOSED_S,
        1.0,
        a50 * 1e6,
        a99 * 1e6,
        1.0
    );
    for (name, paper) in [
        ("coupled [13]: full M, C, G every tick", PAPER_REF13_S),
        ("coupled [14]: full M, C, G every tick", PAPER_REF14_S),
    ] {
        println!(
            "{:<44} {:>12.4} {:>7.1}× {:>14.3} {:>14.3} {:>7.1}×",
            name,
            paper,
            paper / PAPER_PROPOSED_S,
            b50 * 1e6,
            b99 * 1e6,
            b50 / a50
        );
    }
    println!(
        "(both coupled rows are this project's computed-torque controller on the 8-DoF model; the paper's [13], [14] are two implementations of the same idea)"
    );
}

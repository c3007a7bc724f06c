//! Soak (issue 11): a long wire-mode flight in lockstep — hover at 1 m with the arm out —
//! under seeded random faults the flight should ride out (`FaultSchedule::random`: short
//! mocap dropouts, loss and latency bursts, gusts, thrust sags, payloads, brief servo
//! silences), checking that nothing lands it, the log holds every tick, no tick overran its
//! period, and memory stays flat (VmRSS / VmHWM of this process, sampled once a second).
//!
//! CI runs 60 s. The 30-minute soak:
//!
//! ```text
//! OSPREY_SOAK_S=1800 OSPREY_SOAK_SEED=1 cargo test -p osprey-sitl --all-features --test it \
//!     wire_soak::soak_long -- --ignored --nocapture --test-threads 1
//! ```

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use osprey::config::Config;
use osprey_sitl::fast::Scenario;
use osprey_sitl::wire::{self, WireOptions};
use osprey_sitl::world::faults::FaultSchedule;

/// (VmRSS, VmHWM) of this process, KiB.
fn memory_kib() -> (u64, u64) {
    let s = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let field = |k: &str| {
        s.lines()
            .find(|l| l.starts_with(k))
            .and_then(|l| l.split_whitespace().nth(1))
            .and_then(|v| v.parse().ok())
            .unwrap_or(0)
    };
    (field("VmRSS:"), field("VmHWM:"))
}

struct Soak {
    wall_s: f64,
    sim_s: f64,
    ticks: u64,
    logged: u64,
    overruns: u64,
    compute_max_us: f64,
    faults: usize,
    failsafes: Vec<String>,
    /// (wall s, VmRSS KiB, VmHWM KiB), once a second.
    memory: Vec<(f64, u64, u64)>,
}

fn soak(duration_s: f64, seed: u64) -> Soak {
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = format!("soak-{duration_s:.0}s");
    s.duration_s = duration_s;
    s.payload.clear();
    // Faults from 8 s (after the take-off) until 3 s before the mission lands.
    let faults = FaultSchedule::random(seed, 8.0, duration_s - 3.0, 20.0);
    let schedule = faults.clone();
    let n_faults = faults.faults.len();
    let dir = std::env::temp_dir().join(format!("osprey-soak-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);

    let stop = Arc::new(AtomicBool::new(false));
    let started = Instant::now();
    let sampler = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut v = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                let (rss, hwm) = memory_kib();
                v.push((started.elapsed().as_secs_f64(), rss, hwm));
                std::thread::sleep(Duration::from_millis(1000));
            }
            v
        })
    };
    let f = wire::run(
        &s,
        &Config::default(),
        &WireOptions {
            log_dir: dir.clone(),
            seed: Some(seed),
            faults,
            // Memory then measures the flight code, not the test's own records.
            keep_trace: false,
            ..WireOptions::default()
        },
    )
    .unwrap();
    stop.store(true, Ordering::Relaxed);
    let memory = sampler.join().unwrap();
    let log = osprey::log::reader::read_file(&f.report.log_path).unwrap();
    assert!(log.is_complete(), "{}", log.describe());
    let period_us = 1e6 / 120.0;
    let r = &f.report;
    let out = Soak {
        wall_s: started.elapsed().as_secs_f64(),
        sim_s: f.card.sim_s,
        ticks: r.ticks,
        logged: log.count("/timing"),
        overruns: r.compute_us.iter().filter(|c| **c > period_us).count() as u64,
        compute_max_us: r.compute_us.iter().copied().fold(0.0, f64::max),
        faults: n_faults,
        failsafes: r.failsafes.clone(),
        memory,
    };
    assert!(!f.card.crashed);
    assert_eq!(r.final_phase, Some(osprey::runtime::mission::Phase::Done));
    for e in log
        .events
        .iter()
        .filter(|e| e.msg.name.starts_with("guard."))
    {
        let near: Vec<String> = schedule
            .faults
            .iter()
            .filter(|f| f.from_s <= e.msg.t_s + 0.5 && f.to_s >= e.msg.t_s - 30.0)
            .map(|f| format!("{} [{:.2}, {:.2})", f.kind.label(), f.from_s, f.to_s))
            .collect();
        eprintln!(
            "{:.3} s {}: {}  (faults: {near:?})",
            e.msg.t_s, e.msg.name, e.msg.message
        );
    }
    let said = |t: &str| log.events.iter().any(|e| e.msg.message.contains(t));
    assert!(
        said("mission complete"),
        "a guard ended the soak: {:?}",
        r.failsafes
    );
    assert_eq!(out.logged, out.ticks, "ticks in the log vs ticks run");
    assert_eq!(r.log.as_ref().map(|l| l.ticks_dropped), Some(0));
    let _ = std::fs::remove_dir_all(&dir);
    out
}

fn report(s: &Soak) {
    let first = s
        .memory
        .iter()
        .find(|m| m.0 >= s.wall_s * 0.1)
        .or(s.memory.first());
    let last = s.memory.last();
    eprintln!(
        "soak: {:.0} s simulated in {:.1} s wall; {} faults; {} ticks, {} logged; {} overruns \
         (> 8.33 ms), compute max {:.0} µs; failsafes {:?}; VmRSS {:?} → {:?} KiB, VmHWM {:?} → {:?} KiB",
        s.sim_s,
        s.wall_s,
        s.faults,
        s.ticks,
        s.logged,
        s.overruns,
        s.compute_max_us,
        s.failsafes,
        first.map(|m| m.1),
        last.map(|m| m.1),
        first.map(|m| m.2),
        last.map(|m| m.2),
    );
}

#[test]
fn given_a_60_s_hover_with_random_faults_then_it_flies_through_and_logs_every_tick() {
    let s = soak(60.0, 1);
    report(&s);
    assert!(s.faults >= 2, "{} faults", s.faults);
    assert!(s.ticks as f64 > 60.0 * 120.0 * 0.9);
}

#[test]
#[ignore = "30 minutes of simulated flight: run by hand (see the module docs)"]
fn soak_long() {
    let secs = std::env::var("OSPREY_SOAK_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1800.0);
    let seed = std::env::var("OSPREY_SOAK_SEED")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(1);
    let s = soak(secs, seed);
    report(&s);
    // Compute time is wall time here (receipt → outputs ready): on a shared 2-core machine a
    // tick now and then loses the CPU for a period or more. Allow 1 in 10⁴; report the count.
    assert!(
        (s.overruns as f64) < 1e-4 * s.ticks as f64,
        "{} of {} ticks over their period",
        s.overruns,
        s.ticks
    );
    // Flat memory: from 10 % into the run to its end, VmRSS grows by less than 16 MiB.
    let first = s.memory.iter().find(|m| m.0 >= s.wall_s * 0.1).unwrap();
    let last = s.memory.last().unwrap();
    assert!(
        last.1 < first.1 + 16 * 1024,
        "VmRSS {} → {} KiB",
        first.1,
        last.1
    );
}

//! `osprey fly --config FILE --mission FILE [--log-dir DIR] [--no-arm] [--controller NAME]
//! [--realtime-priority N]`: preflight, then fly the mission on the real vehicle
//! (`osprey::runtime::run::fly`); optionally under SCHED_FIFO with locked memory
//! (`cli::realtime`: a refusal is reported and the flight goes on at normal priority).
//! Ctrl-C / SIGTERM lands; a pilot mode change stops Osprey commanding.

use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;

use anyhow::Context;
use clap::Args;
use osprey::config::Config;
use osprey::control::registry;
use osprey::runtime::check::{CheckOptions, preflight};
use osprey::runtime::mission::{MissionFile, StopOutcome};
use osprey::runtime::run::{RunOptions, fly};
use osprey::time::MonotonicClock;

use super::{EXIT_RUNTIME, EXIT_USAGE};

#[derive(Debug, Args)]
pub struct FlyArgs {
    /// Vehicle config (e.g. hw/f450-xh430.toml).
    #[arg(long)]
    pub config: PathBuf,
    /// Mission file (e.g. hw/missions/hover.toml).
    #[arg(long)]
    pub mission: PathBuf,
    /// Where the flight log goes.
    #[arg(long, default_value = "flights")]
    pub log_dir: PathBuf,
    /// Fly without the arm (no servo bus).
    #[arg(long)]
    pub no_arm: bool,
    #[arg(long, default_value = registry::PRIMARY)]
    pub controller: String,
    /// Run under SCHED_FIFO at this priority (1-99) with memory locked (mlockall); if the
    /// system refuses, say why and fly at normal priority.
    #[arg(long, value_parser = clap::value_parser!(i32).range(1..=99))]
    pub realtime_priority: Option<i32>,
    #[command(flatten)]
    pub live: super::live::LiveArgs,
}

pub fn run(args: FlyArgs) -> anyhow::Result<ExitCode> {
    let cfg = Config::load(&args.config)?;
    let Ok(live) = args.live.checked() else {
        return Ok(ExitCode::from(EXIT_USAGE));
    };
    let mission = MissionFile::load(&args.mission)?;
    // The arm policy is checked before any device is touched: a bad model refuses the flight.
    if let Err(e) = osprey::runtime::policy_goals::load(&cfg) {
        eprintln!("error: {e}");
        eprintln!("error: not flying");
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    // …and so is the log directory: a full disk or an unwritable path refuses it too.
    if let Err(e) = osprey::log::check_room(&args.log_dir, osprey::log::ROOM_PROBE_BYTES) {
        eprintln!("error: {e}");
        eprintln!("error: not flying");
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    if let Some(priority) = args.realtime_priority {
        // Before preflight: the runtime's threads, spawned later, inherit the policy.
        let rt = super::realtime::apply(priority);
        if !rt.applied.is_empty() {
            eprintln!("realtime: {}", rt.applied.join(", "));
        }
        for r in &rt.refused {
            eprintln!("warning: {r}");
        }
        if !rt.refused.is_empty() {
            eprintln!("warning: continuing without it (normal scheduling)");
        }
    }
    let clock = Arc::new(MonotonicClock::new());
    let use_arm = !args.no_arm && mission.preflight.require_arm;
    let checks = preflight(
        &cfg,
        &CheckOptions {
            min_mocap_rate_hz: mission.preflight.min_mocap_rate_hz,
            mocap_window: std::time::Duration::from_secs_f64(
                mission.preflight.mocap_window_s.max(0.1),
            ),
            arm: use_arm,
            ..CheckOptions::default()
        },
        clock.clone(),
    );
    let failed: Vec<_> = checks.iter().filter(|l| !l.ok).collect();
    for l in &failed {
        eprintln!("FAIL {:<20} {}", l.name, l.detail);
    }
    if !failed.is_empty() {
        eprintln!(
            "error: preflight failed ({} check(s)): not flying",
            failed.len()
        );
        return Ok(ExitCode::from(EXIT_RUNTIME));
    }
    let name = mission.name.clone();
    let report = fly(
        &cfg,
        RunOptions {
            mission,
            scenario: name,
            mode: "real",
            log_dir: args.log_dir,
            clock,
            stop: super::signals::stop_flag(),
            use_arm,
            max_duration_s: None,
            natnet: Default::default(),
            controller: args.controller,
            wall_latency: false,
            on_tick: None,
            arm_cycle_wait: osprey::runtime::run::ARM_CYCLE_WAIT,
            keep_trace: false,
            start_delay: std::time::Duration::ZERO,
            live,
        },
    )
    .context("flight")?;
    println!(
        "log {}\nticks {} frames_rx {} setpoints_tx {} latency p50 {:.0} µs p99 {:.0} µs failsafes {:?}",
        report.log_path.display(),
        report.ticks,
        report.frames_rx,
        report.setpoints_tx,
        report.latency_p(50.0).unwrap_or(f64::NAN),
        report.latency_p(99.0).unwrap_or(f64::NAN),
        report.failsafes
    );
    print!(
        "{}",
        osprey::runtime::timing::latency_report(&report.latency_us)
    );
    if let Some(j) = osprey::runtime::timing::jitter(
        &report.rx_wall_s,
        &report.latency_us,
        osprey::runtime::pacer::tick_rate_hz(
            cfg.runtime.control_rate_hz,
            cfg.mocap.expected_rate_hz,
        ),
        1000.0,
    ) {
        print!("{}", osprey::runtime::timing::jitter_report(&j));
    }
    println!("{}", report.mocap_summary());
    for e in &report.errors {
        eprintln!("warning: {e}");
    }
    // An operator stop is never a clean exit: the mission did not finish. Say how it ended.
    if let Some(stop) = &report.stop {
        let by = super::signals::received().unwrap_or("the operator");
        match stop {
            StopOutcome::Disarmed => {
                eprintln!("error: flight stopped by {by}: landed and disarmed");
            }
            StopOutcome::Abandoned(why) => eprintln!("error: flight stopped by {by}: {why}"),
        }
        eprintln!("log {} (closed)", report.log_path.display());
        return Ok(ExitCode::from(EXIT_RUNTIME));
    }
    Ok(ExitCode::SUCCESS)
}

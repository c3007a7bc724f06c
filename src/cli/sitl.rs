//! `osprey sitl --fast --scenario NAME [--controller NAME] [--gains default|paper] [--compare]
//! [--json] [--seed S] [--attitude px4|adaptive] [--config FILE]`: fly a scenario in the
//! in-process simulator (`osprey_sitl::fast`) and print its scorecard (`osprey::scorecard`).
//!
//! `--compare` flies every other registered controller (`osprey::control::registry`) on the
//! same scenario and seed, in parallel, and adds their scorecards under `baselines`.
//! `--json` prints exactly one JSON object on stdout.
//!
//! Checks: the scenario's `[expect]` table and every `--expect KEY OP VALUE` are judged on
//! the flight's scorecard (`osprey::expect`), each verdict on stderr; exit 0 when all hold,
//! 1 when any fails (each named with its value and bound), 2 for a usage error. `--junit
//! FILE` writes them as JUnit XML, one test case per scenario × seed × check.
//!
//! Without `--fast`: the wire-mode SITL (`osprey_sitl::wire`): the companion runtime — the
//! `osprey fly` code path — against the emulated autopilot, Motive and servo bus over real
//! sockets and a pty, lockstep (or `--realtime`); the flight log goes to
//! `--log-dir/<UTC>-<scenario>.mcap`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use clap::Args;
use osprey::config::Config;
use osprey::control::registry;
use osprey::expect::{self, Expectation, FlightVerdicts};
use osprey::scorecard::Scorecard;
use osprey_sitl::computed_torque;
use osprey_sitl::fast::{self, FastError, GainSet, RunOptions, Scenario, ScenarioError};
use osprey_sitl::inner::AttitudePath;

use super::{EXIT_RUNTIME, EXIT_USAGE};

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct SitlArgs {
    #[command(subcommand)]
    pub command: Option<SitlCommand>,
    /// Run the fast in-process SITL (no sockets, faster than real time).
    #[arg(long)]
    pub fast: bool,
    /// A built-in scenario (paper-lemniscate, paper-minsnap, hover-payload-steps) or a .toml file.
    #[arg(long, default_value = "paper-lemniscate")]
    pub scenario: String,
    /// The position controller to fly (see `--list`; fast mode also flies `computed-torque`,
    /// the coupled full-model baseline of the paper's Table I).
    #[arg(long, default_value = registry::PRIMARY)]
    pub controller: String,
    /// Position-law gains of the adaptive controller: the project's defaults or the paper's.
    #[arg(long, default_value = "default", value_parser = ["default", "paper"])]
    pub gains: String,
    /// Also fly every other registered controller and report them under `baselines`.
    #[arg(long)]
    pub compare: bool,
    /// Print the scorecard as one JSON object.
    #[arg(long)]
    pub json: bool,
    /// Seed of the scenario's noise (default: the scenario's own).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Attitude law of the emulated autopilot (default: the scenario's, normally px4).
    #[arg(long, value_parser = ["px4", "adaptive"])]
    pub attitude: Option<String>,
    /// Companion config file (default: built-in defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Wire mode: pace the world on the wall clock instead of lockstep.
    #[arg(long)]
    pub realtime: bool,
    /// Wire mode: where the flight log goes.
    #[arg(long, default_value = "flights")]
    pub log_dir: PathBuf,
    /// Wire mode: the emulated Motive streams at this rate instead of the scenario's (120,
    /// 240, 360 Hz…); the companion still ticks at `runtime.control_rate_hz`.
    #[arg(long, value_name = "HZ")]
    pub mocap_rate: Option<f64>,
    /// Wire mode: every NatNet datagram is delivered twice (as to a multicast client that
    /// Motive also unicasts to).
    #[arg(long)]
    pub mocap_duplicates: bool,
    /// Wire mode, --realtime: the companion waits this long after connecting to Motive
    /// before its first tick, while the frames queue on its socket.
    #[arg(long, value_name = "S")]
    pub start_delay_s: Option<f64>,
    /// Wire mode, --realtime: starve the companion of CPU: `quota:F` (a cgroup CPU quota
    /// of F of one core, needs root) or `busy:N` (one core shared with N busy threads).
    #[arg(long, value_name = "quota:F|busy:N", value_parser = parse_starve)]
    pub starve: Option<osprey_sitl::starve::Starve>,
    /// Wire mode: the autopilot flown. `px4` or `ardupilot`: the emulator's personality
    /// (default: the config's `autopilot.profile`); the companion's profile follows it, so
    /// the same config and mission fly either. `px4-sitl:PATH`: real PX4 SITL firmware
    /// (PATH to its `bin/px4`, see sitl/firmware/README.md) flying the same plant, lockstep.
    #[arg(long, value_name = "px4|ardupilot|px4-sitl:PATH|ardupilot-sitl:PATH")]
    pub autopilot: Option<String>,
    /// A pass/fail check on the flight's scorecard, KEY OP VALUE with OP one of <= < >= >
    /// == != (e.g. 'pos_rms_m<=0.03', 'failsafes==none'); repeatable, judged with the
    /// scenario's [expect] table. Exit 1 if any fails.
    #[arg(long = "expect", value_name = "KEY OP VALUE")]
    pub expect: Vec<String>,
    /// Leave the scenario's [expect] table out (the --expect checks still count): to fly a
    /// controller or gain set the table was not written for and report whatever it scores.
    #[arg(long)]
    pub no_expect: bool,
    /// Write the checks' verdicts as JUnit XML (one test case per scenario × seed × check).
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
    /// Fly a suite: a TOML file `scenarios = [...]` (built-in names or paths relative to
    /// it) or a directory of scenario files, each for every seed of --seeds, in parallel;
    /// prints mean / p95 / worst per scenario and key and the failed checks, writes
    /// suite.json and suite.csv into --log-dir.
    #[arg(long, value_name = "FILE|DIR")]
    pub suite: Option<PathBuf>,
    /// With --suite: the seeds, A..B inclusive (default: each scenario's own).
    #[arg(long, value_name = "A..B")]
    pub seeds: Option<String>,
    /// With --suite: flights at once (default: one per core; one with real firmware).
    #[arg(long, value_name = "J")]
    pub jobs: Option<usize>,
    /// With --suite: fly only shard I of N (the suite's flights round-robin, so a CI matrix
    /// or a job array runs one shard per job); `osprey sitl merge` then combines the
    /// shards' --log-dir directories into exactly the unsharded run's summary.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// List the built-in scenarios and registered controllers, and exit.
    #[arg(long)]
    pub list: bool,
    #[command(flatten)]
    pub live: super::live::LiveArgs,
}

#[derive(Debug, clap::Subcommand)]
pub enum SitlCommand {
    /// Combine the shards of a suite (`osprey sitl --suite … --shard I/N`, each with its own
    /// --log-dir) into the whole suite's suite.json, suite.csv and flights.json — the same
    /// summary the unsharded run writes — and --junit; exit 1 if a check failed, 2 if the
    /// shards are not all the shards of one suite.
    Merge(MergeArgs),
}

#[derive(Debug, Args)]
pub struct MergeArgs {
    /// The shards' --log-dir directories (or their flights.json files).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    /// Where the merged suite.json, suite.csv and flights.json go.
    #[arg(long, default_value = "flights")]
    pub log_dir: PathBuf,
    /// Print suite.json instead of the table.
    #[arg(long)]
    pub json: bool,
    /// Write every flight's checks as JUnit XML.
    #[arg(long, value_name = "FILE")]
    pub junit: Option<PathBuf>,
}

/// The command line's `--expect`s, or the usage error that names the bad one.
fn parse_expects(args: &SitlArgs) -> Result<Vec<Expectation>, String> {
    args.expect
        .iter()
        .map(|s| Expectation::parse(s).map_err(|e| e.to_string()))
        .collect()
}

/// Judge the flight: the scenario's `[expect]` and the command line's checks, each verdict on
/// stderr, the JUnit file if asked; exit 1 if any failed.
fn judge(
    scenario: &Scenario,
    extra: &[Expectation],
    card: &Scorecard,
    args: &SitlArgs,
) -> anyhow::Result<ExitCode> {
    let junit = args.junit.as_deref();
    let mut checks = if args.no_expect {
        Vec::new()
    } else {
        scenario.expectations()
    };
    checks.extend(extra.iter().cloned());
    let verdicts = expect::check_all(&checks, card);
    for v in &verdicts {
        eprintln!("expect: {v}");
    }
    let failed = verdicts.iter().filter(|v| !v.passed).count();
    if !verdicts.is_empty() {
        eprintln!(
            "expect: {} of {} checks hold{}",
            verdicts.len() - failed,
            verdicts.len(),
            if failed > 0 { "; FAILED" } else { "" }
        );
    }
    if let Some(path) = junit {
        let xml = expect::junit_xml(
            "osprey sitl",
            &[FlightVerdicts {
                scenario: card.scenario.clone(),
                seed: card.seed,
                wall_s: card.wall_s,
                verdicts,
            }],
        );
        std::fs::write(path, xml)
            .map_err(|e| anyhow::anyhow!("cannot write the JUnit file {}: {e}", path.display()))?;
        eprintln!("junit: {}", path.display());
    }
    Ok(if failed > 0 {
        ExitCode::from(EXIT_RUNTIME)
    } else {
        ExitCode::SUCCESS
    })
}

fn parse_starve(s: &str) -> Result<osprey_sitl::starve::Starve, String> {
    use osprey_sitl::starve::Starve;
    match s.split_once(':') {
        Some(("quota", f)) => match f.parse::<f64>() {
            Ok(fraction) if fraction > 0.0 && fraction <= 1.0 => Ok(Starve::Quota { fraction }),
            _ => Err(format!(
                "quota:{f}: the fraction of a core must be in (0, 1]"
            )),
        },
        Some(("busy", n)) => n
            .parse::<usize>()
            .map(|threads| Starve::BusyNeighbours { threads })
            .map_err(|_| format!("busy:{n}: the number of busy threads must be a whole number")),
        _ => Err(format!("{s:?}: expected quota:F (0 < F ≤ 1) or busy:N")),
    }
}

pub fn run(args: SitlArgs) -> anyhow::Result<ExitCode> {
    if let Some(SitlCommand::Merge(m)) = &args.command {
        return merge(m);
    }
    if args.shard.is_some() && args.suite.is_none() {
        eprintln!("error: --shard splits a suite: it needs --suite");
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    if args.live.live.is_some() && args.suite.is_some() {
        eprintln!("error: --live serves one flight: fly the scenario alone, without --suite");
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    if args.list {
        println!("scenarios:");
        for (name, _) in fast::scenario::BUILTIN {
            let desc = Scenario::load(name)
                .map(|s| s.description)
                .unwrap_or_default();
            println!("  {name:<22} {desc}");
        }
        println!(
            "controllers: {} (fast mode also: {})",
            registry::names().join(", "),
            computed_torque::NAME
        );
        return Ok(ExitCode::SUCCESS);
    }
    let base = match &args.config {
        Some(p) => Config::load(p)?,
        None => Config::default(),
    };
    // A configured arm policy must load before anything flies: say what to run.
    if let Err(e) = osprey::runtime::policy_goals::load(&base) {
        eprintln!("error: {e}");
        let path = osprey::runtime::policy_goals::configured_paths(&base)
            .map(|(onnx, _)| onnx)
            .unwrap_or_default();
        eprintln!(
            "hint: {}",
            osprey::runtime::policy_goals::PolicyGoals::model_path_hint(&path)
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let extra = match parse_expects(&args) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("error: --expect {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    if let Some(suite) = &args.suite {
        return run_suite(&args, &base, &extra, suite);
    }
    if !args.fast {
        return wire(&args, &base, &extra);
    }
    if args.autopilot.is_some() {
        eprintln!(
            "error: --autopilot is a wire-mode option: the fast SITL flies its own in-process \
             inner loop (drop --fast)"
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    if args.live.live.is_some() {
        eprintln!(
            "error: --live is a wire-mode option: the fast SITL writes no flight log to serve \
             (drop --fast)"
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let gains: GainSet = args.gains.parse().map_err(anyhow::Error::msg)?;
    let attitude = match args.attitude.as_deref() {
        Some("adaptive") => Some(AttitudePath::Adaptive),
        Some(_) => Some(AttitudePath::Px4),
        None => None,
    };
    let opts = RunOptions {
        seed: args.seed,
        attitude,
        gains,
        ..RunOptions::default()
    };
    let started = Instant::now();
    let scenario = match Scenario::load(&args.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    let result = Ok::<_, FastError>(&scenario).and_then(|s| {
        let cfg = fast::companion_config(s, &base, gains)?;
        if args.controller == computed_torque::NAME {
            // The coupled baseline of Table I needs the scenario's model and arm
            // reference, so it is built here rather than from the registry.
            let ct = computed_torque::for_scenario(s, &cfg)?;
            let main = fast::run(s, &cfg, Box::new(ct), &opts)?;
            let others = if args.compare {
                let (a, mut rest) = fast::run_compare(s, &cfg, registry::PRIMARY, true, &opts)?;
                rest.insert(0, a);
                rest
            } else {
                Vec::new()
            };
            return Ok((main, others));
        }
        fast::run_compare(s, &cfg, &args.controller, args.compare, &opts)
    });
    let (main, others) = match result {
        Ok(r) => r,
        Err(e) if is_usage(&e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
        Err(e) => return Err(e.into()),
    };
    let wall = started.elapsed().as_secs_f64();
    if args.json {
        println!("{}", serde_json::to_string(&main.card)?);
    } else {
        let mut cards = vec![&main.card];
        cards.extend(others.iter().map(|f| &f.card));
        print!("{}", table(&cards));
        println!(
            "{} flight(s) of {:.0} s simulated in {:.2} s wall",
            cards.len(),
            main.card.sim_s,
            wall
        );
    }
    judge(&scenario, &extra, &main.card, &args)
}

fn is_usage(e: &FastError) -> bool {
    matches!(
        e,
        FastError::Scenario(
            ScenarioError::Unknown { .. }
                | ScenarioError::Parse { .. }
                | ScenarioError::Invalid { .. }
                | ScenarioError::Read { .. }
                | ScenarioError::UnknownVehicle { .. }
        ) | FastError::Config { .. }
            | FastError::Controller(registry::RegistryError::Unknown { .. })
    )
}

/// The scorecards side by side: one row per key, one column per controller.
fn table(cards: &[&Scorecard]) -> String {
    let rows: Vec<Vec<(&str, String)>> = cards.iter().map(|c| c.rows()).collect();
    let Some(first) = rows.first() else {
        return String::new();
    };
    let mut out = String::new();
    for (i, (key, _)) in first.iter().enumerate() {
        out.push_str(&format!("{key:<20}"));
        for r in &rows {
            let v = r.get(i).map_or("-", |(_, v)| v.as_str());
            out.push_str(&format!(" {v:>16}"));
        }
        out.push('\n');
    }
    out
}

/// `--autopilot` of `osprey sitl` and `osprey tune`: `px4` / `ardupilot` (the emulator's
/// personality) or `px4-sitl:PATH` / `ardupilot-sitl:PATH` (real firmware).
pub(crate) fn parse_autopilot(
    s: &str,
) -> Result<
    (
        Option<osprey_sitl::fc::Personality>,
        Option<osprey_sitl::firmware::FirmwareSpec>,
    ),
    String,
> {
    use osprey_sitl::fc::Personality;
    match s {
        "px4" => Ok((Some(Personality::Px4), None)),
        "ardupilot" => Ok((Some(Personality::Ardupilot), None)),
        other if other.contains(':') => other.parse().map(|spec| (None, Some(spec))),
        other => Err(format!(
            "{other:?}: expected px4, ardupilot (the emulator), px4-sitl:PATH or \
             ardupilot-sitl:PATH (real firmware)"
        )),
    }
}

/// `--autopilot` read, or `None` after saying why it is a usage error.
fn autopilot_choice(
    args: &SitlArgs,
) -> Option<(
    Option<osprey_sitl::fc::Personality>,
    Option<osprey_sitl::firmware::FirmwareSpec>,
)> {
    match args.autopilot.as_deref().map(parse_autopilot) {
        None => Some((None, None)),
        Some(Ok(choice)) => Some(choice),
        Some(Err(e)) => {
            eprintln!("error: --autopilot {e}");
            None
        }
    }
}

fn wire(args: &SitlArgs, base: &Config, extra: &[Expectation]) -> anyhow::Result<ExitCode> {
    use osprey_sitl::wire::{self, WireError, WireOptions};
    use osprey_sitl::world::Pacing;
    let Ok(live) = args.live.checked() else {
        return Ok(ExitCode::from(EXIT_USAGE));
    };
    if args.compare || args.attitude.is_some() {
        eprintln!("error: --compare and --attitude are fast-mode options (add --fast)");
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let gains: GainSet = args.gains.parse().map_err(anyhow::Error::msg)?;
    let Some((personality, firmware)) = autopilot_choice(args) else {
        return Ok(ExitCode::from(EXIT_USAGE));
    };
    if firmware.is_some() && args.realtime {
        eprintln!(
            "error: real firmware flies lockstep (its clock is the simulator's): drop --realtime"
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let scenario = match Scenario::load(&args.scenario) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    if let Err(e) = registry::build(&args.controller, base) {
        eprintln!("error: {e}");
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let opts = WireOptions {
        seed: args.seed,
        gains,
        controller: args.controller.clone(),
        pacing: if args.realtime {
            Pacing::Realtime
        } else {
            Pacing::Lockstep
        },
        log_dir: args.log_dir.clone(),
        stop: super::signals::stop_flag(),
        mocap_rate_hz: args.mocap_rate,
        mocap_duplicates: args.mocap_duplicates,
        start_delay: std::time::Duration::from_secs_f64(args.start_delay_s.unwrap_or(0.0).max(0.0)),
        starve: args.starve,
        personality,
        firmware,
        live,
        ..WireOptions::default()
    };
    if !args.realtime && (args.starve.is_some() || args.start_delay_s.is_some()) {
        eprintln!("error: --starve and --start-delay-s are real-time faults: add --realtime");
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let f = match wire::run(&scenario, base, &opts) {
        Ok(f) => f,
        Err(WireError::Fast(e)) if is_usage(&e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
        Err(e) => return Err(e.into()),
    };
    // The loop's timing over the whole flight (stderr with --json: stdout is one object).
    let mut timing = osprey::runtime::timing::latency_report(&f.report.latency_us);
    if args.realtime {
        if let Some(j) = osprey::runtime::timing::jitter(
            &f.report.rx_wall_s,
            &f.report.latency_us,
            osprey::runtime::pacer::tick_rate_hz(
                base.runtime.control_rate_hz,
                scenario.mocap.rate_hz,
            ),
            1000.0,
        ) {
            timing.push_str(&osprey::runtime::timing::jitter_report(&j));
        }
        timing.push_str(&format!(
            "world: {} of {} frames published more than one period late; fell behind the \
             wall clock {} times ({:.2} s dropped: host paused or overloaded)\n",
            f.world_late_frames, f.world_frames, f.world_fell_behind, f.world_dropped_s
        ));
    }
    timing.push_str(&f.report.mocap_summary());
    timing.push('\n');
    if args.json {
        println!("{}", serde_json::to_string(&f.card)?);
        eprint!("{timing}");
    } else {
        print!("{}", table(&[&f.card]));
        print!("{timing}");
        println!(
            "wire: {:.0} s simulated in {:.2} s wall; log {}",
            f.card.sim_s,
            f.card.wall_s,
            f.report.log_path.display()
        );
        if let Some(u) = &f.autopilot_log {
            eprintln!(
                "autopilot log (the emulated autopilot's own): {}; osprey review {} --autopilot-log {}",
                u.display(),
                f.report.log_path.display(),
                u.display()
            );
        }
    }
    for e in &f.report.errors {
        eprintln!("warning: {e}");
    }
    eprintln!("log: {}", f.report.log_path.display());
    judge(&scenario, extra, &f.card, args)
}

/// `--suite`: every scenario × seed, `--jobs` at once, fast or wire; the summary table on
/// stdout (or suite.json with `--json`), suite.json and suite.csv in `--log-dir`, the JUnit
/// file if asked; exit 1 if any check failed.
fn run_suite(
    args: &SitlArgs,
    base: &Config,
    extra: &[Expectation],
    path: &Path,
) -> anyhow::Result<ExitCode> {
    use osprey_sitl::suite;
    use rayon::prelude::*;
    if args.compare || args.autopilot.is_some() && args.fast {
        eprintln!(
            "error: --suite flies one controller per flight: drop --compare (and --autopilot with --fast)"
        );
        return Ok(ExitCode::from(EXIT_USAGE));
    }
    let scenarios = match suite::load(path) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    let seeds = match args.seeds.as_deref().map(suite::parse_seeds) {
        None => None,
        Some(Ok(s)) => Some(s),
        Some(Err(e)) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    let shard = match args.shard.as_deref().map(suite::Shard::parse) {
        None => suite::Shard::WHOLE,
        Some(Ok(s)) => s,
        Some(Err(e)) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    let gains: GainSet = args.gains.parse().map_err(anyhow::Error::msg)?;
    let Some((personality, firmware)) = autopilot_choice(args) else {
        return Ok(ExitCode::from(EXIT_USAGE));
    };
    let plan_list: Vec<(usize, u64)> = scenarios
        .iter()
        .enumerate()
        .flat_map(|(i, s)| {
            seeds
                .clone()
                .unwrap_or_else(|| vec![s.seed])
                .into_iter()
                .map(move |seed| (i, seed))
        })
        .collect();
    // Everything that decides what is flown and judged, so that `merge` can tell the shards
    // of one plan from a mix of runs.
    let how = format!(
        "fast={} controller={} gains={} autopilot={:?} config={base:?}",
        args.fast, args.controller, args.gains, args.autopilot
    );
    let plan = suite::plan_id(
        &how,
        &plan_list
            .iter()
            .map(|&(i, seed)| (&scenarios[i], seed))
            .collect::<Vec<_>>(),
        extra,
    );
    let jobs_list = shard.pick(&plan_list);
    let total = jobs_list.len();
    // Real firmware flies one instance at a time unless --jobs says otherwise (as `osprey
    // tune`): its simulator ports are fixed.
    let jobs = args
        .jobs
        .unwrap_or_else(|| {
            if firmware.is_some() {
                1
            } else {
                std::thread::available_parallelism().map_or(1, |n| n.get())
            }
        })
        .max(1);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(jobs).build()?;
    let bar = super::flights_bar(total);
    let started = Instant::now();
    std::fs::create_dir_all(&args.log_dir)?;
    let fly = |i: usize, seed: u64| -> anyhow::Result<Scorecard> {
        let s = &scenarios[i];
        if args.fast {
            let cfg = fast::companion_config(s, base, gains)?;
            let opts = RunOptions {
                seed: Some(seed),
                gains,
                ..RunOptions::default()
            };
            Ok(fast::run_named(s, &cfg, &args.controller, &opts)?.card)
        } else {
            use osprey_sitl::wire::{self, WireOptions};
            let opts = WireOptions {
                seed: Some(seed),
                gains,
                controller: args.controller.clone(),
                log_dir: args.log_dir.join(format!("{}-seed{seed}", s.name)),
                stop: super::signals::stop_flag(),
                personality,
                firmware: firmware.clone(),
                ..WireOptions::default()
            };
            Ok(wire::run(s, base, &opts)?.card)
        }
    };
    let results: Vec<anyhow::Result<suite::SuiteFlight>> = pool.install(|| {
        jobs_list
            .par_iter()
            .map(|&(i, seed)| {
                let r = fly(i, seed).map(|card| suite::judge(&scenarios[i], extra, card));
                bar.inc(1);
                r
            })
            .collect()
    });
    bar.finish_and_clear();
    let mut flights = Vec::with_capacity(total);
    for r in results {
        flights.push(r?);
    }
    eprintln!(
        "suite: {total} flights{} on {jobs} jobs in {:.1} s wall",
        if shard == suite::Shard::WHOLE {
            String::new()
        } else {
            format!(" (shard {shard} of {} flights)", plan_list.len())
        },
        started.elapsed().as_secs_f64(),
    );
    let record = suite::ShardRecord {
        format: 1,
        plan,
        planned: plan_list.len(),
        shard,
        flights,
    };
    report_suite(&args.log_dir, args.json, args.junit.as_deref(), record)
}

/// Summarise a suite's (or a shard's) flights: suite.json, suite.csv and flights.json in
/// `log_dir`, the table (or suite.json) on stdout, the JUnit file if asked; exit 1 if any
/// check failed.
fn report_suite(
    log_dir: &Path,
    json_out: bool,
    junit: Option<&Path>,
    mut record: osprey_sitl::suite::ShardRecord,
) -> anyhow::Result<ExitCode> {
    use osprey_sitl::suite;
    let summary = suite::summarise(&mut record.flights);
    std::fs::create_dir_all(log_dir)?;
    let json = serde_json::to_string_pretty(&summary)? + "\n";
    let jpath = log_dir.join("suite.json");
    let cpath = log_dir.join("suite.csv");
    let fpath = log_dir.join(suite::FLIGHTS_FILE);
    std::fs::write(&jpath, &json)?;
    std::fs::write(&cpath, suite::csv(&summary))?;
    std::fs::write(&fpath, serde_json::to_string(&record)? + "\n")?;
    if json_out {
        print!("{json}");
    } else {
        if record.shard != suite::Shard::WHOLE {
            println!(
                "shard {} of a {}-flight suite (merge the shards for the whole):",
                record.shard, record.planned
            );
        }
        print!("{}", suite::table(&summary));
    }
    eprintln!(
        "suite: {}, {} and {}",
        jpath.display(),
        cpath.display(),
        fpath.display()
    );
    if let Some(j) = junit {
        std::fs::write(j, suite::junit(&record.flights))
            .map_err(|e| anyhow::anyhow!("cannot write the JUnit file {}: {e}", j.display()))?;
        eprintln!("junit: {}", j.display());
    }
    Ok(if summary.failed_flights > 0 {
        ExitCode::from(EXIT_RUNTIME)
    } else {
        ExitCode::SUCCESS
    })
}

/// `osprey sitl merge DIR…`: the shards' flights.json, checked to be every shard of one
/// plan, reported as the unsharded run reports.
fn merge(m: &MergeArgs) -> anyhow::Result<ExitCode> {
    use osprey_sitl::suite;
    let records = match m
        .dirs
        .iter()
        .map(|d| suite::read_record(d))
        .collect::<Result<Vec<_>, _>>()
    {
        Ok(r) => r,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    let flights = match suite::merge(&records) {
        Ok(f) => f,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    let (plan, planned) = records
        .first()
        .map(|(_, r)| (r.plan.clone(), r.planned))
        .unwrap_or_default();
    eprintln!("merge: {} shards, {} flights", records.len(), flights.len());
    let record = suite::ShardRecord {
        format: 1,
        plan,
        planned,
        shard: suite::Shard::WHOLE,
        flights,
    };
    report_suite(&m.log_dir, m.json, m.junit.as_deref(), record)
}

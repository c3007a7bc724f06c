//! `osprey tune [--from-log FLIGHT.mcap] [--config FILE] [--mass-kg M] [--quick]
//! [--duration-s S] [--out-dir DIR] [--jobs N] [--top N] [--autopilot AUTOPILOT]`: sweep the mass projection bounds
//! and the adaptive/robust gains in the fast SITL (`osprey_sitl::tune`, whose docs define the
//! sweep and the cost), print the ranking, the comparison with the paper's [0.8, 1.8] kg and a
//! config snippet; write `tune.csv` and `tune-heatmap.svg` to `--out-dir`.
//!
//! The centre of the sweep: the vehicle's empty mass (from `--from-log`'s identification,
//! else `--mass-kg`, else the simulated vehicle's) and the gains of `--config` (else the
//! log's config, else the defaults); with `--from-log`, ρm and ε come from the log's config
//! and d from the disturbance level the flight's robust term estimated. The simulated
//! vehicle flies the centre mass.
//!
//! `--autopilot` flies every case in the wire SITL against that autopilot instead of the
//! fast SITL's emulated inner loop: `px4` / `ardupilot` (the emulator) or `px4-sitl:PATH` /
//! `ardupilot-sitl:PATH` (real firmware), so the gains are tuned on the inner loop the
//! vehicle really has. Every flight's log goes to `--out-dir`/flights.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use osprey::config::Config;
use osprey_sitl::tune::{self, Centre, Report, SettingScore, SweepSpec, identify};

use super::EXIT_USAGE;

#[derive(Debug, Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct TuneArgs {
    #[command(subcommand)]
    pub command: Option<TuneCommand>,
    #[command(flatten)]
    pub sweep: SweepArgs,
    /// Fly only shard I of N of one stage (round-robin over its flights) and write
    /// tune-part.json to --out-dir, for `osprey tune merge`. Stage 1 (the bounds grid)
    /// without --stage1.
    #[arg(long, value_name = "I/N")]
    pub shard: Option<String>,
    /// With --shard: fly stage 2 (the gains at stage 1's best bounds), planned from this
    /// merged stage 1 (`osprey tune merge` of the stage-1 shards writes it).
    #[arg(long, value_name = "tune-stage1.json", requires = "shard")]
    pub stage1: Option<PathBuf>,
}

#[derive(Debug, clap::Subcommand)]
pub enum TuneCommand {
    /// Combine every shard of one stage (`osprey tune --shard I/N`, each with its own
    /// --out-dir), given the options they flew with: stage 1's shards into
    /// --out-dir/tune-stage1.json (then fly stage 2's shards with --stage1 FILE), stage 2's
    /// into tune.csv, tune-heatmap.svg and the summary — the unsharded sweep's, byte for byte
    /// in the CSV. Exit 2 if the parts are not every shard of one stage of that sweep.
    Merge(TuneMergeArgs),
}

#[derive(Debug, Args)]
pub struct TuneMergeArgs {
    /// The shards' --out-dir directories (or their tune-part.json files).
    #[arg(required = true, value_name = "DIR")]
    pub dirs: Vec<PathBuf>,
    #[command(flatten)]
    pub sweep: SweepArgs,
}

#[derive(Debug, Args)]
pub struct SweepArgs {
    /// Centre the sweep on the mass and disturbance level identified in this flight log.
    #[arg(long, value_name = "FLIGHT.mcap")]
    pub from_log: Option<PathBuf>,
    /// Config whose gains are the sweep's centre (default: the log's, else built-in defaults).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// The empty vehicle's total mass, kg (default: identified from the log, else the
    /// simulated vehicle's).
    #[arg(long)]
    pub mass_kg: Option<f64>,
    /// Reduced sweep (2 cases, 8 settings) for a quick look or CI.
    #[arg(long)]
    pub quick: bool,
    /// Duration of every case, s (default 70; 30 with --quick).
    #[arg(long)]
    pub duration_s: Option<f64>,
    /// Where tune.csv and tune-heatmap.svg go.
    #[arg(long, default_value = ".")]
    pub out_dir: PathBuf,
    /// Worker threads (default: one per core).
    #[arg(long)]
    pub jobs: Option<usize>,
    /// Settings to list.
    #[arg(long, default_value_t = 5)]
    pub top: usize,
    /// Fly the cases in the wire SITL against this autopilot: px4 or ardupilot (the
    /// emulator), px4-sitl:PATH or ardupilot-sitl:PATH (real firmware; one flight at a time
    /// unless --jobs says otherwise). Default: the fast SITL.
    #[arg(long, value_name = "AUTOPILOT")]
    pub autopilot: Option<String>,
}

/// A sweep ready to fly: its spec, base config, the notes for the summary, the job count.
struct Prepared {
    spec: tune::SweepSpec,
    base: Config,
    notes: Vec<String>,
    jobs: Option<usize>,
}

pub fn run(args: TuneArgs) -> anyhow::Result<ExitCode> {
    if let Some(TuneCommand::Merge(m)) = &args.command {
        return merge(m);
    }
    let p = match prepare(&args.sweep)? {
        Ok(p) => p,
        Err(code) => return Ok(code),
    };
    let sweep = &args.sweep;
    let Some(shard) = &args.shard else {
        let bar = super::flights_bar(p.spec.total_runs());
        let report = tune::sweep(p.spec, &p.base, p.jobs, &|| bar.inc(1))?;
        bar.finish_and_clear();
        return write_report(sweep, &report, &p.notes);
    };
    let shard = match tune::Shard::parse(shard) {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    let stage1 = match &args.stage1 {
        None => None,
        Some(f) => match read_part(f) {
            Ok((_, part)) if part.stage == 1 && part.shard == tune::Shard::WHOLE => {
                if part.plan != tune::plan_id(&p.spec, &p.base) {
                    eprintln!(
                        "error: {} is stage 1 of another sweep (plan {}): fly stage 2 with the options stage 1 flew with",
                        f.display(),
                        part.plan
                    );
                    return Ok(ExitCode::from(EXIT_USAGE));
                }
                Some(part.runs.into_iter().map(|(_, r)| r).collect())
            }
            Ok(_) => {
                eprintln!(
                    "error: {}: not a merged stage 1 (merge the stage-1 shards with `osprey tune merge` first)",
                    f.display()
                );
                return Ok(ExitCode::from(EXIT_USAGE));
            }
            Err(e) => {
                eprintln!("error: {e}");
                return Ok(ExitCode::from(EXIT_USAGE));
            }
        },
    };
    // This shard's share of its stage's flights (stage 1: the bounds grid and the paper's).
    let n1 = p.spec.stage1().len() * p.spec.cases.len();
    let stage_total = if stage1.is_some() {
        p.spec.total_runs().saturating_sub(n1)
    } else {
        n1
    };
    let bar = super::flights_bar((0..stage_total).filter(|&k| shard.takes(k)).count());
    let part = tune::sweep_part(&p.spec, &p.base, p.jobs, shard, stage1, &|| bar.inc(1))?;
    bar.finish_and_clear();
    std::fs::create_dir_all(&sweep.out_dir)
        .with_context(|| format!("creating {}", sweep.out_dir.display()))?;
    let path = sweep.out_dir.join(tune::PART_FILE);
    std::fs::write(&path, serde_json::to_string(&part)? + "\n")
        .with_context(|| format!("writing {}", path.display()))?;
    println!(
        "osprey tune: stage {} shard {shard}: {} of the stage's {} flights in {:.1} s wall; wrote {}",
        part.stage,
        part.runs.len(),
        part.planned,
        part.wall_s,
        path.display()
    );
    println!(
        "next: `osprey tune merge DIR…` of every stage-{} shard's --out-dir, with these options",
        part.stage
    );
    Ok(ExitCode::SUCCESS)
}

/// `osprey tune merge DIR…`: one stage's shards, checked, combined.
fn merge(m: &TuneMergeArgs) -> anyhow::Result<ExitCode> {
    let p = match prepare(&m.sweep)? {
        Ok(p) => p,
        Err(code) => return Ok(code),
    };
    let parts = match m
        .dirs
        .iter()
        .map(|d| read_part(d))
        .collect::<Result<Vec<_>, _>>()
    {
        Ok(v) => v,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_USAGE));
        }
    };
    match tune::merge_parts(&p.spec, &p.base, &parts) {
        Err(e) => {
            eprintln!("error: {e}");
            Ok(ExitCode::from(EXIT_USAGE))
        }
        Ok(tune::Merged::Stage1 { part, best_bounds }) => {
            std::fs::create_dir_all(&m.sweep.out_dir)
                .with_context(|| format!("creating {}", m.sweep.out_dir.display()))?;
            let path = m.sweep.out_dir.join(tune::STAGE1_FILE);
            std::fs::write(&path, serde_json::to_string(&part)? + "\n")
                .with_context(|| format!("writing {}", path.display()))?;
            println!(
                "osprey tune: stage 1 merged from {} shards ({} flights): best bounds [{}, {}] kg; wrote {}",
                parts.len(),
                part.runs.len(),
                best_bounds.mass_min_kg,
                best_bounds.mass_max_kg,
                path.display()
            );
            println!(
                "next: stage 2's shards, `osprey tune --shard I/N --stage1 {} …` with these options, then merge them",
                path.display()
            );
            Ok(ExitCode::SUCCESS)
        }
        Ok(tune::Merged::Report(report)) => write_report(&m.sweep, &report, &p.notes),
    }
}

/// A part file: DIR/tune-part.json, or the file named.
fn read_part(path: &Path) -> Result<(String, tune::TunePart), String> {
    let file = if path.is_dir() {
        path.join(tune::PART_FILE)
    } else {
        path.to_path_buf()
    };
    let shown = file.display().to_string();
    let text = std::fs::read_to_string(&file).map_err(|e| format!("cannot read {shown}: {e}"))?;
    let part: tune::TunePart = serde_json::from_str(&text)
        .map_err(|e| format!("{shown}: not an osprey tune part: {e}"))?;
    if part.format != 1 {
        return Err(format!(
            "{shown}: format {} (this build reads 1)",
            part.format
        ));
    }
    Ok((shown, part))
}

/// tune.csv, tune-heatmap.svg and the summary of a finished sweep.
fn write_report(
    args: &SweepArgs,
    report: &tune::Report,
    notes: &[String],
) -> anyhow::Result<ExitCode> {
    std::fs::create_dir_all(&args.out_dir)
        .with_context(|| format!("creating {}", args.out_dir.display()))?;
    let csv = args.out_dir.join("tune.csv");
    let svg = args.out_dir.join("tune-heatmap.svg");
    std::fs::write(&csv, report.csv()).with_context(|| format!("writing {}", csv.display()))?;
    std::fs::write(&svg, report.heatmap_svg())
        .with_context(|| format!("writing {}", svg.display()))?;
    print!("{}", summary(report, args.top, notes));
    println!("wrote {} and {}", csv.display(), svg.display());
    Ok(ExitCode::SUCCESS)
}

/// The sweep the options describe (or the usage error's exit code, already reported).
fn prepare(args: &SweepArgs) -> anyhow::Result<Result<Prepared, ExitCode>> {
    let mut notes = Vec::new();
    let backend = match args.autopilot.as_deref().map(super::sitl::parse_autopilot) {
        None => tune::Backend::Fast,
        Some(Ok((personality, firmware))) => tune::Backend::Wire(tune::WireBackend {
            personality,
            firmware,
            log_dir: args.out_dir.join("flights"),
        }),
        Some(Err(e)) => {
            eprintln!("error: --autopilot {e}");
            return Ok(Err(ExitCode::from(EXIT_USAGE)));
        }
    };
    let identified = match &args.from_log {
        Some(path) => {
            let log = match osprey::log::reader::read_file(path) {
                Ok(l) => l,
                Err(e) => {
                    eprintln!("error: {e}");
                    return Ok(Err(ExitCode::from(EXIT_USAGE)));
                }
            };
            match identify::identify(&log) {
                Ok(id) => Some(id),
                Err(e) => {
                    eprintln!("error: {}: {e}", path.display());
                    return Ok(Err(ExitCode::from(EXIT_USAGE)));
                }
            }
        }
        None => None,
    };
    let base = match (
        &args.config,
        identified.as_ref().and_then(|i| i.logged_config.clone()),
    ) {
        (Some(p), _) => Config::load(p)?,
        (None, Some(c)) => c,
        (None, None) => Config::default(),
    };
    // The simulated vehicle: its arm is kept, its frame mass set so the total is the centre.
    let template = tune::Case::new(tune::Figure::HoverReach, 0.0, 1, 20.0)?;
    let vehicle = template.scenario.vehicle_params()?;
    let sim_mass = vehicle.total_mass_kg();
    let arm_mass = sim_mass - vehicle.quad.mass_kg;
    let (mass, source) = match (args.mass_kg, &identified) {
        (Some(m), _) => (m, "--mass-kg".to_string()),
        (None, Some(id)) => (
            id.mass_kg,
            format!(
                "identified in {} ({} airborne samples)",
                args.from_log
                    .as_ref()
                    .map(|p| p.display().to_string())
                    .unwrap_or_default(),
                id.samples
            ),
        ),
        (None, None) => (sim_mass, "the simulated vehicle's".to_string()),
    };
    if !(mass.is_finite() && mass > arm_mass + 0.1 && mass < 20.0) {
        eprintln!(
            "error: vehicle mass {mass} kg: must be above the arm's {arm_mass:.2} kg + 0.1 kg and below 20 kg"
        );
        return Ok(Err(ExitCode::from(EXIT_USAGE)));
    }
    let quad_mass = ((mass - sim_mass).abs() > 1e-9).then_some(mass - arm_mass);
    let mut centre = Centre::new(mass, &base.position, source);
    if let Some(id) = &identified {
        // The robust bound d centred on the level the flight needed (at least a floor, so
        // that the d grid's factors stay distinct).
        centre.robust_d_m_s2 = id.disturbance_m_s2.max(0.01);
        notes.extend(id.notes.iter().cloned());
    }
    let duration = args
        .duration_s
        .unwrap_or(if args.quick { 30.0 } else { 70.0 });
    let spec = if args.quick {
        SweepSpec::quick(centre, quad_mass, duration)
    } else {
        SweepSpec::default_sweep(centre, quad_mass, duration)
    };
    let mut spec = match spec {
        Ok(s) => s,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(Err(ExitCode::from(EXIT_USAGE)));
        }
    };
    // Real firmware: one instance at a time by default (each takes a core or more of its
    // own, and its lockstep gains nothing from a second one on a small machine).
    let jobs = match &backend {
        tune::Backend::Wire(w) if w.firmware.is_some() => Some(args.jobs.unwrap_or(1)),
        _ => args.jobs,
    };
    spec.backend = backend;
    Ok(Ok(Prepared {
        spec,
        base,
        notes,
        jobs,
    }))
}

fn setting_line(s: &SettingScore) -> String {
    let p = &s.setting;
    format!(
        "[{:.2}, {:.2}] kg  ρm {:<6} d {:<6} ε {:<6} cost {:>8.3}  worst {:>8.3}  {:<6} {}",
        p.mass_min_kg,
        p.mass_max_kg,
        p.rho_m,
        p.robust_d_m_s2,
        p.robust_eps_m_s,
        s.cost,
        s.cost_worst,
        s.stage.name(),
        if s.contains_truth {
            "contains every true mass"
        } else {
            "EXCLUDES a true mass"
        }
    )
}

fn case_line(name: &str, r: &Result<tune::RunScore, String>) -> String {
    match r {
        Ok(r) => format!(
            "    {name:<26} cost {:>7.3}  pos rms {:.2} cm  pick/drop rms {}  pinned {:>5.1} %  failsafes {}{}",
            r.cost,
            r.pos_rms_m * 100.0,
            r.pos_rms_pickdrop_m
                .map_or("-".to_string(), |v| format!("{:.2} cm", v * 100.0)),
            r.pinned_frac * 100.0,
            if r.failsafes.is_empty() {
                "none".to_string()
            } else {
                r.failsafes.join(" ")
            },
            if r.crashed { "  CRASHED" } else { "" }
        ),
        Err(e) => format!("    {name:<26} failed: {e}"),
    }
}

/// The text `osprey tune` prints (tested through the binary).
pub fn summary(report: &Report, top: usize, notes: &[String]) -> String {
    let spec = &report.spec;
    let c = &spec.centre;
    let mut o = String::new();
    o.push_str(&format!(
        "osprey tune: {} flights ({} settings × {} cases of {:.0} s) in {:.1} s wall on {} threads\n",
        report.runs,
        report.ranked.len(),
        spec.cases.len(),
        spec.cases.first().map_or(0.0, |k| k.scenario.duration_s),
        report.wall_s,
        report.threads
    ));
    o.push_str(&format!(
        "centre: mass {:.3} kg ({}), ρm {}, d {} m/s², ε {} m/s\n",
        c.mass_kg, c.source, c.rho_m, c.robust_d_m_s2, c.robust_eps_m_s
    ));
    o.push_str(&format!("flown on: {}\n", spec.backend.describe()));
    for n in notes {
        o.push_str(&format!("note: {n}\n"));
    }
    o.push_str(&format!(
        "true total masses: {} kg\n",
        spec.true_masses_kg()
            .iter()
            .map(|m| format!("{m:.2}"))
            .collect::<Vec<_>>()
            .join(", ")
    ));
    o.push_str("cost = mean over cases of 100·pickdrop_rms/m + 100·rms/m + 10·pinned + 5·failsafes + 50·crashed (lower is better)\n");
    o.push_str(&format!(
        "best {} of {}:\n",
        top.min(report.ranked.len()),
        report.ranked.len()
    ));
    for (i, s) in report.ranked.iter().take(top).enumerate() {
        o.push_str(&format!("  {:>2}. {}\n", i + 1, setting_line(s)));
    }
    let rec = report.recommended();
    o.push_str(&format!("\nrecommended: {}\n", setting_line(rec)));
    for (case, r) in spec.cases.iter().zip(&rec.runs) {
        o.push_str(&case_line(&case.name, r));
        o.push('\n');
    }
    if let Some(p) = report.paper() {
        o.push_str(&format!("paper's bounds: {}\n", setting_line(p)));
        for (case, r) in spec.cases.iter().zip(&p.runs) {
            o.push_str(&case_line(&case.name, r));
            o.push('\n');
        }
        let outside: Vec<usize> = spec
            .cases
            .iter()
            .enumerate()
            .filter(|(_, k)| {
                k.true_masses_kg(c.mass_kg)
                    .iter()
                    .any(|&m| !p.setting.contains(m))
            })
            .map(|(i, _)| i)
            .collect();
        for i in outside {
            let cost = |s: &SettingScore| s.runs[i].as_ref().map_or(f64::INFINITY, |r| r.cost);
            let (a, b) = (cost(rec), cost(p));
            o.push_str(&format!(
                "on {} (total {:.2} kg, outside [{}, {}] kg): recommended cost {:.3} vs paper's bounds {:.3}: {}\n",
                spec.cases[i].name,
                c.mass_kg + spec.cases[i].payload_kg,
                p.setting.mass_min_kg,
                p.setting.mass_max_kg,
                a,
                b,
                if a < b { "recommended is better" } else { "recommended is NOT better" }
            ));
        }
        if let Some(rb) = report.recommended_bounds_at_centre() {
            o.push_str(&format!(
                "bounds alone (centre gains): [{}, {}] kg cost {:.3} vs paper's {:.3}\n",
                rb.setting.mass_min_kg, rb.setting.mass_max_kg, rb.cost, p.cost
            ));
        }
    }
    // A winner whose bounds exclude a mass the vehicle really flies wins by clamping m̂
    // (the bound stops an overshoot the inner loop causes, e.g. real ArduPilot SITL's slow
    // answer to a payload's torque): flying it pins m̂ and raises `mass_pinned` whenever
    // that payload is carried. Say so, and give the best setting that contains every mass.
    let mut paste = rec;
    if !rec.contains_truth {
        o.push_str(
            "\nwarning: the recommended bounds exclude a true mass: they win by clamping m̂, \
             which hides what limits the tracking (look at the attitude tracking in the \
             flights' logs); flown with that payload, m̂ pins and mass_pinned is raised\n",
        );
        match report.ranked.iter().find(|s| s.contains_truth) {
            Some(safe) => {
                o.push_str(&format!(
                    "best that contains every true mass: {}\n",
                    setting_line(safe)
                ));
                paste = safe;
            }
            None => o.push_str("no setting swept contains every true mass\n"),
        }
    }
    o.push_str(&format!(
        "\n# paste into the vehicle config (osprey tune{}):\n",
        if std::ptr::eq(paste, rec) {
            ""
        } else {
            "; the best setting that contains every true mass"
        }
    ));
    o.push_str(&paste.setting.snippet(c.mass_kg));
    o
}

#[cfg(test)]
mod tests {
    use super::*;
    use osprey::config::PositionConfig;
    use osprey_sitl::tune::{Centre, RunScore, SettingScore, Stage};

    fn scored(lo: f64, hi: f64, cost: f64, contains_truth: bool) -> SettingScore {
        SettingScore {
            setting: tune::Setting {
                mass_min_kg: lo,
                mass_max_kg: hi,
                rho_m: 0.3,
                robust_d_m_s2: 0.2,
                robust_eps_m_s: 0.5,
            },
            stage: Stage::Bounds,
            runs: vec![Ok(RunScore {
                pos_rms_m: 0.2,
                pos_rms_pickdrop_m: Some(0.3),
                pinned_frac: 0.3,
                failsafes: vec![],
                crashed: false,
                mass_final_kg: Some(1.34),
                cost,
            })],
            cost,
            cost_worst: cost,
            contains_truth,
        }
    }

    fn report(ranked: Vec<SettingScore>) -> Report {
        let centre = Centre::new(1.34, &PositionConfig::default(), "test");
        let mut spec = SweepSpec::quick(centre, None, 30.0).unwrap();
        spec.cases.truncate(1);
        Report {
            spec,
            ranked,
            stage1: vec![],
            runs: 1,
            wall_s: 1.0,
            threads: 1,
        }
    }

    /// Measured on real ArduPilot SITL (`--quick`): [0.87, 1.75] kg ranked first for a
    /// 1.84 kg case. The summary warns and pastes the best setting that contains every mass.
    #[test]
    fn given_a_winner_that_excludes_a_true_mass_then_the_summary_warns_and_pastes_one_that_contains_it()
     {
        let r = report(vec![
            scored(0.87, 1.75, 32.4, false),
            scored(1.21, 2.02, 39.7, true),
        ]);
        let s = summary(&r, 5, &[]);
        assert!(
            s.contains("warning: the recommended bounds exclude a true mass"),
            "{s}"
        );
        assert!(
            s.contains("best that contains every true mass: [1.21, 2.02] kg"),
            "{s}"
        );
        let paste = &s[s.find("# paste").unwrap()..];
        assert!(paste.contains("mass_max_kg = 2.02"), "{paste}");
        assert!(!paste.contains("mass_max_kg = 1.75"), "{paste}");

        // None contains it: said, and the winner is what there is.
        let r = report(vec![scored(0.87, 1.75, 32.4, false)]);
        let s = summary(&r, 5, &[]);
        assert!(
            s.contains("no setting swept contains every true mass"),
            "{s}"
        );
        assert!(s.contains("mass_max_kg = 1.75"), "{s}");

        // A winner that contains every mass: no warning, its own snippet.
        let r = report(vec![scored(1.21, 2.76, 10.2, true)]);
        let s = summary(&r, 5, &[]);
        assert!(!s.contains("warning"), "{s}");
        assert!(s.contains("mass_max_kg = 2.76"), "{s}");
    }
}

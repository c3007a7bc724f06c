//! `osprey review FLIGHT.mcap [--json] [--png] [--out DIR]`: the flight's scorecard and a
//! self-contained HTML report (`osprey::review`), written next to the log unless `--out`
//! says where; `--png` adds one PNG per figure (headless Chromium, `review::browser`);
//! `--json` prints only the scorecard, as one JSON object.
//!
//! `osprey review A.mcap B.mcap`: the two flights in one report, `A-vs-B.html`
//! (`review::compare`): figures overlaid and a scorecard diff table; `--json` prints
//! `{"a": card, "b": card}`.
//!
//! A file that is not an Osprey log is refused with the reader's typed error (exit 1). A
//! truncated or unclosed log is reviewed as far as it reads, with a warning on stderr and a
//! banner in the report.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::Args;
use osprey::log::reader::{self, Completeness};
use osprey::review::{self, CardOrigin, browser};

use super::EXIT_RUNTIME;

#[derive(Debug, Args)]
pub struct ReviewArgs {
    /// The flight log (`osprey sitl` or `osprey fly`); a second one compares the two.
    #[arg(required = true, num_args = 1..=2, value_name = "LOG")]
    pub logs: Vec<PathBuf>,
    /// Print the scorecard as one JSON object, and nothing else.
    #[arg(long)]
    pub json: bool,
    /// Also write every figure as a PNG (needs Chromium).
    #[arg(long)]
    pub png: bool,
    /// Where the report goes (default: beside the log).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// The autopilot's own log of the same flight (PX4 ULog .ulg, ArduPilot DataFlash .bin;
    /// `osprey sitl` writes the emulated autopilot's beside its log): aligned by the thrust
    /// and drawn beside the companion's.
    #[arg(long, value_name = "FILE.ulg|FILE.bin")]
    pub autopilot_log: Option<PathBuf>,
}

pub fn run(args: ReviewArgs) -> anyhow::Result<ExitCode> {
    match args.logs.as_slice() {
        [one] => review_one(&args, one),
        [a, b] => compare(&args, a, b),
        _ => {
            eprintln!("error: osprey review takes one log, or two to compare");
            Ok(ExitCode::from(super::EXIT_USAGE))
        }
    }
}

/// Read a log for review: the reader's typed error, or the data with a warning if it is
/// not whole.
fn read(path: &Path) -> Result<reader::FlightLogData, ExitCode> {
    match reader::read_file(path) {
        Ok(d) => {
            if !matches!(d.completeness(), Completeness::Complete) {
                eprintln!("warning: {}: {}", path.display(), d.describe());
            }
            Ok(d)
        }
        Err(e) => {
            eprintln!("error: {e}");
            Err(ExitCode::from(EXIT_RUNTIME))
        }
    }
}

fn report_line(path: &Path, html: &str, started: Instant) {
    println!(
        "report: {} ({} kB, built in {:.2} s)",
        path.display(),
        html.len().div_ceil(1024),
        started.elapsed().as_secs_f64()
    );
}

/// `--out`, or the log's own directory; made if missing.
fn out_dir(args: &ReviewArgs, log: &Path) -> anyhow::Result<PathBuf> {
    let dir = match &args.out {
        Some(d) => d.clone(),
        None => log
            .parent()
            .map(Path::to_path_buf)
            .unwrap_or_else(|| PathBuf::from(".")),
    };
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    Ok(dir)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_default()
}

fn stem(p: &Path) -> String {
    p.file_stem()
        .map(|s| s.to_string_lossy().to_string())
        .unwrap_or_else(|| "flight".into())
}

fn compare(args: &ReviewArgs, a: &Path, b: &Path) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let (da, db) = match (read(a), read(b)) {
        (Ok(da), Ok(db)) => (da, db),
        (Err(c), _) | (_, Err(c)) => return Ok(c),
    };
    let (ca, cb) = (review::scorecard(&da), review::scorecard(&db));
    if args.json {
        let j = |c: &Result<review::ReviewCard, review::ReviewError>| match c {
            Ok(c) => c.to_json(),
            Err(e) => serde_json::json!({"error": e.to_string()}),
        };
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({"a": j(&ca), "b": j(&cb)}))?
        );
        return Ok(ExitCode::SUCCESS);
    }
    let dir = out_dir(args, a)?;
    let (na, nb) = (file_name(a), file_name(b));
    let html = review::compare::compare_html(
        &review::compare::Flight {
            name: &na,
            data: &da,
            card: &ca,
        },
        &review::compare::Flight {
            name: &nb,
            data: &db,
            card: &cb,
        },
    );
    let out_stem = format!("{}-vs-{}", stem(a), stem(b));
    let html_path = dir.join(format!("{out_stem}.html"));
    std::fs::write(&html_path, &html)
        .with_context(|| format!("writing {}", html_path.display()))?;
    println!("{:<20} {:>16} {:>16} {:>12}", "key", "A", "B", "B − A");
    for (k, va, vb, d) in review::compare::diff_rows(&ca, &cb) {
        println!("{k:<20} {va:>16} {vb:>16} {d:>12}");
    }
    report_line(&html_path, &html, started);
    if args.png {
        let figs = review::compare::figure_svgs(&da, &db);
        let written = write_pngs(&figs, &dir, &out_stem)?;
        println!(
            "png: {written} figures as {}/{out_stem}-<figure>.png",
            dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

/// Each figure as `DIR/STEM-ID.png` (headless Chromium); returns how many.
fn write_pngs(figs: &[(&str, String)], dir: &Path, stem: &str) -> anyhow::Result<usize> {
    let chromium = browser::Chromium::find()?;
    let tmp = std::env::temp_dir().join(format!("osprey-review-{}", std::process::id()));
    std::fs::create_dir_all(&tmp)?;
    let mut written = 0;
    for (id, svg) in figs {
        let (w, h) = browser::svg_size(svg).unwrap_or((760, 230));
        let page = tmp.join(format!("{id}.html"));
        std::fs::write(&page, browser::svg_page(svg))?;
        let png = dir.join(format!("{stem}-{id}.png"));
        chromium
            .screenshot(&page, &png, w, h)
            .with_context(|| format!("rendering {id}"))?;
        written += 1;
    }
    let _ = std::fs::remove_dir_all(&tmp);
    Ok(written)
}

fn review_one(args: &ReviewArgs, log: &Path) -> anyhow::Result<ExitCode> {
    let started = Instant::now();
    let data = match reader::read_file(log) {
        Ok(d) => d,
        Err(e) => {
            eprintln!("error: {e}");
            return Ok(ExitCode::from(EXIT_RUNTIME));
        }
    };
    if !matches!(data.completeness(), Completeness::Complete) {
        eprintln!("warning: {}", data.describe());
    }
    let card = review::scorecard(&data);
    if let Ok(c) = &card {
        if let CardOrigin::Sitl { disagreements, .. } = &c.origin {
            for d in disagreements {
                eprintln!("warning: recomputed scorecard differs from the stored one: {d}");
            }
        }
    }
    if args.json {
        return match &card {
            Ok(c) => {
                println!("{}", serde_json::to_string(&c.to_json())?);
                let agrees = match &c.origin {
                    CardOrigin::Sitl { disagreements, .. } => disagreements.is_empty(),
                    CardOrigin::FromLog { .. } => true,
                };
                Ok(if agrees {
                    ExitCode::SUCCESS
                } else {
                    ExitCode::from(EXIT_RUNTIME)
                })
            }
            Err(e) => {
                eprintln!("error: {}: {e}", log.display());
                Ok(ExitCode::from(EXIT_RUNTIME))
            }
        };
    }

    let dir = out_dir(args, log)?;
    let stem = stem(log);
    let name = file_name(log);
    let ap = args
        .autopilot_log
        .as_deref()
        .map(|p| review::autopilot::AutopilotSection::load(p, &data));
    match ap.as_ref().map(|a| &a.result) {
        Some(Err(e)) => eprintln!("warning: {e}"),
        Some(Ok((_, None))) => eprintln!(
            "warning: the autopilot's log does not overlap this flight at any offset: not aligned"
        ),
        Some(Ok((a, Some(al)))) => println!(
            "autopilot log: {} ({} setpoints), aligned by the thrust: companion t = autopilot t {:+.3} s, RMS thrust difference {:.4}",
            a.format,
            a.setpoints.len(),
            al.offset_s,
            al.thrust_rms
        ),
        None => {}
    }
    let html = review::report_html_with(&data, &card, &name, ap.as_ref());
    let html_path = dir.join(format!("{stem}.html"));
    std::fs::write(&html_path, &html)
        .with_context(|| format!("writing {}", html_path.display()))?;
    match &card {
        Ok(c) => {
            for (k, v) in c.rows() {
                println!("{k:<20} {v:>16}");
            }
        }
        Err(e) => eprintln!("warning: no scorecard: {e}"),
    }
    report_line(&html_path, &html, started);
    if args.png {
        let mut figs = review::figure_svgs(&data);
        if let Some(a) = &ap {
            figs.extend(a.figure_svgs(&data));
        }
        let written = write_pngs(&figs, &dir, &stem)?;
        println!(
            "png: {written} figures as {}/{stem}-<figure>.png",
            dir.display()
        );
    }
    Ok(ExitCode::SUCCESS)
}

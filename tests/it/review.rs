//! `osprey review` (issue 10): the scorecard of a wire-SITL flight recomputed from its log
//! equals the one `osprey sitl --json` printed, key by key; the HTML report is
//! self-contained and loads in headless Chromium with no console message and every plot
//! drawn (DOM check and non-blank per-figure PNGs); truncated, foreign and non-MCAP files
//! give a typed error or a report of what could be read.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use osprey::config::Config;
use osprey::log::reader::{self, Completeness, ReadError};
use osprey::log::{ClockEpoch, Event, FlightLog, Level, LogMetadata, LogOptions, Tick};
use osprey::review::{self, CardOrigin, browser::Chromium};
use osprey::time::Stamp;
use serde_json::Value;

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("review")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn osprey(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(args)
        .output()
        .unwrap()
}

fn text(o: &Output) -> String {
    format!(
        "status {}\nstdout:\n{}\nstderr:\n{}",
        o.status,
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    )
}

/// One wire-SITL flight of paper-lemniscate (70 s), flown once for every test here: its
/// log and the scorecard `osprey sitl --json` printed.
fn flight() -> &'static (PathBuf, Value) {
    static FLIGHT: OnceLock<(PathBuf, Value)> = OnceLock::new();
    FLIGHT.get_or_init(|| {
        let d = dir("flight");
        let o = osprey(&["sitl", "--json", "--log-dir", d.to_str().unwrap()]);
        assert!(o.status.success(), "{}", text(&o));
        let card: Value = serde_json::from_slice(&o.stdout).unwrap();
        let log = std::fs::read_dir(&d)
            .unwrap()
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .expect("a flight log");
        (log, card)
    })
}

#[test]
fn given_a_wire_sitl_flight_when_reviewed_then_its_scorecard_equals_the_one_sitl_printed() {
    let (log, printed) = flight();
    // When: osprey review --json on that log.
    let o = osprey(&["review", log.to_str().unwrap(), "--json"]);
    assert!(o.status.success(), "{}", text(&o));
    let reviewed: Value = serde_json::from_slice(&o.stdout).unwrap();
    // Then: the same keys, and every value equal (exactly: the same code on the same bits).
    let (p, r) = (printed.as_object().unwrap(), reviewed.as_object().unwrap());
    let mut keys: Vec<&String> = p.keys().collect();
    keys.sort();
    let mut rk: Vec<&String> = r.keys().collect();
    rk.sort();
    assert_eq!(keys, rk, "key sets differ");
    for k in keys {
        assert_eq!(
            p[k], r[k],
            "key {k}: sitl printed {}, review {}",
            p[k], r[k]
        );
    }
    // The flight is a real one, not an empty card that trivially agrees.
    assert!(r["pos_rms_m"].as_f64().unwrap() > 0.0);
    assert!(r["frames_rx"].as_u64().unwrap() >= 70 * 120);
    assert!(r["latency_p50_us"].as_f64().unwrap() > 0.0);
    assert!(r["mass_settle_s"].is_number());

    // And the simulator's records agree with the companion's own channels: the reference
    // the scorecard used is the one the companion logged on /reference.
    let d = reader::read_file(log).unwrap();
    assert!(d.is_complete(), "{}", d.describe());
    assert_eq!(d.sitl_ticks.len(), d.reference.len());
    for (s, r) in d.sitl_ticks.iter().zip(&d.reference) {
        assert_eq!(s.msg.t_s, r.msg.t_s);
        assert_eq!(s.msg.ref_pos_w_m, r.msg.pos_w_m);
    }
    // The runtime's closing record carries the run's counters too (what a real flight's
    // review scores with).
    let end = d.end.as_ref().unwrap();
    assert_eq!(end["run.frames_rx"], r["frames_rx"].to_string());
    assert_eq!(end["run.setpoints_tx"], r["setpoints_tx"].to_string());
    let c = review::scorecard(&d).unwrap();
    assert!(
        matches!(&c.origin, CardOrigin::Sitl { disagreements, stored: Some(_) } if disagreements.is_empty())
    );
}

#[test]
fn given_a_tampered_truth_record_then_the_review_reports_the_disagreement() {
    let (log, _) = flight();
    let mut d = reader::read_file(log).unwrap();
    // When: one truth sample inside the score window is moved by a metre.
    let k = d.sitl_truth.len() / 2;
    d.sitl_truth[k].msg.pos_w_m.x += 1.0;
    let c = review::scorecard(&d).unwrap();
    // Then: the recomputed card differs from the stored one, and says where.
    let CardOrigin::Sitl { disagreements, .. } = &c.origin else {
        panic!("{:?}", c.origin)
    };
    assert!(
        disagreements.iter().any(|s| s.starts_with("pos_max_m")),
        "{disagreements:?}"
    );
}

fn count(hay: &str, needle: &str) -> usize {
    hay.matches(needle).count()
}

/// The report of the shared flight, written by the CLI (with PNGs when Chromium exists).
fn report(png: bool) -> (PathBuf, String, Output) {
    let (log, _) = flight();
    let out = dir(if png { "report-png" } else { "report" });
    let mut args = vec![
        "review",
        log.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ];
    if png {
        args.push("--png");
    }
    let o = osprey(&args);
    assert!(o.status.success(), "{}", text(&o));
    let stem = log.file_stem().unwrap().to_string_lossy().to_string();
    let html_path = out.join(format!("{stem}.html"));
    let html = std::fs::read_to_string(&html_path).unwrap();
    (html_path, html, o)
}

#[test]
fn given_a_sitl_log_then_the_report_is_self_contained_and_has_every_figure() {
    let (_, html, o) = report(false);
    let stdout = String::from_utf8_lossy(&o.stdout);
    eprintln!("{}", stdout.lines().last().unwrap_or(""));
    // Self-contained: no reference to anything outside the file.
    for bad in [
        "<link", " src=", "href=", "@import", "url(", "https://", "<iframe",
    ] {
        assert!(
            !html.contains(bad),
            "the report refers outside itself: {bad}"
        );
    }
    let http: Vec<&str> = html
        .match_indices("http://")
        .map(|(i, _)| &html[i..i + 40])
        .collect();
    assert!(
        http.iter()
            .all(|s| s.starts_with("http://www.w3.org/2000/svg")),
        "{http:?}"
    );
    // Every figure of a SITL flight is drawn (the truth makes even the end effector's).
    for id in [
        "track3d",
        "pos_x",
        "pos_y",
        "pos_z",
        "pos_err",
        "att_roll",
        "att_pitch",
        "att_yaw",
        "att_err",
        "arm_eta1",
        "arm_eta2",
        "ee_err",
        "mass",
        "disturbance",
        "compute_hist",
        "latency_hist",
        "events",
    ] {
        assert!(
            html.contains(&format!("<figure class=\"plot\" id=\"fig-{id}\"><svg")),
            "figure {id} missing"
        );
    }
    assert_eq!(count(&html, "class=\"missing\""), 0);
    // The projection bounds are drawn on the mass plot.
    assert!(html.contains("projection bound m_min = 0.8 kg"));
    assert!(html.contains("projection bound m_max = 1.8 kg"));
    // The scorecard agrees with the stored one, and the provenance is there.
    assert!(html.contains("equal, key by key"));
    for k in [
        "git_rev",
        "model_sha256",
        "Effective config",
        "mass_min_kg = 0.8",
    ] {
        assert!(html.contains(k), "{k}");
    }
}

/// Chromium, or `None` with "skipped" printed; on CI (CI=true) its absence fails.
fn chromium() -> Option<Chromium> {
    match Chromium::find() {
        Ok(c) => Some(c),
        Err(e) => {
            assert!(
                std::env::var("CI").as_deref() != Ok("true"),
                "CI=true but {e}: .ci/run installs chromium"
            );
            eprintln!("skipped: chromium not installed");
            None
        }
    }
}

/// Load `page` headless: (dumped DOM, console lines).
fn load(c: &Chromium, page: &Path) -> (String, Vec<String>) {
    let o = c
        .run(
            page,
            &[
                "--enable-logging=stderr".into(),
                "--v=0".into(),
                "--dump-dom".into(),
            ],
        )
        .unwrap();
    assert!(o.status.success(), "{}", text(&o));
    let console = String::from_utf8_lossy(&o.stderr)
        .lines()
        .filter(|l| l.contains(":CONSOLE"))
        .map(str::to_string)
        .collect();
    (String::from_utf8_lossy(&o.stdout).to_string(), console)
}

/// Pixels that are not white, and distinct colours, of a PNG.
fn ink(png: &Path) -> (usize, usize) {
    let dec = png::Decoder::new(std::io::BufReader::new(std::fs::File::open(png).unwrap()));
    let mut r = dec.read_info().unwrap();
    let mut buf = vec![0; r.output_buffer_size().unwrap()];
    let info = r.next_frame(&mut buf).unwrap();
    let ch = info.color_type.samples();
    let px = &buf[..info.buffer_size()];
    let mut colours = std::collections::HashSet::new();
    let mut dark = 0;
    for p in px.chunks(ch) {
        let rgb = if ch >= 3 {
            [p[0], p[1], p[2]]
        } else {
            [p[0]; 3]
        };
        colours.insert(rgb);
        if rgb.iter().any(|v| *v < 240) {
            dark += 1;
        }
    }
    (dark, colours.len())
}

#[test]
fn given_the_report_when_loaded_in_headless_chromium_then_no_console_error_and_every_plot_is_drawn()
{
    let Some(c) = chromium() else { return };
    let (html_path, html, o) = report(true);
    let plots = count(&html, "<figure class=\"plot\"");
    assert!(plots >= 16, "{plots}");

    // The page's own check ran to the end and found every plot drawn; nothing on the console.
    let (dom, console) = load(&c, &html_path);
    assert!(console.is_empty(), "console: {console:#?}");
    assert!(
        dom.contains(&format!("plots drawn: {plots} of {plots}")),
        "the page's plot check did not pass: {}",
        dom.lines()
            .find(|l| l.contains("plot-check"))
            .unwrap_or("(no marker)")
    );
    assert!(dom.contains("data-ok=\"yes\""));
    assert_eq!(count(&dom, "data-drawn=\"yes\""), plots);
    assert!(count(&dom, "<svg") >= plots);

    // Every figure rendered to a PNG by `--png` has ink in several colours.
    assert!(String::from_utf8_lossy(&o.stdout).contains(&format!("png: {plots} figures")));
    let dir = html_path.parent().unwrap();
    let stem = html_path.file_stem().unwrap().to_string_lossy().to_string();
    let pngs: Vec<PathBuf> = std::fs::read_dir(dir)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .filter(|p| {
            p.extension().is_some_and(|x| x == "png")
                && p.file_name().unwrap().to_string_lossy().starts_with(&stem)
        })
        .collect();
    assert_eq!(pngs.len(), plots);
    for p in &pngs {
        let (dark, colours) = ink(p);
        assert!(
            dark > 500 && colours >= 3,
            "{}: {dark} dark px, {colours} colours",
            p.display()
        );
    }

    // A whole-page screenshot is not blank either.
    let shot = dir.join("page.png");
    c.screenshot(&html_path, &shot, 900, 3000).unwrap();
    let (dark, colours) = ink(&shot);
    assert!(dark > 20_000 && colours > 8, "{dark} {colours}");
}

#[test]
fn given_a_page_whose_script_throws_then_the_browser_check_catches_it() {
    // The check above can fail: a page with a broken figure and a throwing script shows
    // both on the console, and its marker never says every plot was drawn.
    let Some(c) = chromium() else { return };
    let d = dir("broken-page");
    let page = d.join("broken.html");
    std::fs::write(
        &page,
        "<!DOCTYPE html><html><body><p id=\"plot-check\">pending</p>\
         <figure class=\"plot\" id=\"fig-x\"><svg xmlns=\"http://www.w3.org/2000/svg\" width=\"10\" height=\"10\"></svg></figure>\
         <script>if(!document.querySelector('#fig-x polyline')){console.error('plot not drawn: fig-x');}\
         null.f();</script></body></html>",
    )
    .unwrap();
    let (dom, console) = load(&c, &page);
    assert!(
        console.iter().any(|l| l.contains("plot not drawn")),
        "{console:?}"
    );
    assert!(
        console.iter().any(|l| l.contains("Uncaught TypeError")),
        "{console:?}"
    );
    assert!(!dom.contains("plots drawn"));
}

// ---------------------------------------------------------------------------------------
// Bad files.

const EPOCH: ClockEpoch = ClockEpoch {
    stamp: Stamp { ns: 0 },
    unix_ns: 1_700_000_000_000_000_000,
};

/// A small companion log (no simulator side): `n` ticks at 120 Hz, chunks every 50 ticks.
fn small_log(path: &Path, n: u64) {
    small_log_with(path, n, None)
}

/// [`small_log`], closed with these `run.*` counters (as `osprey fly` closes its log).
fn small_log_with(path: &Path, n: u64, run: Option<&[(&str, &str)]>) {
    let meta = LogMetadata::new("review-test", "real", &Config::default(), None).unwrap();
    let opts = LogOptions {
        queue_len: n as usize + 100,
        chunk_size_bytes: 50 * 2_000,
        ..LogOptions::default()
    };
    let log = FlightLog::create(path, &meta, EPOCH, &opts).unwrap();
    let tx = log.sender();
    for seq in 0..n {
        let s = seq as f64 / 120.0;
        let mut t = Tick::example(seq, Stamp::from_secs_f64(s));
        t.reference.pos_w_m.x = (0.5 * s).sin();
        t.mocap_vehicle.pos_w_m.x = (0.5 * s).sin() + 0.01;
        t.estimate.pos_w_m.x = t.mocap_vehicle.pos_w_m.x;
        tx.tick(&t).unwrap();
        if seq % 120 == 0 {
            tx.event(Event {
                stamp: t.stamp,
                level: Level::Info,
                source: "test",
                message: format!("second {}", seq / 120).into(),
            })
            .unwrap();
        }
    }
    match run {
        None => log.finish().unwrap(),
        Some(kv) => log
            .finish_with(
                kv.iter()
                    .map(|(k, v)| (k.to_string(), v.to_string()))
                    .collect(),
            )
            .unwrap(),
    };
}

#[test]
fn given_a_companion_log_without_the_simulator_side_then_unknown_keys_say_not_recorded() {
    let d = dir("companion");
    let log = d.join("real.mcap");
    small_log(&log, 1200);
    let data = reader::read_file(&log).unwrap();
    let c = review::scorecard(&data).unwrap();
    let v = c.to_json();
    // The mocap pose is the truth: 1 cm off the reference on x, on every tick.
    assert!(
        (v["pos_rms_m"].as_f64().unwrap() - 0.01).abs() < 1e-9,
        "{v}"
    );
    assert_eq!(v["mode"], "real");
    assert_eq!(v["frames_rx"], Value::Null);
    assert!(
        v["not_recorded"]
            .as_array()
            .unwrap()
            .contains(&Value::from("ee_rms_m"))
    );
    // Closed by the runtime with its counters: those keys are known.
    let closed = d.join("closed.mcap");
    small_log_with(
        &closed,
        240,
        Some(&[
            ("run.controller", "adaptive"),
            ("run.frames_rx", "240"),
            ("run.frames_dropped", "3"),
            ("run.setpoints_tx", "239"),
            ("run.failsafes", "[\"mocap_stale\"]"),
            ("run.wall_s", "2.5"),
            ("run.flying_from_s", "0.5"),
        ]),
    );
    let v2 = review::scorecard(&reader::read_file(&closed).unwrap())
        .unwrap()
        .to_json();
    assert_eq!(v2["controller"], "adaptive");
    assert_eq!(v2["frames_rx"], 240);
    assert_eq!(v2["frames_dropped"], 3);
    assert_eq!(v2["setpoints_tx"], 239);
    assert_eq!(v2["failsafes"], serde_json::json!(["mocap_stale"]));
    assert_eq!(v2["wall_s"], 2.5);
    assert_eq!(v2["crashed"], Value::Null);
    let html = review::report_html(&data, &Ok(c), "real.mcap");
    assert!(html.contains("not recorded in this log"));
    assert!(
        html.contains("id=\"fig-ee_err\"") && html.contains("class=\"missing\" id=\"fig-ee_err\"")
    );
}

#[test]
fn given_a_log_cut_at_several_offsets_then_each_gives_a_typed_error_or_a_report_of_what_was_read() {
    let d = dir("truncated");
    let full = d.join("full.mcap");
    small_log(&full, 2400);
    let bytes = std::fs::read(&full).unwrap();
    let (mut errors, mut partial) = (0, 0);
    let mut ticks_seen = Vec::new();
    for frac in [0.0, 0.001, 0.01, 0.05, 0.2, 0.4, 0.6, 0.8, 0.95, 0.999] {
        let cut = (bytes.len() as f64 * frac) as usize;
        let p = d.join(format!("cut-{cut}.mcap"));
        std::fs::write(&p, &bytes[..cut]).unwrap();
        match reader::read_file(&p) {
            Err(e @ (ReadError::NotMcap { .. } | ReadError::TruncatedBeforeMetadata { .. })) => {
                errors += 1;
                // The CLI says the same and fails.
                let o = osprey(&["review", p.to_str().unwrap(), "--json"]);
                assert_eq!(o.status.code(), Some(1), "{}", text(&o));
                assert!(String::from_utf8_lossy(&o.stderr).contains(&e.to_string()));
            }
            Err(e) => panic!("cut at {cut}: unexpected {e}"),
            Ok(data) => {
                partial += 1;
                assert!(
                    matches!(data.completeness(), Completeness::Truncated { .. }),
                    "cut at {cut}: {:?}",
                    data.completeness()
                );
                ticks_seen.push(data.timing.len());
                // The report says it is truncated and shows what was read.
                let card = review::scorecard(&data);
                let html = review::report_html(&data, &card, "cut.mcap");
                assert!(html.contains("TRUNCATED log"), "cut at {cut}");
                if data.timing.is_empty() {
                    assert!(html.contains("No scorecard"));
                } else {
                    assert!(html.contains("<figure class=\"plot\" id=\"fig-pos_x\"><svg"));
                }
                // Through the CLI: a report and a warning, exit 0.
                let o = osprey(&["review", p.to_str().unwrap(), "--out", d.to_str().unwrap()]);
                assert!(o.status.success(), "{}", text(&o));
                assert!(String::from_utf8_lossy(&o.stderr).contains("TRUNCATED"));
            }
        }
    }
    assert!(
        errors >= 1 && partial >= 4,
        "{errors} errors, {partial} partial"
    );
    // Later cuts read more.
    assert!(
        ticks_seen.windows(2).all(|w| w[0] <= w[1]),
        "{ticks_seen:?}"
    );
    assert!(
        ticks_seen.last().copied().unwrap_or(0) > 1000,
        "{ticks_seen:?}"
    );
}

#[test]
fn given_a_foreign_mcap_or_a_non_mcap_file_then_the_review_fails_with_a_clear_message() {
    let d = dir("foreign");
    let foreign = d.join("foreign.mcap");
    {
        let f = std::io::BufWriter::new(std::fs::File::create(&foreign).unwrap());
        let mut w = mcap::WriteOptions::new()
            .library("someone-else")
            .create(f)
            .unwrap();
        let ch = w
            .add_channel(0, "/camera/info", "json", &Default::default())
            .unwrap();
        w.write_to_known_channel(
            &mcap::records::MessageHeader {
                channel_id: ch,
                sequence: 1,
                log_time: 1,
                publish_time: 1,
            },
            b"{}",
        )
        .unwrap();
        w.finish().unwrap();
    }
    let text_file = d.join("notes.mcap");
    std::fs::write(&text_file, "hello, this is not a flight log\n").unwrap();
    let empty = d.join("empty.mcap");
    std::fs::write(&empty, b"").unwrap();
    for (p, want) in [
        (&foreign, "not an Osprey flight log"),
        (&text_file, "is not an MCAP file"),
        (&empty, "the file is empty"),
        (&d.join("absent.mcap"), "cannot read"),
    ] {
        for extra in [None, Some("--json")] {
            let mut args = vec!["review", p.to_str().unwrap()];
            args.extend(extra);
            let o = osprey(&args);
            assert_eq!(o.status.code(), Some(1), "{}", text(&o));
            let err = String::from_utf8_lossy(&o.stderr);
            assert!(err.contains(want), "{}: {err}", p.display());
            assert!(o.stdout.is_empty());
        }
    }
    assert!(
        String::from_utf8_lossy(&osprey(&["review", foreign.to_str().unwrap()]).stderr)
            .contains("/camera/info")
    );
    // No report was written for any of them.
    assert!(
        std::fs::read_dir(&d)
            .unwrap()
            .filter_map(Result::ok)
            .all(|e| e.path().extension().is_none_or(|x| x != "html"))
    );
}

/// A second wire-SITL flight for the comparison: the same scenario flown with the paper's
/// gains (so the two scorecards differ).
fn second_flight() -> &'static PathBuf {
    static FLIGHT: OnceLock<PathBuf> = OnceLock::new();
    FLIGHT.get_or_init(|| {
        let d = dir("flight-b");
        let o = osprey(&[
            "sitl",
            "--gains",
            "paper",
            "--no-expect",
            "--log-dir",
            d.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", text(&o));
        std::fs::read_dir(&d)
            .unwrap()
            .filter_map(Result::ok)
            .map(|e| e.path())
            .find(|p| p.extension().is_some_and(|x| x == "mcap"))
            .expect("a flight log")
    })
}

/// The cells of the table `<table id="ID">`, row by row (header row left out).
fn table_cells(html: &str, id: &str) -> Vec<Vec<String>> {
    let start = html
        .find(&format!("<table id=\"{id}\">"))
        .unwrap_or_else(|| panic!("no table {id}"));
    let end = start + html[start..].find("</table>").unwrap();
    html[start..end]
        .split("<tr>")
        .skip(2)
        .map(|row| {
            row.split("<td")
                .skip(1)
                .map(|c| {
                    let c = &c[c.find('>').unwrap() + 1..];
                    c[..c.find("</td>").unwrap()]
                        .replace("&amp;", "&")
                        .replace("&lt;", "<")
                        .replace("&gt;", ">")
                        .replace("&quot;", "\"")
                })
                .collect()
        })
        .collect()
}

#[test]
fn given_two_logs_then_one_report_overlays_them_and_its_diff_table_equals_their_scorecards() {
    let (a, _) = flight();
    let b = second_flight();
    let out = dir("compare");
    let o = osprey(&[
        "review",
        a.to_str().unwrap(),
        b.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let html_path = std::fs::read_dir(&out)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.to_string_lossy().ends_with(".html") && p.to_string_lossy().contains("-vs-"))
        .expect("the comparison report");
    let html = std::fs::read_to_string(&html_path).unwrap();
    assert!(!html.contains("src=\"http") && !html.contains("href=\"http"));

    // The A and B columns are each log's own scorecard, row for row.
    let rows = table_cells(&html, "diff");
    let card = |p: &Path| {
        review::scorecard(&reader::read_file(p).unwrap())
            .unwrap()
            .rows()
    };
    let (ca, cb) = (card(a), card(b));
    assert_eq!(rows.len(), ca.len());
    for ((row, (ka, va)), (kb, vb)) in rows.iter().zip(&ca).zip(&cb) {
        assert_eq!((&row[0], &row[1]), (&ka.to_string(), va));
        assert_eq!((&row[0], &row[2]), (&kb.to_string(), vb));
    }
    let gains = rows.iter().find(|r| r[0] == "gains").unwrap();
    assert_eq!((gains[1].as_str(), gains[2].as_str()), ("default", "paper"));
    let pos = rows.iter().find(|r| r[0] == "pos_rms_m").unwrap();
    let d: f64 = pos[3].parse().unwrap();
    let (x, y): (f64, f64) = (pos[1].parse().unwrap(), pos[2].parse().unwrap());
    assert!((d - (y - x)).abs() < 1e-9, "{pos:?}");

    // Overlaid figures: two flights in each (A blue, B orange); the browser check passes.
    let plots = count(&html, "<figure class=\"plot\"");
    assert_eq!(plots, 8, "figures of the comparison");
    let Some(c) = chromium() else { return };
    let (dom, console) = load(&c, &html_path);
    assert!(console.is_empty(), "console: {console:#?}");
    assert!(
        dom.contains(&format!("plots drawn: {plots} of {plots}")),
        "{}",
        dom.lines()
            .find(|l| l.contains("plot-check"))
            .unwrap_or("(no marker)")
    );
    assert_eq!(count(&dom, "data-drawn=\"yes\""), plots);
}

/// `osprey review LOG --autopilot-log AP` into `out`: asserts the review says it aligned the
/// autopilot's log (format `format`) with an RMS thrust difference under 1e-3 and drew the
/// four autopilot figures; returns the report's path and HTML.
fn review_with_autopilot_log(log: &Path, ap: &Path, out: &Path, format: &str) -> (PathBuf, String) {
    let o = osprey(&[
        "review",
        log.to_str().unwrap(),
        "--autopilot-log",
        ap.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let stdout = String::from_utf8_lossy(&o.stdout);
    let line = stdout
        .lines()
        .find(|l| l.starts_with(&format!("autopilot log: {format}")))
        .unwrap_or_else(|| panic!("{stdout}"));
    let rms: f64 = line.rsplit(' ').next().unwrap().parse().unwrap();
    assert!(rms < 1e-3, "the autopilot took what was sent: {line}");
    let html_path = out.join(format!(
        "{}.html",
        log.file_stem().unwrap().to_string_lossy()
    ));
    let html = std::fs::read_to_string(&html_path).unwrap();
    for id in ["ap-thrust", "ap-pitch", "ap-outputs", "ap-height"] {
        assert!(
            html.contains(&format!("<figure class=\"plot\" id=\"fig-{id}\"")),
            "{id} not drawn"
        );
    }
    (html_path, html)
}

#[test]
fn given_the_emulated_px4s_ulog_then_the_review_aligns_it_and_draws_the_autopilots_side() {
    let (log, card) = flight();
    let ulg = log.with_extension("ulg");
    assert!(ulg.exists(), "no ULog beside {}", log.display());
    // The reference parser reads the emulator's ULog: one vehicle_attitude_setpoint per
    // setpoint the companion sent (but the last few, sent after the controller's last step).
    let py = Command::new("python3")
        .args([
            "-c",
            "import sys, json\nfrom pyulog import ULog\nu = ULog(sys.argv[1])\nprint(json.dumps({d.name: len(d.data['timestamp']) for d in u.data_list}))",
        ])
        .arg(&ulg)
        .output();
    match py {
        Ok(o) if o.status.success() => {
            let v: Value = serde_json::from_slice(&o.stdout).unwrap();
            let sent = card["setpoints_tx"].as_u64().unwrap();
            let taken = v["vehicle_attitude_setpoint"].as_u64().unwrap();
            assert!(
                taken <= sent && sent - taken <= 5,
                "{taken} taken of {sent} sent"
            );
            for topic in [
                "vehicle_attitude",
                "actuator_outputs",
                "vehicle_visual_odometry",
            ] {
                assert!(v[topic].as_u64().unwrap() > 1000, "{topic}: {v}");
            }
            // Osprey's ULog reader and the reference parser agree, topic by topic.
            let ours = review::autopilot::read(&ulg).unwrap();
            for (topic, n) in [
                ("vehicle_attitude_setpoint", ours.setpoints.len()),
                ("vehicle_attitude", ours.attitude.len()),
                ("actuator_outputs", ours.outputs.len()),
                ("vehicle_visual_odometry", ours.vision.len()),
            ] {
                assert_eq!(v[topic].as_u64(), Some(n as u64), "{topic}");
            }
        }
        _ => {
            assert!(
                std::env::var("CI").is_err(),
                "python3 with pyulog is required in CI (.ci/run installs it)"
            );
            eprintln!(
                "SKIPPED (pyulog part): python3 with `pyulog` not found (pip install pyulog)"
            );
        }
    }
    let out = dir("autopilot-log");
    let (html_path, html) = review_with_autopilot_log(log, &ulg, &out, "PX4 ULog");
    if let Some(c) = chromium() {
        let plots = count(&html, "<figure class=\"plot\"");
        let (dom, console) = load(&c, &html_path);
        assert!(console.is_empty(), "console: {console:#?}");
        assert!(dom.contains(&format!("plots drawn: {plots} of {plots}")));
    }

    // A file that is no DataFlash log is refused by name, and the review goes on without it.
    let bin = out.join("flight.bin");
    std::fs::write(&bin, b"not a log").unwrap();
    let o = osprey(&[
        "review",
        log.to_str().unwrap(),
        "--autopilot-log",
        bin.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("not a readable DataFlash log"),
        "{}",
        text(&o)
    );
}

/// pymavlink's DFReader over `bin`: per message type, the count and the sum of one field.
const DFREADER: &str = r#"
import sys, json
from pymavlink import DFReader
r = DFReader.DFReader_binary(sys.argv[1])
field = {"GUIA": "Thrust", "ATT": "Pitch", "RCOU": "C1", "VISP": "PZ"}
out = {k: [0, 0.0] for k in field}
while True:
    m = r.recv_msg()
    if m is None:
        break
    t = m.get_type()
    if t in field:
        out[t][0] += 1
        out[t][1] += float(getattr(m, field[t]))
print(json.dumps(out))
"#;

#[test]
fn given_the_emulated_ardupilots_dataflash_log_then_pymavlink_agrees_and_the_review_aligns_it() {
    let d = dir("flight-ardupilot");
    let o = osprey(&[
        "sitl",
        "--autopilot",
        "ardupilot",
        "--json",
        "--log-dir",
        d.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", text(&o));
    let card: Value = serde_json::from_slice(&o.stdout).unwrap();
    let log = std::fs::read_dir(&d)
        .unwrap()
        .filter_map(Result::ok)
        .map(|e| e.path())
        .find(|p| p.extension().is_some_and(|x| x == "mcap"))
        .expect("a flight log");
    let bin = log.with_extension("bin");
    assert!(bin.exists(), "no DataFlash log beside {}", log.display());
    let ours = review::autopilot::read(&bin).unwrap();
    assert_eq!(ours.format, "ArduPilot DataFlash", "nothing skipped");
    let sent = card["setpoints_tx"].as_u64().unwrap();
    let taken = ours.setpoints.len() as u64;
    assert!(
        taken <= sent && sent - taken <= 5,
        "{taken} taken of {sent} sent"
    );
    match Command::new("python3")
        .args(["-c", DFREADER])
        .arg(&bin)
        .output()
    {
        Ok(o) if o.status.success() => {
            let v: Value = serde_json::from_slice(&o.stdout).unwrap();
            // Osprey's reader and the reference parser agree message by message: the same
            // counts, and the same sums of one field of each (pitch back from the quaternion
            // the review builds, so the Euler convention is checked too).
            let sum = |xs: &mut dyn Iterator<Item = f64>| xs.sum::<f64>();
            let rows: [(&str, usize, f64); 4] = [
                (
                    "GUIA",
                    ours.setpoints.len(),
                    sum(&mut ours.setpoints.iter().map(|(_, _, th)| *th)),
                ),
                (
                    "ATT",
                    ours.attitude.len(),
                    sum(&mut ours
                        .attitude
                        .iter()
                        .map(|(_, q)| q.euler_angles().1.to_degrees())),
                ),
                (
                    "RCOU",
                    ours.outputs.len(),
                    sum(&mut ours.outputs.iter().map(|(_, c)| c[0])),
                ),
                (
                    "VISP",
                    ours.vision.len(),
                    sum(&mut ours.vision.iter().map(|(_, p)| p.z)),
                ),
            ];
            for (ty, n, s) in rows {
                assert!(n > 1000, "{ty}: {n}");
                assert_eq!(v[ty][0].as_u64(), Some(n as u64), "{ty} count");
                let theirs = v[ty][1].as_f64().unwrap();
                assert!(
                    (s - theirs).abs() <= 1e-6 * theirs.abs().max(1.0),
                    "{ty}: ours {s}, pymavlink {theirs}"
                );
            }
        }
        _ => {
            assert!(
                std::env::var("CI").is_err(),
                "python3 with pymavlink is required in CI (.ci/run installs it)"
            );
            eprintln!(
                "SKIPPED (pymavlink part): python3 with `pymavlink` not found (pip install pymavlink)"
            );
        }
    }
    let out = dir("autopilot-log-ardupilot");
    let (_, html) = review_with_autopilot_log(&log, &bin, &out, "ArduPilot DataFlash");
    assert!(html.contains("PWM µs"), "RCOU drawn in its unit");
}

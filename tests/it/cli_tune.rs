//! `osprey tune` through the binary (issue 10's acceptance, on the reduced `--quick` sweep:
//! the default 208-flight sweep is too slow for a debug build in CI; docs/src/tuning.md
//! records the default sweep's figures): the recommended bounds contain
//! every true total mass, the recommendation beats the paper's [0.8, 1.8] kg on the 0.5 kg
//! case (whose 1.84 kg is outside it) and says so, the snippet is a valid config of exactly
//! that setting, the CSV and the heatmap are written. `--from-log` centres the sweep on the
//! mass a (real MCAP) flight log identified.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use osprey::config::Config;
use osprey::log::{ClockEpoch, FlightLog, LogMetadata, LogOptions, Tick};
use osprey::time::Stamp;

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("cli_tune")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn osprey(args: &[&str]) -> Output {
    let o = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(args)
        .output()
        .expect("run osprey");
    eprintln!(
        "{}\n{}",
        String::from_utf8_lossy(&o.stdout),
        String::from_utf8_lossy(&o.stderr)
    );
    o
}

/// The numbers of "label [a, b] kg".
fn bounds_after(text: &str, label: &str) -> (f64, f64) {
    let line = text
        .lines()
        .find(|l| l.starts_with(label))
        .unwrap_or_else(|| panic!("no line starting {label:?}"));
    let inner = line
        .split_once('[')
        .and_then(|(_, r)| r.split_once(']'))
        .map(|(b, _)| b)
        .unwrap();
    let (a, b) = inner.split_once(", ").unwrap();
    (a.parse().unwrap(), b.parse().unwrap())
}

fn true_masses(text: &str) -> Vec<f64> {
    let line = text
        .lines()
        .find_map(|l| l.strip_prefix("true total masses: "))
        .expect("true masses line");
    line.trim_end_matches(" kg")
        .split(", ")
        .map(|m| m.parse().unwrap())
        .collect()
}

/// The config snippet after the paste marker.
fn snippet(text: &str) -> Config {
    let (_, s) = text
        .split_once("# paste into the vehicle config (osprey tune):\n")
        .expect("snippet marker");
    let s: String = s
        .lines()
        .take_while(|l| !l.starts_with("wrote "))
        .map(|l| format!("{l}\n"))
        .collect();
    Config::from_toml_str(&s, Path::new("snippet")).unwrap()
}

#[test]
fn given_the_quick_sweep_then_the_recommended_bounds_contain_every_mass_and_beat_the_papers() {
    let d = dir("quick");
    let o = osprey(&["tune", "--quick", "--out-dir", d.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0));
    let out = String::from_utf8(o.stdout).unwrap();
    let masses = true_masses(&out);
    assert_eq!(
        masses,
        [1.34, 1.84],
        "the simulated vehicle empty and with 0.5 kg"
    );
    let (lo, hi) = bounds_after(&out, "recommended: ");
    for m in &masses {
        assert!((lo..=hi).contains(m), "[{lo}, {hi}] misses {m} kg");
    }
    assert_eq!(bounds_after(&out, "paper's bounds: "), (0.8, 1.8));
    // The comparison on the case outside the paper's bounds, as printed.
    let line = out
        .lines()
        .find(|l| l.starts_with("on hover-reach-0.50kg") && l.contains("outside [0.8, 1.8] kg"))
        .expect("comparison line");
    let num = |after: &str| -> f64 {
        line.split_once(after)
            .unwrap()
            .1
            .split([' ', ':'])
            .next()
            .unwrap()
            .parse()
            .unwrap()
    };
    let (ours, paper) = (num("recommended cost "), num("vs paper's bounds "));
    assert!(ours < paper, "{line}");
    assert!(line.ends_with("recommended is better"), "{line}");

    // The snippet is a valid config holding the recommended setting.
    let cfg = snippet(&out);
    assert!(cfg.validate().is_empty(), "{:?}", cfg.validate());
    assert_eq!(
        (cfg.position.mass_min_kg, cfg.position.mass_max_kg),
        (lo, hi)
    );

    // The CSV: a header and one row per setting, ranked; the heatmap: one cell per grid point.
    let csv = std::fs::read_to_string(d.join("tune.csv")).unwrap();
    let rows: Vec<&str> = csv.lines().collect();
    assert_eq!(rows.len(), 1 + 8, "{csv}");
    assert!(rows[0].starts_with("rank,stage,mass_min_kg,mass_max_kg,rho_m,"));
    let first: Vec<&str> = rows[1].split(',').collect();
    assert_eq!(first[0], "1");
    assert_eq!(
        (
            first[2].parse::<f64>().unwrap(),
            first[3].parse::<f64>().unwrap()
        ),
        (lo, hi)
    );
    assert!(rows.iter().any(|r| r.contains(",paper,0.8,1.8,")));
    let svg = std::fs::read_to_string(d.join("tune-heatmap.svg")).unwrap();
    assert!(svg.starts_with("<svg xmlns=\"http://www.w3.org/2000/svg\""));
    assert_eq!(svg.matches("class=\"cell\"").count(), 6);
}

/// A flight log as the runtime writes it: `ground_s` on the ground, then airborne at 1 m with
/// m̂ around `mass_kg` and ω̂_ζ around 0.05 m/s².
fn write_log(path: &Path, mass_kg: f64, ground_s: f64, air_s: f64) {
    let n = ((ground_s + air_s) * 120.0) as u64;
    let opts = LogOptions {
        queue_len: n as usize + 100,
        ..LogOptions::default()
    };
    let meta = LogMetadata::new("tune-from-log", "real", &Config::default(), None).unwrap();
    let epoch = ClockEpoch {
        stamp: Stamp { ns: 0 },
        unix_ns: 1_700_000_000_000_000_000,
    };
    let log = FlightLog::create(path, &meta, epoch, &opts).unwrap();
    let tx = log.sender();
    for seq in 0..n {
        let t = seq as f64 / 120.0;
        let mut tick = Tick::example(seq, Stamp::from_secs_f64(t));
        tick.estimate.pos_w_m.z = if t < ground_s { 0.0 } else { 1.0 };
        // Before take-off m̂ sits at its initial value; in the air it wobbles about the truth.
        tick.adaptive.mass_kg = if t < ground_s {
            1.65
        } else {
            mass_kg + 0.01 * (t * 3.0).sin()
        };
        tick.adaptive.omega_hat[0] = 0.05 * (t * 7.0).sin();
        tx.tick(&tick).unwrap();
    }
    log.finish().unwrap();
}

#[test]
fn given_a_flight_log_when_tuned_from_it_then_the_sweep_is_centred_on_its_mass() {
    let d = dir("from_log");
    let log = d.join("flight.mcap");
    write_log(&log, 1.6, 3.0, 12.0);
    let o = osprey(&[
        "tune",
        "--quick",
        "--duration-s",
        "20",
        "--from-log",
        log.to_str().unwrap(),
        "--out-dir",
        d.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0));
    let out = String::from_utf8(o.stdout).unwrap();
    let centre = out.lines().find(|l| l.starts_with("centre: ")).unwrap();
    // The median of the airborne samples after the settling time (the ground's 1.65 is out).
    assert!(centre.starts_with("centre: mass 1.60"), "{centre}");
    assert!(centre.contains("identified in"), "{centre}");
    // d from the disturbance level: the 95th percentile of |ω̂_ζ| ≈ 0.05 m/s².
    let d_level: f64 = centre
        .split_once(" d ")
        .unwrap()
        .1
        .split(' ')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    assert!((0.04..=0.05).contains(&d_level), "{centre}");
    // The simulated vehicle flew that mass, empty and with 0.5 kg.
    let masses = true_masses(&out);
    assert!(
        (masses[0] - 1.6).abs() < 0.011 && (masses[1] - 2.1).abs() < 0.011,
        "{masses:?}"
    );
    let (lo, hi) = bounds_after(&out, "recommended: ");
    assert!(masses.iter().all(|m| (lo..=hi).contains(m)), "[{lo}, {hi}]");
}

#[test]
fn given_a_log_without_a_flight_when_tuned_from_it_then_it_says_why() {
    let d = dir("no_flight");
    let log = d.join("ground.mcap");
    write_log(&log, 1.6, 4.0, 0.0);
    let o = osprey(&["tune", "--quick", "--from-log", log.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("airborne samples"), "{err}");
    let o = osprey(&["tune", "--from-log", "Cargo.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("not an MCAP file"));
}

#[test]
fn given_an_unknown_autopilot_when_tuned_then_it_is_a_usage_error_naming_the_choices() {
    let d = dir("bad-autopilot");
    for bad in ["betaflight", "px4-sitl:"] {
        let o = osprey(&[
            "tune",
            "--quick",
            "--autopilot",
            bad,
            "--out-dir",
            d.to_str().unwrap(),
        ]);
        assert_eq!(o.status.code(), Some(2), "{bad}");
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(
            err.contains("--autopilot") && err.contains("px4-sitl:PATH"),
            "{bad}: {err}"
        );
        assert!(!d.join("tune.csv").exists(), "{bad}: nothing flown");
    }
}

/// `--shard I/N` and `osprey tune merge` (issue [campaigns]): stage 1 in three shards,
/// merged; stage 2 in three shards planned from that merge, merged: the unsharded sweep's
/// tune.csv and heatmap, byte for byte. Parts of another sweep, a missing shard, or a
/// stage 2 planned from another stage 1 are refused (exit 2), named.
#[test]
fn given_a_sweep_flown_in_shards_when_merged_then_the_csv_is_the_unsharded_ones() {
    let q = ["--quick", "--duration-s", "20"];
    let run = |extra: &[&str], out: &Path| {
        let mut a = vec!["tune"];
        a.extend_from_slice(&q);
        a.extend_from_slice(extra);
        a.extend(["--out-dir", out.to_str().unwrap()]);
        osprey(&a)
    };
    let whole = dir("whole");
    assert_eq!(run(&[], &whole).status.code(), Some(0));
    let merge = |dirs: &[PathBuf], out: &Path| {
        let mut a = vec!["tune", "merge"];
        let names: Vec<String> = dirs.iter().map(|d| d.display().to_string()).collect();
        a.extend(names.iter().map(String::as_str));
        a.extend_from_slice(&q);
        a.extend(["--out-dir", out.to_str().unwrap()]);
        osprey(&a)
    };
    let s1: Vec<PathBuf> = (1..=3).map(|i| dir(&format!("s1-{i}"))).collect();
    for (i, d) in s1.iter().enumerate() {
        let o = run(&["--shard", &format!("{}/3", i + 1)], d);
        assert_eq!(o.status.code(), Some(0));
        assert!(String::from_utf8_lossy(&o.stdout).contains("stage 1 shard"));
    }
    // Two of three: refused.
    let m1 = dir("m1");
    let o = merge(&s1[..2], &m1);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("shard 3/3 is missing"));
    let o = merge(&s1, &m1);
    assert_eq!(o.status.code(), Some(0));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(out.contains("stage 1 merged from 3 shards"), "{out}");
    let stage1 = m1.join("tune-stage1.json");
    assert!(stage1.exists());
    let s2: Vec<PathBuf> = (1..=3).map(|i| dir(&format!("s2-{i}"))).collect();
    for (i, d) in s2.iter().enumerate() {
        let o = run(
            &[
                "--shard",
                &format!("{}/3", i + 1),
                "--stage1",
                stage1.to_str().unwrap(),
            ],
            d,
        );
        assert_eq!(o.status.code(), Some(0));
        assert!(String::from_utf8_lossy(&o.stdout).contains("stage 2 shard"));
    }
    let m2 = dir("m2");
    let o = merge(&s2, &m2);
    assert_eq!(o.status.code(), Some(0));
    for f in ["tune.csv", "tune-heatmap.svg"] {
        assert_eq!(
            std::fs::read(whole.join(f)).unwrap(),
            std::fs::read(m2.join(f)).unwrap(),
            "{f} of the merged shards differs from the unsharded sweep's"
        );
    }
    // A stage-1 shard among stage-2 ones, or the same shards merged under other options.
    let o = merge(
        &[s2[0].clone(), s2[1].clone(), s1[2].clone()],
        &dir("mixed"),
    );
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("merge one stage at a time"));
    let o = osprey(&[
        "tune",
        "merge",
        s2[0].to_str().unwrap(),
        s2[1].to_str().unwrap(),
        s2[2].to_str().unwrap(),
        "--quick",
        "--duration-s",
        "21",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("merge with the options"));
}

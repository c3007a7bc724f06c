//! `osprey sitl --suite FILE --seeds A..B --jobs J --fast` (issue [campaigns]): every
//! scenario × seed, the summary (mean / p95 / worst per scenario and key, the failed checks)
//! in suite.json and suite.csv, the same bytes whatever the job count; exit 1 when a check
//! failed, 2 for a bad suite.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn osprey(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run osprey")
}

fn dir(name: &str) -> PathBuf {
    let d = Path::new(env!("CARGO_TARGET_TMPDIR"))
        .join("sitl_suite")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn suite(out: &Path, jobs: &str, extra: &[&str]) -> Output {
    let mut args = vec![
        "sitl",
        "--fast",
        "--suite",
        "sitl/suites/builtin.toml",
        "--seeds",
        "1..3",
        "--jobs",
        jobs,
        "--log-dir",
        out.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    osprey(&args)
}

#[test]
fn given_the_built_in_suite_then_every_flight_is_summarised_and_the_summary_does_not_depend_on_the_jobs()
 {
    let (a, b) = (dir("one-job"), dir("two-jobs"));
    let junit = a.join("suite.xml");
    let o = suite(&a, "1", &["--junit", junit.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    let table = String::from_utf8_lossy(&o.stdout);
    eprintln!("{table}{err}");
    assert!(
        table.contains("9 flights, 0 with a failed check"),
        "{table}"
    );
    for sc in ["paper-lemniscate", "paper-minsnap", "hover-payload-steps"] {
        assert!(table.contains(sc), "{table}");
    }
    let o = suite(&b, "2", &[]);
    assert_eq!(o.status.code(), Some(0));
    let ja = std::fs::read(a.join("suite.json")).unwrap();
    let jb = std::fs::read(b.join("suite.json")).unwrap();
    assert_eq!(ja, jb, "suite.json differs between --jobs 1 and 2");
    assert_eq!(
        std::fs::read(a.join("suite.csv")).unwrap(),
        std::fs::read(b.join("suite.csv")).unwrap()
    );
    let v: serde_json::Value = serde_json::from_slice(&ja).unwrap();
    assert_eq!(v["flights"], 9);
    let rms = &v["stats"]["paper-minsnap"]["pos_rms_m"];
    assert_eq!(rms["n"], 3);
    let (mean, p95, worst) = (
        rms["mean"].as_f64().unwrap(),
        rms["p95"].as_f64().unwrap(),
        rms["worst"].as_f64().unwrap(),
    );
    assert!(
        mean > 0.0 && mean <= p95 && p95 <= worst && worst <= 0.03,
        "{rms}"
    );
    // Three seeds, three different flights (the seed moves the noise).
    let csv = String::from_utf8(std::fs::read(a.join("suite.csv")).unwrap()).unwrap();
    assert!(csv.starts_with("scenario,key,n,mean,p95,worst\n"), "{csv}");
    assert!(csv.contains("paper-lemniscate,pos_rms_m,3,"), "{csv}");
    // One JUnit case per scenario × seed × check: 3 × 3 × 4.
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.contains("tests=\"36\" failures=\"0\""), "{xml}");
}

#[test]
fn given_a_check_that_fails_on_some_seeds_then_the_suite_lists_them_and_exits_1() {
    let d = dir("failing");
    let o = suite(&d, "2", &["--expect", "pos_rms_m<=0.001"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(1), "{err}");
    let table = String::from_utf8_lossy(&o.stdout);
    assert!(
        table.contains("9 flights, 9 with a failed check"),
        "{table}"
    );
    assert!(
        table.contains("paper-minsnap seed 2: FAIL pos_rms_m<=0.001: pos_rms_m is"),
        "{table}"
    );
}

#[test]
fn given_a_bad_suite_or_seed_range_then_the_exit_is_2() {
    let d = dir("bad");
    let f = d.join("suite.toml");
    std::fs::write(&f, "scenarios = [\"no-such-scenario\"]\n").unwrap();
    let o = osprey(&["sitl", "--fast", "--suite", f.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("no-such-scenario"));
    let o = osprey(&[
        "sitl",
        "--fast",
        "--suite",
        "sitl/suites/builtin.toml",
        "--seeds",
        "5..1",
    ]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("--seeds \"5..1\""));
}

#[test]
fn given_four_shards_then_merge_gives_the_unsharded_suite_json_byte_for_byte() {
    let whole = dir("whole");
    let run = |out: &Path, extra: &[&str]| {
        let mut a = vec![
            "sitl",
            "--fast",
            "--suite",
            "sitl/suites/builtin.toml",
            "--seeds",
            "1..6",
            "--log-dir",
            out.to_str().unwrap(),
        ];
        a.extend_from_slice(extra);
        osprey(&a)
    };
    let o = run(&whole, &[]);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    let shards: Vec<PathBuf> = (1..=4).map(|i| dir(&format!("shard{i}"))).collect();
    let mut held = 0;
    for (i, d) in shards.iter().enumerate() {
        let s = format!("{}/4", i + 1);
        let o = run(d, &["--shard", &s, "--jobs", "1"]);
        assert_eq!(
            o.status.code(),
            Some(0),
            "{}",
            String::from_utf8_lossy(&o.stderr)
        );
        let out = String::from_utf8_lossy(&o.stdout);
        assert!(
            out.contains(&format!("shard {s} of a 18-flight suite")),
            "{out}"
        );
        let r: serde_json::Value =
            serde_json::from_slice(&std::fs::read(d.join("flights.json")).unwrap()).unwrap();
        held += r["flights"].as_array().unwrap().len();
    }
    // Round-robin over 18 flights: 5, 5, 4, 4.
    assert_eq!(held, 18);
    let merged = dir("merged");
    let junit = merged.join("suite.xml");
    let mut a = vec!["sitl", "merge"];
    // Any order: merge sorts.
    let names: Vec<String> = shards
        .iter()
        .rev()
        .map(|d| d.display().to_string())
        .collect();
    a.extend(names.iter().map(String::as_str));
    a.extend([
        "--log-dir",
        merged.to_str().unwrap(),
        "--junit",
        junit.to_str().unwrap(),
    ]);
    let o = osprey(&a);
    assert_eq!(
        o.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert_eq!(
        std::fs::read(whole.join("suite.json")).unwrap(),
        std::fs::read(merged.join("suite.json")).unwrap(),
        "merged suite.json differs from the unsharded run's"
    );
    assert_eq!(
        std::fs::read(whole.join("suite.csv")).unwrap(),
        std::fs::read(merged.join("suite.csv")).unwrap()
    );
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.contains("tests=\"72\" failures=\"0\""), "{xml}");

    // Three of four shards, or a shard of another plan: refused, exit 2, named.
    let o = osprey(&["sitl", "merge", &names[0], &names[1], &names[2]]);
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("is missing"));
    let other = dir("other-plan");
    let o = osprey(&[
        "sitl",
        "--fast",
        "--suite",
        "sitl/suites/builtin.toml",
        "--seeds",
        "1..5",
        "--shard",
        "4/4",
        "--log-dir",
        other.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(0));
    let o = osprey(&[
        "sitl",
        "merge",
        &names[1],
        &names[2],
        &names[3],
        other.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("different suites, seeds, checks"), "{err}");
    // --shard without a suite is a usage error.
    let o = osprey(&["sitl", "--fast", "--shard", "1/2"]);
    assert_eq!(o.status.code(), Some(2));
}

#[test]
fn given_a_randomized_scenario_then_every_seed_flies_its_own_draws_and_records_them() {
    let d = dir("monte-carlo");
    let o = osprey(&[
        "sitl",
        "--fast",
        "--suite",
        "sitl/suites/monte-carlo.toml",
        "--seeds",
        "1..4",
        "--log-dir",
        d.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    let r: serde_json::Value =
        serde_json::from_slice(&std::fs::read(d.join("flights.json")).unwrap()).unwrap();
    let flights = r["flights"].as_array().unwrap();
    assert_eq!(flights.len(), 4);
    let rms: Vec<f64> = flights
        .iter()
        .map(|f| f["card"]["pos_rms_m"].as_f64().unwrap())
        .collect();
    let loss: Vec<f64> = flights
        .iter()
        .map(|f| f["draws"]["thrust_loss"].as_f64().unwrap())
        .collect();
    for w in rms.windows(2) {
        assert_ne!(w[0], w[1], "{rms:?}");
    }
    assert!(loss.iter().all(|l| (0.0..=0.08).contains(l)), "{loss:?}");
    for key in [
        "wind_m_s",
        "payload_mass_scale",
        "mocap_latency_s",
        "link1_length_scale",
    ] {
        assert!(
            flights[0]["draws"][key].is_f64(),
            "{key}: {}",
            flights[0]["draws"]
        );
    }
}

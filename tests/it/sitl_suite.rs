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

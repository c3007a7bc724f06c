//! `osprey sitl` as a gate in a lab's CI (issue [campaigns]): a scenario's `[expect]` table
//! and `--expect KEY OP VALUE` are judged on the scorecard; exit 0 when all hold, 1 when any
//! fails (each violation named with its value and bound), 2 for a usage error; `--junit FILE`
//! writes JUnit XML, read back here by a JUnit XML parser (python `junitparser`; `.ci/run`
//! installs it; without it that part says it skipped, and fails under CI=true).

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
        .join("sitl_expect")
        .join(name);
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The built-in lemniscate with its `[expect]` table replaced by `table`.
fn lemniscate_expecting(d: &Path, table: &str) -> PathBuf {
    let text = std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("sitl/scenarios/paper-lemniscate.toml"),
    )
    .unwrap();
    let body = text.split("\n[expect]").next().unwrap();
    let p = d.join("strict.toml");
    std::fs::write(&p, format!("{body}\n[expect]\n{table}")).unwrap();
    p
}

/// (tests, failures, names of the failed cases) as python `junitparser` reads the file, or
/// `None` (printed as skipped) where it is not installed.
fn junit_read(path: &Path) -> Option<(usize, usize, Vec<String>)> {
    let script = r#"
import sys
from junitparser import JUnitXml, Failure
xml = JUnitXml.fromfile(sys.argv[1])
tests = failures = 0
names = []
for suite in xml:
    for case in suite:
        tests += 1
        if any(isinstance(r, Failure) for r in case.result):
            failures += 1
            names.append(case.name)
print(tests)
print(failures)
for n in names:
    print(n)
"#;
    let o = Command::new("python3")
        .args(["-c", script])
        .arg(path)
        .output()
        .expect("run python3");
    let err = String::from_utf8_lossy(&o.stderr);
    if !o.status.success() && err.contains("No module named 'junitparser'") {
        assert!(
            std::env::var("CI").as_deref() != Ok("true"),
            "CI=true but python junitparser is missing: .ci/run installs it"
        );
        eprintln!("junit check: SKIPPED (pip install junitparser)");
        return None;
    }
    assert!(
        o.status.success(),
        "junitparser could not read the file: {err}"
    );
    let out = String::from_utf8(o.stdout).unwrap();
    let mut lines = out.lines();
    let tests = lines.next().unwrap().parse().unwrap();
    let failures = lines.next().unwrap().parse().unwrap();
    Some((tests, failures, lines.map(str::to_string).collect()))
}

#[test]
fn given_an_expectation_the_flight_cannot_meet_then_exit_1_names_it_and_the_junit_file_has_one_failure()
 {
    let d = dir("fails");
    let scenario = lemniscate_expecting(
        &d,
        "pos_rms_m = \"<= 0.001\"\nfailsafes = \"== none\"\ncrashed = \"== false\"\n",
    );
    let junit = d.join("report.xml");
    let o = osprey(&[
        "sitl",
        "--fast",
        "--json",
        "--scenario",
        scenario.to_str().unwrap(),
        "--expect",
        "pos_rms_pickdrop_m<=0.05",
        "--junit",
        junit.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    eprintln!("{err}");
    assert_eq!(o.status.code(), Some(1), "{err}");
    // The scorecard is still the one JSON object on stdout.
    let card: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let rms = card["pos_rms_m"].as_f64().unwrap();
    assert!(rms > 0.001);
    // The violation, named with its value and bound; the others hold.
    assert!(
        err.contains(&format!(
            "FAIL pos_rms_m<=0.001: pos_rms_m is {rms:.4} (bound <= 0.001)"
        )),
        "{err}"
    );
    assert!(err.contains("ok   failsafes==none"), "{err}");
    assert!(err.contains("ok   pos_rms_pickdrop_m<=0.05"), "{err}");
    assert!(err.contains("expect: 3 of 4 checks hold; FAILED"), "{err}");
    let xml = std::fs::read_to_string(&junit).unwrap();
    assert!(xml.contains("tests=\"4\" failures=\"1\""), "{xml}");
    if let Some((tests, failures, failed)) = junit_read(&junit) {
        assert_eq!((tests, failures), (4, 1), "{xml}");
        assert_eq!(failed, ["paper-lemniscate seed 1: pos_rms_m<=0.001"]);
    }
}

#[test]
fn given_a_built_in_scenario_then_its_own_expectations_hold_and_the_exit_is_0() {
    let d = dir("holds");
    let junit = d.join("report.xml");
    let o = osprey(&[
        "sitl",
        "--fast",
        "--scenario",
        "paper-minsnap",
        "--junit",
        junit.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(err.contains("expect: 4 of 4 checks hold"), "{err}");
    if let Some((tests, failures, _)) = junit_read(&junit) {
        assert_eq!((tests, failures), (4, 0));
    }
}

#[test]
fn given_a_bad_expectation_then_the_exit_is_2_and_nothing_flies() {
    let d = dir("usage");
    for (expect, says) in [
        ("pos_rmss<=0.03", "no scorecard key \"pos_rmss\""),
        ("pos_rms_m=0.03", "expected KEY OP VALUE"),
        ("pos_rms_m<=three", "is a number"),
        ("failsafes<none", "only == and != compare it"),
    ] {
        let o = osprey(&[
            "sitl",
            "--fast",
            "--scenario",
            "paper-minsnap",
            "--expect",
            expect,
        ]);
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{expect}: {err}");
        assert!(err.contains(says), "{expect}: {err}");
        assert!(o.stdout.is_empty(), "nothing flew: {:?}", o.stdout);
    }
    // A scenario file whose [expect] table is bad is refused the same way.
    let scenario = lemniscate_expecting(&d, "pos_rms = \"<= 0.03\"\n");
    let o = osprey(&["sitl", "--fast", "--scenario", scenario.to_str().unwrap()]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("[expect]") && err.contains("\"pos_rms\""),
        "{err}"
    );
}

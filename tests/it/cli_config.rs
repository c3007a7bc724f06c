//! `osprey config …` end to end: the real binary, real files, exit codes and messages.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn osprey(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_osprey"))
        .args(args)
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .output()
        .expect("run osprey")
}

fn write_tmp(name: &str, text: &str) -> PathBuf {
    let dir = Path::new(env!("CARGO_TARGET_TMPDIR")).join("cli_config");
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join(name);
    std::fs::write(&p, text).unwrap();
    p
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

#[test]
fn shipped_vehicle_config_checks_ok() {
    let o = osprey(&["config", "check", "hw/f450-xh430.toml"]);
    assert_eq!(o.status.code(), Some(0), "stderr: {}", stderr(&o));
}

#[test]
fn negative_mass_exits_2_naming_key_value_and_line() {
    let p = write_tmp(
        "neg_mass.toml",
        "[vehicle]\nname = \"x\"\nquad_mass_kg = -1.2\n",
    );
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("vehicle.quad_mass_kg"), "{e}");
    assert!(e.contains("-1.2"), "{e}");
    assert!(e.contains("line 3"), "{e}");
    assert!(e.contains("kg"), "{e}");
}

#[test]
fn unknown_key_exits_2_naming_key_and_line() {
    let p = write_tmp("unknown.toml", "[mocap]\nup_axis = \"z\"\nupaxis = \"z\"\n");
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("unknown field `upaxis`"), "{e}");
    assert!(e.contains("line 3"), "{e}");
}

#[test]
fn unknown_section_exits_2() {
    let p = write_tmp("unknown_section.toml", "[vehicel]\nname = \"x\"\n");
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("vehicel"), "{}", stderr(&o));
}

#[test]
fn malformed_toml_exits_2_naming_the_line() {
    let p = write_tmp(
        "malformed.toml",
        "[vehicle]\nlink1_m = 0.13\nlink2_m = = 0.1\n",
    );
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("line 3"), "{}", stderr(&o));
}

#[test]
fn wrong_type_and_bad_enum_exit_2() {
    let p = write_tmp("wrong_type.toml", "[vehicle]\nlink1_m = \"13 cm\"\n");
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("line 2"), "{}", stderr(&o));
    let p = write_tmp("bad_enum.toml", "[autopilot]\nprofile = \"betaflight\"\n");
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("px4"), "{}", stderr(&o));
}

#[test]
fn nan_and_crossed_bounds_are_rejected() {
    let p = write_tmp(
        "nan.toml",
        "[position]\nmass_min_kg = nan\n[mocap]\nexpected_rate_hz = inf\n",
    );
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    let e = stderr(&o);
    assert!(e.contains("position.mass_min_kg"), "{e}");
    assert!(e.contains("mocap.expected_rate_hz"), "{e}");
    let p = write_tmp(
        "crossed.toml",
        "[position]\nmass_min_kg = 1.8\nmass_max_kg = 0.8\n",
    );
    let o = osprey(&["config", "check", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("position.mass_max_kg"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn missing_file_exits_2() {
    let o = osprey(&["config", "check", "no/such/file.toml"]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("no/such/file.toml"), "{}", stderr(&o));
}

#[test]
fn show_fills_defaults_and_round_trips() {
    let p = write_tmp("partial.toml", "[position]\nmass_max_kg = 2.5\n");
    let o = osprey(&["config", "show", p.to_str().unwrap()]);
    assert_eq!(o.status.code(), Some(0), "{}", stderr(&o));
    let shown = String::from_utf8(o.stdout).unwrap();
    assert!(shown.contains("mass_max_kg = 2.5"), "{shown}");
    // A default the file never mentioned is filled in.
    assert!(shown.contains("data_port = 1511"), "{shown}");
    // What `show` prints is itself a valid config that means the same thing.
    let again = write_tmp("shown.toml", &shown);
    let o2 = osprey(&["config", "show", again.to_str().unwrap()]);
    assert_eq!(String::from_utf8(o2.stdout).unwrap(), shown);
}

#[test]
fn show_without_file_prints_defaults() {
    let o = osprey(&["config", "show"]);
    assert_eq!(o.status.code(), Some(0));
    let shown = String::from_utf8(o.stdout).unwrap();
    assert!(
        shown.contains("[vehicle]") && shown.contains("mass_min_kg = 0.8"),
        "{shown}"
    );
}

#[test]
fn version_carries_the_git_revision_and_usage_errors_exit_2() {
    let o = osprey(&["--version"]);
    assert_eq!(o.status.code(), Some(0));
    let v = String::from_utf8(o.stdout).unwrap();
    // "osprey 0.1.0 (<rev>)": a hex revision, or "unknown" outside a git checkout.
    let rev = v
        .split('(')
        .nth(1)
        .and_then(|r| r.split(')').next())
        .unwrap_or("");
    let rev = rev.trim_end_matches("-dirty");
    assert!(
        rev == "unknown" || (rev.len() >= 7 && rev.chars().all(|c| c.is_ascii_hexdigit())),
        "{v}"
    );
    assert_eq!(osprey(&["no-such-command"]).status.code(), Some(2));
    assert_eq!(osprey(&["config", "check"]).status.code(), Some(2));
    assert_eq!(osprey(&["--help"]).status.code(), Some(0));
}

#[test]
fn docs_config_reference_is_the_generated_one() {
    let o = osprey(&["config", "reference"]);
    assert_eq!(o.status.code(), Some(0));
    let generated = String::from_utf8(o.stdout).unwrap();
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/src/configuration.md");
    let doc = std::fs::read_to_string(&path).unwrap();
    let begin = "<!-- config-reference:begin -->\n";
    let end = "<!-- config-reference:end -->";
    let start = doc
        .find(begin)
        .expect("docs/src/configuration.md has the begin marker")
        + begin.len();
    let stop = doc
        .find(end)
        .expect("docs/src/configuration.md has the end marker");
    assert_eq!(
        &doc[start..stop],
        generated,
        "docs/src/configuration.md's config reference is stale: replace the lines between its \
         markers with `osprey config reference`"
    );
}

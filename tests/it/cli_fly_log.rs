//! `osprey fly` refuses a log directory that cannot take the flight log (issue 11
//! durability) before it touches any device: exit 2, the directory named, no preflight.
//! (The runtime refuses as well; in-flight disk-full handling: `sitl/tests/it/wire_durability.rs`.)

use std::process::Command;

#[test]
fn given_a_log_dir_under_a_file_then_fly_refuses_before_any_device() {
    let d = std::env::temp_dir().join(format!("osprey-cli-fly-log-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    let cfg = d.join("osprey.toml");
    std::fs::write(&cfg, "").unwrap();
    let file = d.join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let o = Command::new(env!("CARGO_BIN_EXE_osprey"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["fly", "--config"])
        .arg(&cfg)
        .args(["--mission", "hw/missions/hover.toml", "--log-dir"])
        .arg(file.join("flights"))
        .output()
        .unwrap();
    let e = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "stderr: {e}");
    assert!(e.contains("cannot create flight-log directory"), "{e}");
    assert!(e.contains("a-file/flights"), "{e}");
    assert!(e.contains("not flying"), "{e}");
    assert!(!e.contains("preflight"), "no device may be touched: {e}");
    let _ = std::fs::remove_dir_all(&d);
}

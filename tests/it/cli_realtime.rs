//! `osprey fly --realtime-priority N` where the system refuses SCHED_FIFO and mlockall: the
//! child runs with RLIMIT_RTPRIO = 0 and RLIMIT_MEMLOCK = 0 (set with setrlimit between fork
//! and exec) and, when the tests run as root, as user `nobody` (no CAP_SYS_NICE /
//! CAP_IPC_LOCK, which would bypass the limits). Osprey must say what was refused and how to
//! permit it, then go on to its preflight (which fails here: no autopilot, no mocap) rather
//! than stop over the priority.

use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::Command;

/// A fresh directory every user can enter, outside the checkout: the child may run as
/// `nobody`, who cannot reach a checkout under a 0700 home directory or a `mktemp -d`
/// (a fresh clone's CI run failed there with PermissionDenied). Everything the child needs
/// — the binary, its config, the mission, the log directory — is staged here.
fn dir() -> PathBuf {
    use std::os::unix::fs::PermissionsExt;
    let d = std::env::temp_dir().join(format!("osprey-cli-realtime-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    std::fs::set_permissions(&d, std::fs::Permissions::from_mode(0o755)).unwrap();
    d
}

/// Removes the staged directory when the test ends, passed or failed.
struct Staged(PathBuf);

impl Drop for Staged {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}

#[test]
fn given_no_permission_when_asked_for_realtime_priority_then_it_says_why_and_flies_on() {
    use std::os::unix::fs::PermissionsExt;
    let d = dir();
    let _staged = Staged(d.clone());
    let readable = |p: &Path, mode: u32| {
        std::fs::set_permissions(p, std::fs::Permissions::from_mode(mode)).unwrap();
    };
    let config = d.join("vehicle.toml");
    // A link nobody answers on (discard port; Osprey binds nothing fixed for it) and no servo bus.
    std::fs::write(
        &config,
        "[autopilot]\nconnection = \"udpout:127.0.0.1:9\"\n[mocap]\nserver_addr = \"127.0.0.1\"\nlocal_addr = \"127.0.0.1\"\ntransport = \"unicast\"\n",
    )
    .unwrap();
    readable(&config, 0o644);
    let mission = d.join("hover.toml");
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("hw/missions/hover.toml"),
        &mission,
    )
    .unwrap();
    readable(&mission, 0o644);
    let exe = d.join("osprey");
    std::fs::copy(env!("CARGO_BIN_EXE_osprey"), &exe).unwrap();
    readable(&exe, 0o755);
    // The child may run as `nobody`: it must be able to write its log (fly checks the log
    // directory before anything else and refuses one it cannot write).
    let flights = d.join("flights");
    std::fs::create_dir_all(&flights).unwrap();
    std::fs::set_permissions(&flights, std::fs::Permissions::from_mode(0o777)).unwrap();
    let mut cmd = Command::new(&exe);
    // The child's working directory must be one it can enter too.
    cmd.current_dir(&d);
    cmd.args(["fly", "--config"])
        .arg(&config)
        .arg("--mission")
        .arg(&mission)
        .arg("--log-dir")
        .arg(&flights)
        .args(["--no-arm", "--realtime-priority", "50"]);
    // SAFETY: only async-signal-safe calls (setrlimit, setgroups, setgid, setuid) between
    // fork and exec.
    unsafe {
        cmd.pre_exec(|| {
            let zero = libc::rlimit {
                rlim_cur: 0,
                rlim_max: 0,
            };
            if libc::setrlimit(libc::RLIMIT_RTPRIO, &zero) != 0
                || libc::setrlimit(libc::RLIMIT_MEMLOCK, &zero) != 0
            {
                return Err(std::io::Error::last_os_error());
            }
            if libc::geteuid() == 0
                && (libc::setgroups(0, std::ptr::null()) != 0
                    || libc::setgid(65534) != 0
                    || libc::setuid(65534) != 0)
            {
                return Err(std::io::Error::last_os_error());
            }
            Ok(())
        });
    }
    let out = cmd.output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    eprintln!("{err}");
    assert!(
        err.contains("real-time priority SCHED_FIFO 50 not permitted")
            && err.contains("RLIMIT_RTPRIO is 0")
            && err.contains("LimitRTPRIO=50"),
        "{err}"
    );
    assert!(
        err.contains("memory locking (mlockall) not permitted") && err.contains("LimitMEMLOCK"),
        "{err}"
    );
    assert!(err.contains("continuing without it"), "{err}");
    // It went on to the preflight, which fails for want of an autopilot: exit 1, not a crash.
    assert!(err.contains("preflight failed"), "{err}");
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(!err.contains("panicked"), "{err}");
}

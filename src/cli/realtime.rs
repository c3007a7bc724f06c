//! `osprey fly --realtime-priority N`: run the companion under `SCHED_FIFO` at priority N and
//! lock its memory (`mlockall(MCL_CURRENT | MCL_FUTURE)`), so that a busy onboard computer
//! (logging, a desktop, a compiler) does not delay a control tick and a page fault never
//! stalls one.
//!
//! Set on the main thread before preflight: every thread the runtime spawns afterwards
//! inherits the policy. Either call may be refused — an unprivileged user has
//! `RLIMIT_RTPRIO` 0 and a small `RLIMIT_MEMLOCK` unless the systemd unit raises them
//! (`LimitRTPRIO=`, `LimitMEMLOCK=`) or the process has `CAP_SYS_NICE` / `CAP_IPC_LOCK`. A
//! refusal is not a reason to stay on the ground: Osprey says what was refused, why, and how
//! to permit it, and flies at normal priority.

/// What was applied, and what was refused (one line each, for stderr).
#[derive(Debug, Default, PartialEq, Eq)]
pub struct Outcome {
    pub applied: Vec<String>,
    pub refused: Vec<String>,
}

fn rlimit(resource: libc::__rlimit_resource_t) -> Option<(u64, u64)> {
    let mut r = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes into the struct we own.
    (unsafe { libc::getrlimit(resource, &mut r) } == 0).then_some((r.rlim_cur, r.rlim_max))
}

fn shown(v: u64) -> String {
    if v == libc::RLIM_INFINITY {
        "unlimited".into()
    } else {
        v.to_string()
    }
}

/// Ask for `SCHED_FIFO` at `priority` (1–99) and locked memory.
pub fn apply(priority: i32) -> Outcome {
    let mut out = Outcome::default();
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: plain syscall on the calling thread with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        out.applied.push(format!("SCHED_FIFO priority {priority}"));
    } else {
        let err = std::io::Error::last_os_error();
        let limit =
            rlimit(libc::RLIMIT_RTPRIO).map_or("unknown".to_string(), |(cur, _)| shown(cur));
        out.refused.push(format!(
            "real-time priority SCHED_FIFO {priority} not permitted ({err}; RLIMIT_RTPRIO is {limit}): \
             raise it (systemd LimitRTPRIO={priority}, or rtprio in /etc/security/limits.conf) or grant CAP_SYS_NICE"
        ));
    }
    // SAFETY: mlockall takes flags only.
    if unsafe { libc::mlockall(libc::MCL_CURRENT | libc::MCL_FUTURE) } == 0 {
        out.applied.push("memory locked (mlockall)".into());
    } else {
        let err = std::io::Error::last_os_error();
        let limit =
            rlimit(libc::RLIMIT_MEMLOCK).map_or("unknown".to_string(), |(cur, _)| shown(cur));
        out.refused.push(format!(
            "memory locking (mlockall) not permitted ({err}; RLIMIT_MEMLOCK is {limit} bytes): \
             raise it (systemd LimitMEMLOCK=infinity, or memlock in /etc/security/limits.conf) or grant CAP_IPC_LOCK"
        ));
    }
    out
}

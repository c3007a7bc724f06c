//! Scheduling roles of the runtime's threads under real-time priority.
//!
//! `osprey fly --realtime-priority N` (and `chrt -f N osprey sitl --realtime`) puts the
//! process under `SCHED_FIFO`, and every thread inherits it. Threads of equal FIFO priority
//! never preempt one another, so a CPU burst in one of them holds its core until it blocks.
//! The flight-log writer works in bursts (JSON encoding of the queued ticks, a zstd chunk
//! per flush) and has no deadline, so under equal FIFO priority a burst of it would hold a
//! core that the control loop, the servo bus and the autopilot link share. (`perf sched
//! timehist` of the real-time wire SITL once showed the writer on a core for 115 ms while
//! those threads waited — but neither vCPU had a single scheduling event in those 115 ms,
//! though the servo bus wakes every 1 ms: a host pause, not the writer's own burst. The
//! change is on principle; BENCHMARKS.md has the measurements.) The log is not on the
//! control path — its queue drops and counts rather than wait — so its thread leaves real
//! time: [`leave_realtime`] at its start. Lowering one's own policy needs no privilege.

/// The calling thread's scheduling policy (`SCHED_OTHER`, `SCHED_FIFO`, …).
pub fn current_policy() -> Result<i32, std::io::Error> {
    // SAFETY: plain syscall on the calling thread (pid 0), no pointers.
    let p = unsafe { libc::sched_getscheduler(0) };
    if p < 0 {
        Err(std::io::Error::last_os_error())
    } else {
        Ok(p)
    }
}

/// Move the calling thread (Linux scheduling is per thread) from `SCHED_FIFO`/`SCHED_RR` to
/// `SCHED_OTHER`. `Ok(true)` if it was real time and no longer is, `Ok(false)` if it was not.
pub fn leave_realtime() -> Result<bool, std::io::Error> {
    let policy = current_policy()?;
    if policy != libc::SCHED_FIFO && policy != libc::SCHED_RR {
        return Ok(false);
    }
    let param = libc::sched_param { sched_priority: 0 };
    // SAFETY: sets the calling thread's policy with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_OTHER, &param) } == 0 {
        Ok(true)
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Put the calling thread under `SCHED_FIFO` at `priority` (tests and tools; the runtime
/// itself is put there by `osprey fly --realtime-priority`).
pub fn enter_fifo(priority: i32) -> Result<(), std::io::Error> {
    let param = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sets the calling thread's policy with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &param) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_a_normal_thread_when_leaving_realtime_then_nothing_changes() {
        let r = std::thread::spawn(|| (leave_realtime().unwrap(), current_policy().unwrap()))
            .join()
            .unwrap();
        assert_eq!(r, (false, libc::SCHED_OTHER));
    }

    #[test]
    fn given_a_fifo_thread_when_leaving_realtime_then_it_is_sched_other() {
        let r = std::thread::spawn(|| -> Result<_, std::io::Error> {
            enter_fifo(10)?;
            let before = current_policy().unwrap();
            Ok((before, leave_realtime().unwrap(), current_policy().unwrap()))
        })
        .join()
        .unwrap();
        match r {
            Ok(r) => assert_eq!(r, (libc::SCHED_FIFO, true, libc::SCHED_OTHER)),
            // Without CAP_SYS_NICE / RLIMIT_RTPRIO the premise cannot be set up here.
            Err(e) => eprintln!("skipped: SCHED_FIFO not permitted here ({e})"),
        }
    }
}

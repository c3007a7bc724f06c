//! Host pauses: stretches in which the machine itself did not run — a virtual machine whose
//! hypervisor stopped its vCPUs (Linux counts that time as *steal*), a suspended laptop. Every
//! process on the host, the emulators included, stops together; the monotonic clock does not.
//!
//! Real-time tests measure against the wall clock, so a pause shows as a stream that sent
//! fewer frames than its rate says or a registration that came late, through no fault of the
//! code under test. They ask this monitor how long the host was paused while they measured and
//! allow exactly that, never a fixed slack. Tests of a *starved* process (`starve`) are not
//! affected: a cgroup quota stops that process, not the host, and steals nothing.
//!
//! Where a check cannot allow a measured pause (a rate over a short window), it is judged
//! only on an attempt the host ran through: [`unless_host_paused`].
//!
//! How: a thread sleeps 1 ms at a time; a wake-up more than [`GAP`] late is a pause of the
//! host if the kernel's steal counter (`/proc/stat`, all CPUs) grew by at least half the gap
//! meanwhile — otherwise it was this process being descheduled, which is not a host pause —
//! or if it lasted [`STOPPED`] or more (some hypervisors' pauses barely show as steal), or if
//! it began within [`AFTERMATH`] of a pause's end.

use std::sync::{Mutex, OnceLock};
use std::time::{Duration, Instant};

/// A wake-up this late counts as a gap worth checking.
pub const GAP: Duration = Duration::from_millis(20);
/// A gap this long is a pause of the host, steal or not: no scheduler keeps a runnable
/// thread off every CPU that long, and the steal counter of some hypervisors misses pauses.
pub const STOPPED: Duration = Duration::from_millis(250);
/// Gaps that start this soon after a pause are part of it, steal or not.
pub const AFTERMATH: Duration = Duration::from_millis(500);

/// One pause of the host.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pause {
    /// When the monitor last ran before it.
    pub from: Instant,
    /// When it ran again.
    pub to: Instant,
    /// Steal time the kernel counted meanwhile (summed over CPUs), s.
    pub steal_s: f64,
}

impl Pause {
    pub fn duration(&self) -> Duration {
        self.to.saturating_duration_since(self.from)
    }
}

/// The process-wide monitor (started on first use).
pub struct PauseMonitor {
    started: Instant,
    pauses: Mutex<Vec<Pause>>,
    /// Whether the steal counter could be read (Linux); without it nothing is reported.
    steal_available: bool,
}

/// The monitor, started on the first call.
pub fn monitor() -> &'static PauseMonitor {
    static M: OnceLock<&'static PauseMonitor> = OnceLock::new();
    M.get_or_init(|| {
        let m: &'static PauseMonitor = Box::leak(Box::new(PauseMonitor {
            started: Instant::now(),
            pauses: Mutex::new(Vec::new()),
            steal_available: steal_s().is_some(),
        }));
        if m.steal_available {
            let _ = std::thread::Builder::new()
                .name("host-pauses".into())
                .spawn(move || m.watch());
        }
        m
    })
}

impl PauseMonitor {
    fn watch(&self) {
        let mut last = Instant::now();
        let mut steal_then = (last, steal_s().unwrap_or(0.0));
        // The end of the last pause that showed as one by itself (not as its aftermath), so
        // that an aftermath never extends another aftermath.
        let mut last_pause_end: Option<Instant> = None;
        loop {
            std::thread::sleep(Duration::from_millis(1));
            let now = Instant::now();
            let gap = now.saturating_duration_since(last);
            if gap > GAP {
                let steal_now = steal_s().unwrap_or(steal_then.1);
                let stolen = steal_now - steal_then.1;
                let paused = stolen >= 0.5 * gap.as_secs_f64() || gap >= STOPPED;
                // The host's return is ragged: stalls without steal follow a pause for a
                // few hundred milliseconds (seen: 100 ms, 70 ms), and belong to it.
                let aftermath = last_pause_end
                    .is_some_and(|end| last.saturating_duration_since(end) < AFTERMATH);
                if paused {
                    last_pause_end = Some(now);
                }
                if paused || aftermath {
                    if let Ok(mut p) = self.pauses.lock() {
                        p.push(Pause {
                            from: last,
                            to: now,
                            steal_s: stolen,
                        });
                    }
                }
                steal_then = (now, steal_now);
            } else if now.saturating_duration_since(steal_then.0) > Duration::from_millis(200) {
                // Keep the baseline recent, so a gap's steal is that gap's.
                steal_then = (now, steal_s().unwrap_or(steal_then.1));
            }
            last = now;
        }
    }

    /// Whether pauses can be seen here (the steal counter is readable).
    pub fn available(&self) -> bool {
        self.steal_available
    }

    /// When the monitor started: pauses before it are unknown.
    pub fn started(&self) -> Instant {
        self.started
    }

    /// The pauses that overlap `[from, to]`.
    pub fn pauses_between(&self, from: Instant, to: Instant) -> Vec<Pause> {
        self.pauses
            .lock()
            .map(|p| {
                p.iter()
                    .filter(|x| x.to > from && x.from < to)
                    .copied()
                    .collect()
            })
            .unwrap_or_default()
    }

    /// How long the pauses that overlap `[from, to]` lasted, in all, s — whole, not clipped:
    /// a process that ran before `from` (an emulated Motive) makes up for a pause that ends
    /// inside the window with all of it.
    pub fn pauses_s(&self, from: Instant, to: Instant) -> f64 {
        self.pauses_between(from, to)
            .iter()
            .map(|p| p.duration().as_secs_f64())
            .sum()
    }

    /// How long the host was paused within `[from, to]`, s.
    pub fn paused_s(&self, from: Instant, to: Instant) -> f64 {
        self.pauses_between(from, to)
            .iter()
            .map(|p| {
                let a = p.from.max(from);
                let b = p.to.min(to);
                b.saturating_duration_since(a).as_secs_f64()
            })
            .sum()
    }
}

/// Run a real-time check until it passes, judging only attempts the host ran through: an
/// attempt that fails while the host was paused ([`PauseMonitor`]) is run again, at most
/// `tries` times in all, and each repeat is printed with the pause that voided it. A failure
/// with no host pause in it fails at once; so does the last attempt, paused or not.
///
/// For checks of timing against the wall clock (a 1 Hz heartbeat, a servo cycle rate, a
/// stream's queue delay) that a stopped host falsifies whatever the code does. The attempt
/// must set up and tear down all it uses (its sockets are closed as the panic unwinds).
pub fn unless_host_paused<T>(what: &str, tries: u32, mut attempt: impl FnMut() -> T) -> T {
    let m = monitor();
    let mut n = 1;
    loop {
        let from = Instant::now();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(&mut attempt));
        match r {
            Ok(v) => return v,
            Err(panic) => {
                let pauses = m.pauses_between(from, Instant::now());
                if pauses.is_empty() || n >= tries {
                    std::panic::resume_unwind(panic);
                }
                let paused: f64 = pauses.iter().map(|p| p.duration().as_secs_f64()).sum();
                let steal: f64 = pauses.iter().map(|p| p.steal_s).sum();
                eprintln!(
                    "{what}: attempt {n} of {tries} failed while the host was paused \
                     {paused:.2} s ({} pause(s), steal {steal:.2} s): not judged, run again",
                    pauses.len()
                );
                n += 1;
            }
        }
    }
}

/// Steal time so far, summed over CPUs, s (the `cpu` line of `/proc/stat`, USER_HZ = 100).
fn steal_s() -> Option<f64> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let cpu = stat.lines().find(|l| l.starts_with("cpu "))?;
    // cpu user nice system idle iowait irq softirq steal ...
    let steal: f64 = cpu.split_whitespace().nth(8)?.parse().ok()?;
    Some(steal / 100.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steal_is_readable_on_linux_and_overlap_is_clipped_to_the_window() {
        if cfg!(target_os = "linux") {
            assert!(steal_s().is_some(), "no steal counter in /proc/stat");
        }
        let t0 = Instant::now();
        let m = PauseMonitor {
            started: t0,
            pauses: Mutex::new(vec![Pause {
                from: t0 + Duration::from_millis(100),
                to: t0 + Duration::from_millis(1100),
                steal_s: 2.0,
            }]),
            steal_available: true,
        };
        let s = |a: u64, b: u64| {
            m.paused_s(t0 + Duration::from_millis(a), t0 + Duration::from_millis(b))
        };
        assert!((s(0, 2000) - 1.0).abs() < 1e-9);
        assert!((s(600, 2000) - 0.5).abs() < 1e-9);
        assert!((s(0, 350) - 0.25).abs() < 1e-9);
        assert_eq!(s(1200, 2000), 0.0);
        assert_eq!(
            m.pauses_between(t0, t0 + Duration::from_millis(50)).len(),
            0
        );
    }
}

//! A starved companion computer, for real-time SITL: the companion's threads get only a
//! fraction of a core while the world (autopilot, Motive, servos, plant) runs at full speed,
//! as on a vehicle whose onboard computer is overloaded while Motive and the Pixhawk are not.
//!
//! Two ways, both applied to the *calling thread* so that every thread it spawns afterwards
//! (the companion's link, arm, command and log threads) inherits them:
//!
//! * [`Starve::Quota`]: a CPU bandwidth limit through the kernel's CFS quota — a cgroup v1
//!   `cpu` controller group with `cpu.cfs_quota_us / cpu.cfs_period_us = fraction`, or a
//!   threaded cgroup v2 group with `cpu.max` — the thread moved into it by its id. A 20 %
//!   quota lets the companion run 20 ms of every 100 ms and freezes it for the rest: the
//!   cruellest starvation there is (a throttled group runs nothing at all until the next
//!   period). Needs root and a mounted `cpu` controller; where there is none,
//!   [`StarveError::Unavailable`] says why.
//! * [`Starve::BusyNeighbours`]: pin the thread to one CPU and start `threads` busy-looping
//!   threads pinned to the same CPU at the same priority, so the scheduler shares that core
//!   among them (the companion gets about 1 / (threads + 1) of it, and waits for the CPU
//!   after every wake-up). Works anywhere Linux lets a process set its own affinity.
//!
//! The [`StarveGuard`] undoes it (busy threads stopped; the thread moved back and the cgroup
//! removed once empty) when dropped.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::thread::JoinHandle;

/// How to starve the companion (see the module docs).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Starve {
    /// CFS bandwidth quota: this fraction of one CPU, over 100 ms periods.
    Quota { fraction: f64 },
    /// Share one CPU with this many busy-looping threads.
    BusyNeighbours { threads: usize },
}

impl Starve {
    /// A name for tables and logs.
    pub fn label(&self) -> String {
        match self {
            Starve::Quota { fraction } => {
                format!("CPU quota {:.0} % of a core", fraction * 100.0)
            }
            Starve::BusyNeighbours { threads } => {
                format!("one core shared with {threads} busy threads")
            }
        }
    }
}

#[derive(Debug, thiserror::Error)]
pub enum StarveError {
    #[error("a CPU quota needs the kernel's cgroup cpu controller: {0}")]
    Unavailable(String),
    #[error("CPU quota fraction {0} is not in (0, 1]")]
    BadFraction(f64),
    #[error("{what} {}: {source}", path.display())]
    Io {
        what: &'static str,
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("setting the CPU affinity: {0}")]
    Affinity(std::io::Error),
}

/// Undoes a [`Starve`] when dropped.
#[derive(Debug)]
pub struct StarveGuard {
    cgroup: Option<CgroupQuota>,
    stop: Arc<AtomicBool>,
    busy: Vec<JoinHandle<()>>,
}

#[derive(Debug)]
struct CgroupQuota {
    dir: PathBuf,
    /// Where the thread came from (its `tasks` / `cgroup.threads` file).
    parent_tasks: PathBuf,
}

/// This kernel thread's id.
fn gettid() -> i64 {
    // SAFETY: gettid has no preconditions.
    i64::from(unsafe { libc::gettid() })
}

/// Starve the calling thread (and every thread it spawns from now on).
pub fn starve_current_thread(how: Starve) -> Result<StarveGuard, StarveError> {
    let stop = Arc::new(AtomicBool::new(false));
    match how {
        Starve::Quota { fraction } => {
            if !(fraction > 0.0 && fraction <= 1.0) {
                return Err(StarveError::BadFraction(fraction));
            }
            let cgroup = Some(quota_cgroup(fraction)?);
            Ok(StarveGuard {
                cgroup,
                stop,
                busy: Vec::new(),
            })
        }
        Starve::BusyNeighbours { threads } => {
            let cpu = current_cpu();
            pin_current_thread(cpu)?;
            let busy = (0..threads)
                .map(|i| {
                    let stop = stop.clone();
                    std::thread::Builder::new()
                        .name(format!("starve-busy-{i}"))
                        .spawn(move || {
                            let _ = pin_current_thread(cpu);
                            let mut x = 0u64;
                            while !stop.load(Ordering::Relaxed) {
                                x = std::hint::black_box(x.wrapping_mul(6364136223846793005) + 1);
                            }
                        })
                        .map_err(StarveError::Affinity)
                })
                .collect::<Result<Vec<_>, _>>()?;
            Ok(StarveGuard {
                cgroup: None,
                stop,
                busy,
            })
        }
    }
}

impl Drop for StarveGuard {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        for h in self.busy.drain(..) {
            let _ = h.join();
        }
        if let Some(c) = self.cgroup.take() {
            // Back where it came from; the group goes once its last thread has left (the
            // companion's own threads end with the flight).
            let _ = std::fs::write(&c.parent_tasks, gettid().to_string());
            for _ in 0..50 {
                if std::fs::remove_dir(&c.dir).is_ok() {
                    break;
                }
                std::thread::sleep(std::time::Duration::from_millis(20));
            }
        }
    }
}

fn current_cpu() -> usize {
    // SAFETY: sched_getcpu has no preconditions.
    let c = unsafe { libc::sched_getcpu() };
    usize::try_from(c).unwrap_or(0)
}

fn pin_current_thread(cpu: usize) -> Result<(), StarveError> {
    // SAFETY: a zeroed cpu_set_t is a valid empty set; CPU_SET writes inside it; pid 0 is
    // the calling thread.
    unsafe {
        let mut set: libc::cpu_set_t = std::mem::zeroed();
        libc::CPU_SET(cpu, &mut set);
        if libc::sched_setaffinity(0, std::mem::size_of::<libc::cpu_set_t>(), &set) != 0 {
            return Err(StarveError::Affinity(std::io::Error::last_os_error()));
        }
    }
    Ok(())
}

fn io_err(what: &'static str, path: &Path) -> impl FnOnce(std::io::Error) -> StarveError {
    let path = path.to_path_buf();
    move |source| StarveError::Io { what, path, source }
}

/// The mount point and this process's path of the cgroup v1 `cpu` controller, or of the v2
/// hierarchy if it offers `cpu`.
fn find_cpu_cgroup() -> Result<(PathBuf, bool), StarveError> {
    let own = std::fs::read_to_string("/proc/self/cgroup")
        .map_err(|e| StarveError::Unavailable(format!("/proc/self/cgroup: {e}")))?;
    let mounts = std::fs::read_to_string("/proc/self/mounts")
        .map_err(|e| StarveError::Unavailable(format!("/proc/self/mounts: {e}")))?;
    // v1: a line "N:cpu,cpuacct:/path" (or "N:cpu:/path") and a cgroup mount with "cpu".
    for line in own.lines() {
        let mut parts = line.splitn(3, ':');
        let (_, ctrls, path) = (parts.next(), parts.next(), parts.next());
        let (Some(ctrls), Some(path)) = (ctrls, path) else {
            continue;
        };
        if !ctrls.split(',').any(|c| c == "cpu") {
            continue;
        }
        for m in mounts.lines() {
            let f: Vec<&str> = m.split_whitespace().collect();
            if f.len() >= 4
                && f[2] == "cgroup"
                && f[3].split(',').any(|o| o == "cpu")
                && Path::new(f[1]).join("cpu.cfs_quota_us").exists()
            {
                return Ok((Path::new(f[1]).join(path.trim_start_matches('/')), false));
            }
        }
    }
    // v2: "0::/path" with cpu in cgroup.controllers.
    for m in mounts.lines() {
        let f: Vec<&str> = m.split_whitespace().collect();
        if f.len() >= 3 && f[2] == "cgroup2" {
            let root = Path::new(f[1]);
            let path = own
                .lines()
                .find_map(|l| l.strip_prefix("0::"))
                .unwrap_or("/");
            let here = root.join(path.trim_start_matches('/'));
            let ctrls =
                std::fs::read_to_string(here.join("cgroup.controllers")).unwrap_or_default();
            if ctrls.split_whitespace().any(|c| c == "cpu") {
                return Ok((here, true));
            }
        }
    }
    Err(StarveError::Unavailable(
        "no cgroup v1 cpu controller and no cgroup v2 hierarchy offering cpu is mounted".into(),
    ))
}

fn quota_cgroup(fraction: f64) -> Result<CgroupQuota, StarveError> {
    let (here, v2) = find_cpu_cgroup()?;
    let dir = here.join(format!("osprey-starve-{}-{}", std::process::id(), gettid()));
    std::fs::create_dir(&dir).map_err(io_err("creating the cgroup", &dir))?;
    let period_us = 100_000u64;
    let quota_us = ((fraction * period_us as f64).round() as u64).max(1000);
    let tid = gettid().to_string();
    let (parent_tasks, result) = if v2 {
        let w = |f: &str, v: &str| {
            let p = dir.join(f);
            std::fs::write(&p, v).map_err(io_err("writing", &p))
        };
        let r = w("cgroup.type", "threaded")
            .and_then(|()| w("cpu.max", &format!("{quota_us} {period_us}")))
            .and_then(|()| w("cgroup.threads", &tid));
        (here.join("cgroup.threads"), r)
    } else {
        let w = |f: &str, v: &str| {
            let p = dir.join(f);
            std::fs::write(&p, v).map_err(io_err("writing", &p))
        };
        let r = w("cpu.cfs_period_us", &period_us.to_string())
            .and_then(|()| w("cpu.cfs_quota_us", &quota_us.to_string()))
            .and_then(|()| w("tasks", &tid));
        (here.join("tasks"), r)
    };
    if let Err(e) = result {
        let _ = std::fs::remove_dir(&dir);
        return Err(e);
    }
    Ok(CgroupQuota { dir, parent_tasks })
}

/// Whether a [`Starve::Quota`] can be applied here (root and a `cpu` cgroup controller).
pub fn quota_available() -> Result<(), StarveError> {
    let (here, _) = find_cpu_cgroup()?;
    let probe = here.join(format!("osprey-starve-probe-{}", std::process::id()));
    std::fs::create_dir(&probe).map_err(io_err("creating the cgroup", &probe))?;
    let _ = std::fs::remove_dir(&probe);
    Ok(())
}

/// CPU time this thread has used, s (CLOCK_THREAD_CPUTIME_ID).
pub fn thread_cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes one timespec we own.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::time::{Duration, Instant};

    /// A busy loop for `wall` of wall time; returns the CPU time it got.
    fn spin(wall: Duration) -> f64 {
        let c0 = thread_cpu_s();
        let t0 = Instant::now();
        let mut x = 0u64;
        while t0.elapsed() < wall {
            x = std::hint::black_box(x.wrapping_add(1));
        }
        thread_cpu_s() - c0
    }

    #[test]
    fn given_a_20_percent_quota_then_a_busy_thread_gets_about_a_fifth_of_a_core() {
        if let Err(e) = quota_available() {
            // The starved-host flights fall back to busy neighbours (tested below).
            eprintln!("skipped: {e}");
            return;
        }
        // CPU time in a second of wall time: judged on a second the host ran through (its
        // pauses take the CPU from everyone).
        crate::host::unless_host_paused("a 20 % quota", 3, || {
            let got = std::thread::spawn(|| {
                let _g = starve_current_thread(Starve::Quota { fraction: 0.2 }).unwrap();
                spin(Duration::from_millis(1000))
            })
            .join()
            .unwrap();
            // 0.2 s of CPU in a second, give or take a period's worth of accounting.
            assert!((0.1..0.35).contains(&got), "{got:.3} s of CPU in 1 s");
        });
    }

    #[test]
    fn given_busy_neighbours_then_the_thread_shares_its_core() {
        let got = std::thread::spawn(|| {
            let _g = starve_current_thread(Starve::BusyNeighbours { threads: 3 }).unwrap();
            spin(Duration::from_millis(600))
        })
        .join()
        .unwrap();
        // A quarter of the core, with slack for a loaded machine (never the whole core).
        assert!(got < 0.45, "{got:.3} s of CPU in 0.6 s");
    }
}

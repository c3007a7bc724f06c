//! The machine's own floor for the `--realtime` SITL's 120 Hz jitter figure: what the same
//! statistic reads when nothing but the pacing itself runs.
//!
//! A sender thread wakes on absolute deadlines (`clock_nanosleep(TIMER_ABSTIME)`) at the
//! mocap rate and sends one datagram over loopback; a receiver thread blocks in `recv` and
//! stamps each receipt. Both run at `SCHED_FIFO` priority P if permitted (0: normal
//! priority). The receipts go through the runtime's own [`osprey::runtime::timing::jitter`]
//! — the statistic `osprey sitl --realtime` prints — so the two lines compare directly: the
//! wire SITL's period error cannot be lower than this, only the world's and the companion's
//! work added on top. Also printed: the hypervisor's steal time over the run (`/proc/stat`),
//! which on a virtual machine stops every thread, FIFO or not.
//!
//! `cargo run --release -p osprey-sitl --example sched_floor -- [SECONDS=60] [PRIORITY=20] [RATE_HZ=120]`

use std::net::UdpSocket;
use std::time::{Duration, Instant};

use osprey::runtime::timing::{jitter, jitter_report};

fn now_ns() -> u64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: clock_gettime writes into the struct we own.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    ts.tv_sec as u64 * 1_000_000_000 + ts.tv_nsec as u64
}

fn sleep_until_ns(t: u64) {
    let ts = libc::timespec {
        tv_sec: (t / 1_000_000_000) as libc::time_t,
        tv_nsec: (t % 1_000_000_000) as libc::c_long,
    };
    // SAFETY: absolute sleep on the monotonic clock with a valid timespec; EINTR just
    // returns early, which the caller sees as a (measured) early wake.
    unsafe {
        libc::clock_nanosleep(
            libc::CLOCK_MONOTONIC,
            libc::TIMER_ABSTIME,
            &ts,
            std::ptr::null_mut(),
        )
    };
}

fn fifo(priority: i32) -> Result<(), std::io::Error> {
    if priority <= 0 {
        return Ok(());
    }
    let p = libc::sched_param {
        sched_priority: priority,
    };
    // SAFETY: sets the calling thread's policy with a valid parameter struct.
    if unsafe { libc::sched_setscheduler(0, libc::SCHED_FIFO, &p) } == 0 {
        Ok(())
    } else {
        Err(std::io::Error::last_os_error())
    }
}

/// Steal and total jiffies of all CPUs, from the `cpu` line of /proc/stat.
fn steal_jiffies() -> Option<(u64, u64)> {
    let stat = std::fs::read_to_string("/proc/stat").ok()?;
    let line = stat.lines().find(|l| l.starts_with("cpu "))?;
    let v: Vec<u64> = line
        .split_whitespace()
        .skip(1)
        .filter_map(|x| x.parse().ok())
        .collect();
    Some((*v.get(7)?, v.iter().take(8).sum()))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seconds: f64 = args.first().map_or(Ok(60.0), |s| s.parse())?;
    let priority: i32 = args.get(1).map_or(Ok(20), |s| s.parse())?;
    let rate_hz: f64 = args.get(2).map_or(Ok(120.0), |s| s.parse())?;
    let period_ns = (1e9 / rate_hz) as u64;
    let n = (seconds * rate_hz) as usize;

    let rx = UdpSocket::bind("127.0.0.1:0")?;
    let to = rx.local_addr()?;
    rx.set_read_timeout(Some(Duration::from_secs(1)))?;
    let steal0 = steal_jiffies();
    let wall = Instant::now();

    let receiver = std::thread::spawn(move || -> Result<Vec<f64>, std::io::Error> {
        fifo(priority)?;
        let mut buf = [0u8; 64];
        let mut times = Vec::with_capacity(n);
        while times.len() < n {
            match rx.recv(&mut buf) {
                Ok(_) => times.push(now_ns() as f64 * 1e-9),
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => break,
                Err(e) => return Err(e),
            }
        }
        Ok(times)
    });
    let sender = std::thread::spawn(move || -> Result<(Vec<f64>, Vec<f64>), std::io::Error> {
        fifo(priority)?;
        let tx = UdpSocket::bind("127.0.0.1:0")?;
        let payload = [0u8; 48];
        let mut wakes = Vec::with_capacity(n);
        let mut late_us = Vec::with_capacity(n);
        let start = now_ns() + 10_000_000;
        for k in 0..n as u64 {
            let due = start + k * period_ns;
            sleep_until_ns(due);
            let t = now_ns();
            wakes.push(t as f64 * 1e-9);
            late_us.push(t.saturating_sub(due) as f64 * 1e-3);
            tx.send_to(&payload, to)?;
        }
        Ok((wakes, late_us))
    });
    let (wakes, late_us) = sender.join().map_err(|_| "sender panicked")??;
    let receipts = receiver.join().map_err(|_| "receiver panicked")??;
    let steal1 = steal_jiffies();

    println!(
        "sched_floor: {n} periods of {:.0} µs, SCHED_FIFO {priority} ({}), {:.1} s wall",
        period_ns as f64 * 1e-3,
        if priority > 0 { "applied" } else { "off" },
        wall.elapsed().as_secs_f64()
    );
    // No setpoint here: the deadline-miss count is the sender's own lateness beyond a period.
    let none: Vec<f64> = Vec::new();
    if let Some(j) = jitter(&wakes, &late_us, rate_hz, 1000.0) {
        print!("sender wake-ups   — {}", jitter_report(&j));
    }
    if let Some(j) = jitter(&receipts, &none, rate_hz, 1000.0) {
        print!(
            "loopback receipts — {} of {n} received; {}",
            receipts.len(),
            jitter_report(&j)
        );
    }
    if let (Some((s0, t0)), Some((s1, t1))) = (steal0, steal1) {
        let ds = s1.saturating_sub(s0);
        let dt = t1.saturating_sub(t0).max(1);
        println!(
            "steal: {ds} jiffies of {dt} over all CPUs ({:.2} %)",
            100.0 * ds as f64 / dt as f64
        );
    }
    Ok(())
}

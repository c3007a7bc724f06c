//! The companion in real time against streams users run and hosts they have: Motive at 240
//! and 360 Hz, every datagram delivered twice, seconds of frames queued before the loop
//! starts, and a companion starved of CPU. Lockstep cannot show any of this (its Motive
//! publishes a frame only after the companion answered the last one); these flights pace the
//! world on the wall clock.
//!
//! What each asserts is about time: the age of the data every setpoint was computed from
//! (camera mid-exposure → setpoint written, from the log, and checked against the world's
//! own exposure times), the queue, and that no frame was acted on out of order.
//!
//! `OSPREY_REALTIME_S=600` makes the 240 Hz flight a 10-minute one (the acceptance
//! run); CI flies 20 s. With `OSPREY_CAMPAIGN_DIR=dir` each flight writes its row of the
//! README's fault-campaign table.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use osprey::config::Config;
use osprey::log::reader::{self, FlightLogData};
use osprey::runtime::mission::Phase;
use osprey_sitl::fast::Scenario;
use osprey_sitl::starve::{self, Starve};
use osprey_sitl::wire::{self, WireFlight, WireOptions};
use osprey_sitl::world::Pacing;

fn hover(tag: &str, mission_s: f64) -> Scenario {
    let mut s = Scenario::load("hover-payload-steps").unwrap();
    s.name = format!("realtime-{tag}");
    s.duration_s = mission_s;
    s.payload.clear();
    s
}

struct Run {
    f: WireFlight,
    log: FlightLogData,
    dir: PathBuf,
    wall_s: f64,
    rate_hz: f64,
}

impl Drop for Run {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

fn fly(s: &Scenario, tag: &str, opts: WireOptions) -> Run {
    let dir = std::env::temp_dir().join(format!("osprey-rt-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let started = Instant::now();
    let rate_hz = opts.mocap_rate_hz.unwrap_or(s.mocap.rate_hz);
    let f = wire::run(
        s,
        &Config::default(),
        &WireOptions {
            log_dir: dir.clone(),
            pacing: Pacing::Realtime,
            ..opts
        },
    )
    .unwrap();
    let wall_s = started.elapsed().as_secs_f64();
    let log = reader::read_file(&f.report.log_path).unwrap();
    assert!(log.is_complete(), "{}", log.describe());
    Run {
        f,
        log,
        dir,
        wall_s,
        rate_hz,
    }
}

fn p(v: &[f64], q: f64) -> f64 {
    osprey::scorecard::percentile(v, q).unwrap_or(f64::NAN)
}

impl Run {
    fn has(&self, failsafe: &str) -> bool {
        self.f.report.failsafes.iter().any(|x| x == failsafe)
    }

    /// `(t_s, mocap_age_ms, frame)` of every tick that sent a setpoint, from the log.
    fn setpoint_ages(&self) -> Vec<(f64, f64, i32)> {
        self.log
            .timing
            .iter()
            .filter_map(|t| {
                let m = &t.msg;
                Some((m.t_s, m.mocap_age_ms?, m.frame?))
            })
            .collect()
    }

    /// The logged ages agree with the world's own clock: frame k was exposed at k / rate
    /// (simulated time), and the tick that sent the setpoint ran at its `t_s`; the logged age
    /// is never younger than the world's by more than the clock's quantum (one stream period)
    /// and a millisecond, nor older by more than that and the tick's own logged delays. Where the
    /// world itself published late (a host pause, or CPU taken by other tests) its clock
    /// lagged the wall while the kernel's stamps did not, so those ticks are left out — and
    /// they must be few.
    fn check_ages_against_the_world(&self) {
        let period_ms = 1e3 / self.rate_hz;
        let late: std::collections::HashMap<i64, f64> = self
            .f
            .truth
            .iter()
            .map(|t| (t.frame as i64, t.late_s))
            .collect();
        let (mut checked, mut skipped) = (0, 0);
        for t in &self.log.timing {
            let m = &t.msg;
            let (Some(age_ms), Some(frame)) = (m.mocap_age_ms, m.frame) else {
                continue;
            };
            let t_s = m.t_s;
            let truth_ms = (t_s - f64::from(frame) / self.rate_hz) * 1e3;
            // The companion's own delays on this tick — its datagram's wait in the queue and
            // read → written — are in the logged age and not in the world's clock (set at
            // publication); both are logged with the tick. Never younger than the world says.
            let own_ms =
                (m.queue_delay_us.unwrap_or(0.0) + m.mocap_to_setpoint_us.unwrap_or(0.0)) * 1e-3;
            // Every frame published from this one up to the tick, on time?
            let upto = f64::from(frame) + truth_ms / period_ms + 1.0;
            let world_late = (i64::from(frame)..=upto.ceil() as i64)
                .any(|k| late.get(&k).is_some_and(|l| *l > 1e-3));
            if world_late {
                skipped += 1;
                continue;
            }
            let d = age_ms - truth_ms;
            assert!(
                d >= -(period_ms + 1.0) && d <= own_ms + period_ms + 1.0,
                "tick at {t_s:.4} s: logged age {age_ms:.2} ms, world says {truth_ms:.2} ms \
                 (the tick's queue delay + read → written: {own_ms:.2} ms)"
            );
            checked += 1;
        }
        assert!(
            checked > 100,
            "{checked} setpoints checked, {skipped} skipped"
        );
        assert!(
            skipped * 10 <= checked,
            "{skipped} setpoints skipped (world late) of {}",
            checked + skipped
        );
    }

    /// Frames are acted on in order: the frame behind each tick never goes back.
    fn check_in_order(&self) -> usize {
        let frames: Vec<i32> = self.log.timing.iter().filter_map(|t| t.msg.frame).collect();
        let back = frames.windows(2).filter(|w| w[1] < w[0]).count();
        assert_eq!(
            back, 0,
            "ticks acted on an older frame than the tick before"
        );
        back
    }

    fn stale_events(&self) -> usize {
        self.log
            .events
            .iter()
            .filter(|e| e.msg.name == "guard.mocap" && e.msg.message.contains("stale"))
            .count()
    }

    /// What every clean stream must show, however fast and however often delivered: the
    /// data behind the setpoints young, no stale event, nothing acted on out of order, and
    /// the logged ages the world's own.
    fn check_young_and_in_order(&self) {
        let rep = &self.f.report;
        let p99 = p(&rep.mocap_age_ms, 99.0);
        assert!(p99 <= 20.0, "mocap age p99 {p99:.2} ms: {}", self.summary());
        assert_eq!(self.stale_events(), 0, "{}", self.summary());
        assert!(!self.has("mocap_stale"), "{:?}", rep.failsafes);
        assert_eq!(rep.mocap.out_of_order, 0);
        self.check_in_order();
        self.check_ages_against_the_world();
    }

    fn check_flew_and_landed(&self) {
        assert!(!self.f.card.crashed, "{:?}", self.f.card);
        assert_eq!(
            self.f.report.final_phase,
            Some(Phase::Done),
            "{:?}",
            self.f.report.errors
        );
        let flew = self
            .log
            .events
            .iter()
            .any(|e| e.msg.name == "mission" && e.msg.message.contains("mission complete"));
        assert!(flew, "the mission did not run to its end");
    }

    fn summary(&self) -> String {
        let r = &self.f.report;
        format!(
            "mocap age p50 {:.1} ms, p99 {:.1} ms, max {:.1} ms; queue delay p99 {:.0} µs; \
             {} frames read, {} duplicates, {} superseded, {} out of order, {} between ticks, \
             {} flushed at start; {} ticks, {} setpoints ({} withheld stale), {} loop stalls; \
             {} of {} world frames late (worst {:.1} ms), world fell behind {} times \
             ({:.2} s dropped)",
            p(&r.mocap_age_ms, 50.0),
            p(&r.mocap_age_ms, 99.0),
            r.mocap_age_ms.iter().copied().fold(0.0, f64::max),
            p(&r.queue_delay_us, 99.0),
            r.frames_rx,
            r.mocap.duplicates,
            r.mocap.superseded,
            r.mocap.out_of_order,
            r.mocap.between_ticks,
            r.mocap.flushed,
            r.ticks,
            r.setpoints_tx,
            r.setpoints_withheld_stale,
            r.loop_stalls,
            self.f.world_late_frames,
            self.f.world_frames,
            self.f.world_late_max_s * 1e3,
            self.f.world_fell_behind,
            self.f.world_dropped_s,
        )
    }

    fn row(&self, id: &str, fault: &str, expected: &str, outcome: &str) {
        eprintln!("{fault}: {}", self.summary());
        let Ok(dir) = std::env::var("OSPREY_CAMPAIGN_DIR") else {
            return;
        };
        let fired = if self.f.report.failsafes.is_empty() {
            "none".to_string()
        } else {
            self.f.report.failsafes.join(", ")
        };
        let r = &self.f.report;
        let (td_speed, td_tilt) = match self.f.touchdown {
            Some(t) => (
                format!("{:.2}", t.speed_m_s),
                format!("{:.1}", t.tilt_rad.to_degrees()),
            ),
            None => ("–".into(), "–".into()),
        };
        let p0 = self.f.truth[0].pos_w_m;
        let excursion = self
            .f
            .truth
            .iter()
            .map(|t| (t.pos_w_m - p0).xy().norm())
            .fold(0.0, f64::max);
        let line = format!(
            "| {fault} | {expected} | {fired} | {outcome}; mocap age p99 {:.1} ms (max {:.1}), queue delay p99 {:.2} ms | {excursion:.3} | {:.3} | {td_speed} | {td_tilt} | {} / {} | {:.1} | {:.1} |\n",
            p(&r.mocap_age_ms, 99.0),
            r.mocap_age_ms.iter().copied().fold(0.0, f64::max),
            p(&r.queue_delay_us, 99.0) * 1e-3,
            self.f.card.pos_max_m,
            self.log.count("/timing"),
            r.ticks,
            self.f.card.sim_s,
            self.wall_s,
        );
        let _ = std::fs::create_dir_all(&dir);
        let _ = std::fs::write(Path::new(&dir).join(format!("{id}.md")), line);
    }
}

fn realtime_s() -> f64 {
    std::env::var("OSPREY_REALTIME_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20.0)
}

/// The acceptance flight (10 minutes with `OSPREY_REALTIME_S=600`): Motive at
/// 240 Hz, every datagram twice. The loop ticks at 120 Hz on the newest frame; every copy is
/// a duplicate; the data behind every setpoint is young.
#[test]
fn given_a_240_hz_stream_delivered_twice_in_real_time_then_no_setpoint_comes_from_old_data() {
    let secs = realtime_s();
    let r = fly(
        &hover("240dup", secs),
        "240dup",
        WireOptions {
            mocap_rate_hz: Some(240.0),
            mocap_duplicates: true,
            ..WireOptions::default()
        },
    );
    let rep = &r.f.report;
    r.check_flew_and_landed();
    r.check_young_and_in_order();
    // Every frame came twice: one copy read as the frame, the other counted as a duplicate
    // (the last one or two may still be in flight when the companion stops).
    let frames = rep.frames_rx + rep.mocap.superseded;
    assert!(
        rep.mocap.duplicates + 3 >= frames && rep.mocap.duplicates <= frames + 1,
        "{} duplicates of {frames} frames",
        rep.mocap.duplicates
    );
    // The loop's own rate: 120 Hz on a 240 Hz stream, half the frames between ticks.
    let flight_s = r.f.card.sim_s;
    let tick_rate = rep.ticks as f64 / flight_s;
    assert!(
        (100.0..=125.0).contains(&tick_rate),
        "{tick_rate:.1} ticks/s: {}",
        r.summary()
    );
    assert!(rep.mocap.between_ticks as f64 >= 0.4 * rep.frames_rx as f64);
    r.row(
        "22",
        &format!("Motive at 240 Hz, every datagram twice, {secs:.0} s in real time"),
        "none needed: ticks at 120 Hz on the newest frame, copies dropped as duplicates",
        "flew on; mission flown and landed",
    );
}

#[test]
fn given_a_360_hz_stream_delivered_twice_in_real_time_then_the_loop_keeps_up() {
    let r = fly(
        &hover("360dup", 12.0),
        "360dup",
        WireOptions {
            mocap_rate_hz: Some(360.0),
            mocap_duplicates: true,
            ..WireOptions::default()
        },
    );
    let rep = &r.f.report;
    r.check_flew_and_landed();
    r.check_young_and_in_order();
    // Queue delay p99 under two periods of the stream (5.6 ms).
    assert!(
        p(&rep.queue_delay_us, 99.0) < 2e6 / 360.0,
        "{}",
        r.summary()
    );
    r.row(
        "23",
        "Motive at 360 Hz, every datagram twice",
        "none needed: ticks at 120 Hz on every 3rd frame",
        "flew on; mission flown and landed",
    );
}

/// The companion connects, then holds for 5 s (a slow preflight) while Motive streams: 600
/// frames queue on its socket. They are thrown away; the first tick acts on a frame that
/// arrived after the flush — younger than two periods.
#[test]
fn given_5_s_of_frames_queued_before_the_loop_starts_then_the_first_tick_acts_on_a_fresh_frame() {
    let r = fly(
        &hover("backlog", 10.0),
        "backlog",
        WireOptions {
            start_delay: Duration::from_secs(5),
            ..WireOptions::default()
        },
    );
    let rep = &r.f.report;
    r.check_flew_and_landed();
    // 5 s at 120 Hz queued (the connect-to-hold interval adds a few), less what the world
    // dropped if the host paused it meanwhile (counted by the world, not assumed).
    let dropped = (r.f.world_dropped_s * r.rate_hz).ceil() as u64;
    assert!(
        rep.mocap.flushed + dropped >= 590,
        "{} flushed: {}",
        rep.mocap.flushed,
        r.summary()
    );
    let (t_s, age_ms, frame) = r.setpoint_ages()[0];
    let first = r
        .log
        .timing
        .iter()
        .find_map(|t| t.msg.frame.map(|f| (t.msg.t_s, f)))
        .unwrap();
    // The first tick with a frame: its data is younger than two periods (16.7 ms).
    let first_age_ms = (first.0 - f64::from(first.1) / r.rate_hz) * 1e3;
    assert!(
        first_age_ms < 2e3 / r.rate_hz,
        "first tick at {:.3} s on frame {} ({first_age_ms:.1} ms old)",
        first.0,
        first.1
    );
    assert!(
        age_ms < 2e3 / r.rate_hz,
        "first setpoint at {t_s} on frame {frame}: {age_ms} ms"
    );
    assert!(
        r.log
            .events
            .iter()
            .any(|e| e.msg.name == "mocap" && e.msg.message.contains("thrown away")),
        "no flush event in the log"
    );
    assert_eq!(r.stale_events(), 0, "{}", r.summary());
    r.row(
        "24",
        "5 s of frames queued before the loop starts (real time)",
        "none needed: the queue is flushed, the first tick acts on a fresh frame",
        &format!(
            "flew on; {} datagrams flushed, first tick's frame {first_age_ms:.1} ms old",
            rep.mocap.flushed
        ),
    );
}

/// A companion starved of CPU (a cgroup quota of 1 % of a core where the kernel offers one,
/// else one core shared with 12 busy threads). Either the data behind its setpoints stays
/// young, or the guards fire and it lands; it never sends a setpoint computed from data
/// older than `guards.mocap_stale_ms` while no mocap guard has fired (checked against the
/// world's own exposure times, not only the companion's stamps).
#[test]
fn given_a_starved_companion_then_it_never_commands_on_old_data_without_a_guard() {
    let how = match starve::quota_available() {
        Ok(()) => Starve::Quota { fraction: 0.01 },
        Err(e) => {
            eprintln!("no CPU quota here ({e}): starving with busy threads instead");
            Starve::BusyNeighbours { threads: 12 }
        }
    };
    let r = fly(
        &hover("starved", 10.0),
        "starved",
        WireOptions {
            mocap_rate_hz: Some(240.0),
            starve: Some(how),
            ..WireOptions::default()
        },
    );
    let rep = &r.f.report;
    assert!(!r.f.card.crashed, "{:?}", r.f.card);
    let stale_ms = Config::default().guards.mocap_stale_ms;
    // Walk the log in time order: the mocap guard's state from its events, and every
    // setpoint's true data age (the world's exposure time of the frame behind it).
    let mut guard_fired = false;
    // Events in time order (a stable sort: the log's order within one instant stays).
    let mut in_order: Vec<_> = r.log.events.iter().collect();
    in_order.sort_by(|a, b| a.msg.t_s.total_cmp(&b.msg.t_s));
    let mut events = in_order.into_iter().peekable();
    let mut checked = 0;
    // A stall between the tick's checks and its send (a 1 % quota can deschedule the thread
    // anywhere) ages the data after the checks passed; the stall guard names that setpoint
    // ("the autopilot flew a setpoint from data that old") and counts it towards its LAND.
    let mut stall_at = f64::NEG_INFINITY;
    for t in &r.log.timing {
        while let Some(e) = events.next_if(|e| e.msg.t_s <= t.msg.t_s) {
            if e.msg.name == "guard.mocap" {
                guard_fired = !e.msg.message.contains("fresh") && !e.msg.message.contains("back");
            }
            if e.msg.name == "guard.loop_stall" && e.msg.message.contains("stalled") {
                stall_at = e.msg.t_s;
            }
        }
        let stall_named_it = t.msg.t_s - stall_at < 1.0 / r.rate_hz;
        let (Some(age_ms), Some(frame)) = (t.msg.mocap_age_ms, t.msg.frame) else {
            continue;
        };
        let truth_ms = (t.msg.t_s - f64::from(frame) / r.rate_hz) * 1e3;
        checked += 1;
        assert!(
            guard_fired
                || stall_named_it
                || (age_ms <= stale_ms && truth_ms <= stale_ms + 1e3 / r.rate_hz),
            "setpoint at {:.3} s from data {age_ms:.1} ms old (world: {truth_ms:.1} ms) with no \
             mocap guard fired: {}; events to 0.5 s after: {:?}",
            t.msg.t_s,
            r.summary(),
            r.log
                .events
                .iter()
                .filter(|e| e.msg.t_s <= t.msg.t_s + 0.5)
                .map(|e| format!("{:.4} {}: {}", e.msg.t_s, e.msg.name, e.msg.message))
                .collect::<Vec<_>>()
        );
    }
    assert!(checked > 0, "no setpoint at all");
    let p99 = p(&rep.mocap_age_ms, 99.0);
    let landed_by_guard = r
        .log
        .events
        .iter()
        .any(|e| e.msg.name == "mission" && e.msg.message.contains("guard latched LAND"));
    assert!(
        p99 <= 50.0 || ((r.has("mocap_stale") || r.has("loop_stall")) && landed_by_guard),
        "mocap age p99 {p99:.1} ms and no guard landed it: {}",
        r.summary()
    );
    let outcome = if landed_by_guard {
        format!(
            "landed by the guard's LAND; {} loop stalls, {} setpoints withheld stale",
            rep.loop_stalls, rep.setpoints_withheld_stale
        )
    } else {
        "flew on; mission flown and landed".to_string()
    };
    r.row(
        "25",
        &format!("companion starved: {}, 240 Hz stream", how.label()),
        "every tick on the newest frame; a setpoint whose data aged past 100 ms before it went out is withheld; loop stalls > 100 ms warn, 3 in 10 s → LAND",
        &outcome,
    );
}

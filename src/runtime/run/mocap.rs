//! The loop's NatNet side: drain the sockets, keep the newest frame, decide whether it is
//! ticked on ([`TickPacer`], the [`Watchdog`]), turn it into the estimator's and the EKF's
//! samples, and count what was read and thrown away.
//!
//! **Never on old data.** Each pass reads every queued datagram and keeps only the newest
//! frame (`NatNetClient::poll_newest`); the pacer ticks on it at `runtime.control_rate_hz`
//! whatever the stream's rate (frames between feed the estimator); the queue left by the
//! start-up is flushed before the first tick. Ages are measured from camera mid-exposure
//! (derived from the kernel's arrival stamp), never from the read.

use std::time::{Duration, Instant};

use super::{RunError, RunOptions, RunReport};
use crate::config::Config;
use crate::estimate::MocapSample as EstSample;
use crate::io::natnet::error::PacketCounters;
use crate::io::natnet::pose::MocapSample;
use crate::io::natnet::{NatNetClient, Received};
use crate::log::record::BodyPose;
use crate::log::{Event, Level, LogSender};
use crate::runtime::pacer::{TickPacer, Watchdog};
use crate::runtime::tick::Companion;
use crate::runtime::vision::VisionSample;
use crate::time::Stamp;

/// The vehicle in a received frame: for the estimator (tracked poses only, stamped at
/// mid-exposure) and for the EKF (tracked or not, with Motive's marker error).
fn vehicle_sample(s: &MocapSample) -> (Option<EstSample>, Option<VisionSample>) {
    // Without Motive's clock rate the arrival is the best stamp there is.
    let capture = s.capture.unwrap_or(s.arrival);
    match &s.vehicle {
        Ok(p) => (
            p.tracking_valid.then_some(EstSample {
                stamp: capture,
                pos_w_m: p.pos_w_m,
                att_w_flu: p.q_w_flu,
            }),
            Some(VisionSample {
                capture,
                pos_w_m: p.pos_w_m,
                q_w_flu: p.q_w_flu,
                tracking_valid: p.tracking_valid,
                mean_error_m: p.mean_error_m,
            }),
        ),
        Err(_) => (None, None),
    }
}

/// A frame ticked on, as the tick takes it.
pub(super) struct FrameIn {
    /// The vehicle for the estimator (tracked poses only, stamped at mid-exposure).
    pub(super) sample: Option<EstSample>,
    /// The vehicle for the EKF (tracked or not, with Motive's marker error).
    pub(super) vision: Option<VisionSample>,
    pub(super) target: Option<BodyPose>,
    /// When the datagram was read, on the run's clock.
    pub(super) rx: Stamp,
    /// The longest any datagram read since the last tick waited in the queue, µs.
    pub(super) queue_delay_us: f64,
    frame_number: i32,
}

/// The reader's state between passes.
pub(super) struct MocapIntake {
    pacer: TickPacer,
    watchdog: Watchdog,
    stream_period_s: f64,
    counters_at_start: PacketCounters,
    untracked: u64,
    newest_frame: Option<i32>,
    queue_warned: Option<(Instant, u64)>,
    /// The longest wait in the queue of any datagram read since the last tick, s.
    backlog_s: f64,
    /// When the run started (the frames' read times in the report are from it).
    wall: Instant,
}

impl MocapIntake {
    /// Whatever queued while the preflight and the devices came up is old news: read it all
    /// and throw it away, so the first tick acts on a frame that arrives from now on.
    pub(super) fn start(
        cfg: &Config,
        natnet: &mut NatNetClient,
        report: &mut RunReport,
        log: &LogSender,
        now: Stamp,
        wall: Instant,
    ) -> Result<Self, RunError> {
        let control_period = Duration::from_secs_f64(1.0 / cfg.runtime.control_rate_hz.max(1.0));
        let counters_at_start = natnet.counters().clone();
        let flushed = natnet.flush()?;
        report.mocap.flushed = u64::from(flushed.datagrams);
        report.mocap.arrival_source = Some(natnet.arrival_source());
        if flushed.datagrams > 0 {
            warn(
                log,
                Level::Info,
                format!(
                    "start: {} datagrams ({} frames) queued before the first tick, thrown away",
                    flushed.datagrams, flushed.new_frames
                ),
                now,
            );
        }
        Ok(Self {
            pacer: TickPacer::new(cfg.runtime.control_rate_hz, cfg.mocap.expected_rate_hz),
            // The watchdog: without a frame to tick on for two control periods, tick anyway
            // so the guards see the gap.
            watchdog: Watchdog::new(control_period * 2, Instant::now()),
            stream_period_s: 1.0 / cfg.mocap.expected_rate_hz.max(1.0),
            counters_at_start,
            untracked: 0,
            newest_frame: None,
            queue_warned: None,
            backlog_s: 0.0,
            wall,
        })
    }

    /// One pass: `None` when no tick is due (a frame between ticks went to the estimator,
    /// or nothing came and the watchdog is not due); `Some(frame)` for a tick, on a frame
    /// or (`Some(None)`) on the watchdog.
    pub(super) fn next(
        &mut self,
        natnet: &mut NatNetClient,
        companion: &mut Companion,
        report: &mut RunReport,
        opts: &RunOptions,
        log: &LogSender,
    ) -> Result<Option<Option<Received>>, RunError> {
        // The watchdog counts silence the loop heard, not its own stalls (runtime::pacer).
        let received = natnet.poll_newest(self.watchdog.wait(Instant::now()))?;
        if received.is_none() {
            self.watchdog.heard_nothing(Instant::now());
        }
        let drained = natnet.last_drain();
        let m = &mut report.mocap;
        m.datagrams += u64::from(drained.datagrams);
        m.superseded += u64::from(drained.superseded);
        m.duplicates += u64::from(drained.duplicates);
        m.out_of_order += u64::from(drained.out_of_order);
        if let Some(b) = drained.queued_bytes {
            m.queued_bytes_max = m.queued_bytes_max.max(b);
        }
        // The reader's backlog: the longest any datagram waited before this read (the frame
        // handed over is the newest and may have just arrived; the oldest says how far
        // behind the stream the loop was).
        self.backlog_s = self.backlog_s.max(drained.max_queue_delay_s);
        if drained.max_queue_delay_s > self.stream_period_s {
            m.queue_delay_over_period += 1;
            self.warn_queue_delay(drained.max_queue_delay_s, report, log, opts.clock.now());
        }
        if let Some(r) = &received {
            report.frames_rx += 1;
            if !self.pacer.admit(r.frame.frame_number) {
                // A frame between ticks: the estimator takes it, the loop does not tick.
                match vehicle_sample(&natnet.sample(r)).0 {
                    Some(s) => {
                        companion.observe(&s);
                        if companion.mocap_last() == Some(s.stamp) {
                            self.newest_frame = Some(r.frame.frame_number);
                        }
                    }
                    None => self.untracked += 1,
                }
                report.mocap.between_ticks += 1;
                if let Some(tx) = &opts.on_tick {
                    let _ = tx.send((true, false));
                }
                return Ok(None);
            }
        } else if !self.watchdog.due(Instant::now()) {
            return Ok(None);
        }
        self.watchdog.ticked(Instant::now());
        if let Some(r) = &received {
            report
                .rx_wall_s
                .push(r.rx_wall.saturating_duration_since(self.wall).as_secs_f64());
        }
        Ok(Some(received))
    }

    /// The frame ticked on, with the warnings its stamps call for.
    pub(super) fn frame(
        &mut self,
        natnet: &NatNetClient,
        r: &Received,
        report: &mut RunReport,
        log: &LogSender,
        now: Stamp,
    ) -> FrameIn {
        let s = natnet.sample(r);
        let c = natnet.counters();
        if c.latency_implausible > report.mocap_latency_implausible {
            report.mocap_latency_implausible = c.latency_implausible;
            warn(
                log,
                Level::Warning,
                format!(
                    "frame {}: implausible system latency (Motive's clock stepped?); stamped \
                     with the last plausible one ({} so far)",
                    s.frame_number, c.latency_implausible
                ),
                now,
            );
        }
        let stamps_off = c.arrival_implausible;
        if stamps_off > report.mocap_arrival_implausible {
            // The first, then every 1000th: a stepped wall clock, not a per-frame event.
            let was = report.mocap_arrival_implausible;
            if was == 0 || stamps_off / 1000 > was / 1000 {
                warn(
                    log,
                    Level::Warning,
                    format!(
                        "kernel arrival stamps disagree with the wall clock (stepped?): frames \
                         stamped at their read instead ({stamps_off} so far)"
                    ),
                    now,
                );
            }
            report.mocap_arrival_implausible = stamps_off;
        }
        // One decode of the frame's bodies for the warnings, the estimator and the EKF.
        let (sample, vision) = vehicle_sample(&s);
        if sample.is_none() {
            self.untracked += 1;
        }
        // Without Motive's clock rate the arrival is the best stamp there is.
        let capture = s.capture.unwrap_or(s.arrival);
        let target = match &s.target {
            Some(Ok(t)) => Some(BodyPose {
                stamp: capture,
                pos_w_m: t.pos_w_m,
                att_w_b: t.q_w_flu,
                tracked: t.tracking_valid,
            }),
            _ => None,
        };
        let queue_delay_us = self.backlog_s.max(r.queue_delay_s) * 1e6;
        FrameIn {
            sample,
            vision,
            target,
            rx: s.rx,
            queue_delay_us,
            frame_number: r.frame.frame_number,
        }
    }

    /// After the tick: the backlog starts again, and the newest frame the estimator has taken
    /// is the one the tick's record names.
    pub(super) fn ticked(&mut self, companion: &Companion, frame: Option<&FrameIn>) -> Option<i32> {
        self.backlog_s = 0.0;
        if let Some(f) = frame
            && let Some(s) = &f.sample
            && companion.mocap_last() == Some(s.stamp)
        {
            self.newest_frame = Some(f.frame_number);
        }
        self.newest_frame
    }

    /// Frames never seen (gaps in Motive's numbering: the network or Motive lost them) and
    /// frames without a tracked vehicle. Superseded and duplicate frames were seen: not lost.
    pub(super) fn finish(&self, natnet: &NatNetClient, report: &mut RunReport) {
        let c = natnet.counters();
        report.frames_dropped =
            self.untracked + (c.frames_dropped - self.counters_at_start.frames_dropped);
        report.mocap.kernel_drops = natnet.kernel_drops();
    }

    /// Datagrams that queued for longer than one mocap period: the first such read is a
    /// warning event at once, later ones at most one event a second (with the count since
    /// the last), so a backlog is visible in the log without filling it.
    fn warn_queue_delay(&mut self, waited_s: f64, report: &RunReport, log: &LogSender, now: Stamp) {
        let n = report.mocap.queue_delay_over_period;
        let due = self
            .queue_warned
            .is_none_or(|(at, _)| at.elapsed() >= Duration::from_secs(1));
        if due {
            let since = self.queue_warned.map_or(n, |(_, seen)| n - seen);
            let text = format!(
                "datagrams queued {:.1} ms before they were read (more than one {:.1} ms \
                 period; {since} such read(s) since the last warning, {n} in all): the \
                 companion is falling behind the stream",
                waited_s * 1e3,
                self.stream_period_s * 1e3
            );
            warn(log, Level::Warning, text, now);
            self.queue_warned = Some((Instant::now(), n));
        }
    }
}

fn warn(log: &LogSender, level: Level, message: String, now: Stamp) {
    let _ = log.event(Event {
        stamp: now,
        level,
        source: "mocap",
        message: message.into(),
    });
}

//! Stream health for `osprey mocap listen`: per-body rate, latency, tracking validity.
//!
//! Rates are measured on the *capture* clock (mid-exposure ticks), which is what the
//! cameras did, and on the receive clock, which is what reached us; a gap between the two
//! points at the network or at this host. Pure bookkeeping: no clock reads, no I/O.

use std::collections::BTreeMap;

use super::frame::FrameOfData;
use super::pose::FrameTiming;

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct BodyStats {
    pub id: i32,
    pub name: Option<String>,
    pub frames: u64,
    pub valid_frames: u64,
    /// Frames per second of camera time (from mid-exposure ticks).
    pub rate_hz: Option<f64>,
    /// Frames per second of receive time.
    pub rx_rate_hz: Option<f64>,
    pub mean_error_m: Option<f64>,
    #[serde(skip)]
    first: Option<(f64, f64)>,
    #[serde(skip)]
    last: Option<(f64, f64)>,
    #[serde(skip)]
    error_sum_m: f64,
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct LatencyStats {
    pub count: u64,
    pub mean_ms: f64,
    pub min_ms: f64,
    pub max_ms: f64,
}

impl LatencyStats {
    fn add(&mut self, ms: f64) {
        if self.count == 0 {
            self.min_ms = ms;
            self.max_ms = ms;
        }
        self.count += 1;
        self.mean_ms += (ms - self.mean_ms) / self.count as f64;
        self.min_ms = self.min_ms.min(ms);
        self.max_ms = self.max_ms.max(ms);
    }
}

#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StreamMonitor {
    pub frames: u64,
    pub bodies: BTreeMap<i32, BodyStats>,
    pub system_latency: LatencyStats,
    pub software_latency: LatencyStats,
}

impl StreamMonitor {
    /// Account for one frame received at `rx_s` (local clock, seconds).
    pub fn add(
        &mut self,
        frame: &FrameOfData,
        timing: Option<&FrameTiming>,
        rx_s: f64,
        name_of: impl Fn(i32) -> Option<String>,
    ) {
        self.frames += 1;
        if let Some(t) = timing {
            self.system_latency.add(t.system_latency_s * 1e3);
            self.software_latency.add(t.software_latency_s * 1e3);
        }
        // Without the server clock the software timestamp stands in for capture time.
        let cap_s = timing.map_or(frame.suffix.timestamp_s, |t| t.mid_exposure_s);
        for rb in &frame.rigid_bodies {
            let b = self.bodies.entry(rb.id).or_insert_with(|| BodyStats {
                id: rb.id,
                ..Default::default()
            });
            if b.name.is_none() {
                b.name = name_of(rb.id);
            }
            b.frames += 1;
            if !rb.tracking_valid() {
                continue;
            }
            b.valid_frames += 1;
            b.error_sum_m += f64::from(rb.mean_error_m);
            b.mean_error_m = Some(b.error_sum_m / b.valid_frames as f64);
            b.first.get_or_insert((cap_s, rx_s));
            b.last = Some((cap_s, rx_s));
            if let (Some((c0, r0)), Some((c1, r1))) = (b.first, b.last) {
                let n = (b.valid_frames - 1) as f64;
                b.rate_hz = (c1 > c0).then(|| n / (c1 - c0));
                b.rx_rate_hz = (r1 > r0).then(|| n / (r1 - r0));
            }
        }
    }
}

/// How far behind the stream the reader is: each frame's queue delay (kernel arrival →
/// read), its age at read (camera mid-exposure → read), and the bytes found queued. Samples
/// are thinned evenly past 65 536 (`runtime::timing::Decimator`), so a long listen stays in
/// bounded memory. Pure bookkeeping.
#[derive(Debug, Clone, Default)]
pub struct QueueMonitor {
    delay_us: Vec<f64>,
    age_ms: Vec<f64>,
    delay_keep: crate::runtime::timing::Decimator,
    age_keep: crate::runtime::timing::Decimator,
    pub queued_bytes_max: u64,
    pub queued_bytes_last: Option<u64>,
    first_rx_s: Option<f64>,
    last_rx_s: f64,
    frames: u64,
}

/// [`QueueMonitor`]'s figures.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct QueueSummary {
    /// Frames handed over per second of receive time.
    pub rate_read_hz: Option<f64>,
    pub queue_delay_p50_us: Option<f64>,
    pub queue_delay_p99_us: Option<f64>,
    pub queue_delay_max_us: Option<f64>,
    /// The age of each frame when it was read: camera mid-exposure → read (a listener
    /// writes no setpoint; in flight the same keys run to the setpoint written). `None`
    /// without Motive's clock rate.
    pub mocap_age_p50_ms: Option<f64>,
    pub mocap_age_p99_ms: Option<f64>,
    pub mocap_age_max_ms: Option<f64>,
    /// Most bytes queued on the client's sockets before a read (`ss -m`'s `r`).
    pub queued_bytes_max: u64,
}

impl QueueMonitor {
    /// One frame read at `rx_s` (local clock) after `queue_delay_s` in the queue, captured
    /// `age_s` before the read; `queued` bytes were waiting just before it was read.
    pub fn add(&mut self, rx_s: f64, queue_delay_s: f64, age_s: Option<f64>, queued: Option<u64>) {
        self.frames += 1;
        self.first_rx_s.get_or_insert(rx_s);
        self.last_rx_s = rx_s;
        self.delay_keep
            .push(&mut self.delay_us, queue_delay_s * 1e6, false);
        if let Some(a) = age_s {
            self.age_keep.push(&mut self.age_ms, a * 1e3, false);
        }
        if let Some(q) = queued {
            self.queued_bytes_max = self.queued_bytes_max.max(q);
        }
        self.queued_bytes_last = queued;
    }

    pub fn summary(&self) -> QueueSummary {
        let p = crate::scorecard::percentile;
        let max = |v: &[f64]| v.iter().copied().reduce(f64::max);
        let span = self.first_rx_s.map(|f| self.last_rx_s - f);
        QueueSummary {
            rate_read_hz: span
                .filter(|s| *s > 0.0)
                .map(|s| (self.frames - 1) as f64 / s),
            queue_delay_p50_us: p(&self.delay_us, 50.0),
            queue_delay_p99_us: p(&self.delay_us, 99.0),
            queue_delay_max_us: max(&self.delay_us),
            mocap_age_p50_ms: p(&self.age_ms, 50.0),
            mocap_age_p99_ms: p(&self.age_ms, 99.0),
            mocap_age_max_ms: max(&self.age_ms),
            queued_bytes_max: self.queued_bytes_max,
        }
    }
}

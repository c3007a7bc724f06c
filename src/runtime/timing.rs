//! Loop-timing statistics of a run: the mocap → setpoint latency histogram (NatNet datagram
//! read → SET_ATTITUDE_TARGET written to the socket) and the jitter of the mocap-driven
//! loop (the period between successive frame receipts against the nominal 1/rate).
//! Pure functions over the samples [`super::run::RunReport`] collects; `osprey sitl` and
//! `osprey fly` print them.

/// Order statistics of one set of samples (same unit as the samples).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    pub n: usize,
    pub mean: f64,
    pub p50: f64,
    pub p90: f64,
    pub p99: f64,
    pub p999: f64,
    pub max: f64,
}

/// Nearest-rank quantile of sorted samples.
fn quantile(sorted: &[f64], q: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * q).round() as usize;
    sorted
        .get(i.min(sorted.len() - 1))
        .copied()
        .unwrap_or(f64::NAN)
}

/// `None` for no samples. Non-finite samples are left out.
pub fn summarize(samples: &[f64]) -> Option<Summary> {
    let mut s: Vec<f64> = samples.iter().copied().filter(|x| x.is_finite()).collect();
    if s.is_empty() {
        return None;
    }
    s.sort_by(f64::total_cmp);
    Some(Summary {
        n: s.len(),
        mean: s.iter().sum::<f64>() / s.len() as f64,
        p50: quantile(&s, 0.5),
        p90: quantile(&s, 0.9),
        p99: quantile(&s, 0.99),
        p999: quantile(&s, 0.999),
        max: s.last().copied().unwrap_or(f64::NAN),
    })
}

/// Counts per bucket: `(upper edge, count)` for each edge, then `(∞, rest)`.
pub fn histogram(samples: &[f64], edges: &[f64]) -> Vec<(f64, usize)> {
    let mut out: Vec<(f64, usize)> = edges.iter().map(|e| (*e, 0)).collect();
    out.push((f64::INFINITY, 0));
    for x in samples.iter().filter(|x| x.is_finite()) {
        let i = edges.iter().position(|e| x <= e).unwrap_or(edges.len());
        if let Some(b) = out.get_mut(i) {
            b.1 += 1;
        }
    }
    out
}

/// Bucket edges for latencies in µs: 1-2-5 steps from 10 µs to 100 ms.
pub const LATENCY_EDGES_US: [f64; 13] = [
    10.0, 20.0, 50.0, 100.0, 200.0, 500.0, 1e3, 2e3, 5e3, 1e4, 2e4, 5e4, 1e5,
];

/// The mocap loop's jitter, from the frame receipt times (wall clock, s).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Jitter {
    pub nominal_period_us: f64,
    /// |period − nominal| over successive receipts, µs.
    pub period_err_us: Summary,
    /// Periods whose error exceeds `threshold_us`.
    pub periods_over_threshold: usize,
    pub threshold_us: f64,
    /// Ticks whose setpoint was written more than one nominal period after its frame was
    /// read: the loop missed its deadline (the next frame was already due).
    pub deadline_misses: usize,
}

/// `rx_wall_s`: receipt times of successive frames; `latency_us`: receipt → setpoint per
/// tick that sent one. `None` with fewer than two receipts.
pub fn jitter(
    rx_wall_s: &[f64],
    latency_us: &[f64],
    rate_hz: f64,
    threshold_us: f64,
) -> Option<Jitter> {
    if !(rate_hz.is_finite() && rate_hz > 0.0) {
        return None;
    }
    let nominal_us = 1e6 / rate_hz;
    let err: Vec<f64> = rx_wall_s
        .windows(2)
        .map(|w| ((w[1] - w[0]) * 1e6 - nominal_us).abs())
        .collect();
    let period_err_us = summarize(&err)?;
    Some(Jitter {
        nominal_period_us: nominal_us,
        period_err_us,
        periods_over_threshold: err.iter().filter(|e| **e > threshold_us).count(),
        threshold_us,
        deadline_misses: latency_us.iter().filter(|l| **l > nominal_us).count(),
    })
}

/// The latency summary and histogram as text (one line per non-empty bucket).
pub fn latency_report(latency_us: &[f64]) -> String {
    let Some(s) = summarize(latency_us) else {
        return "mocap→setpoint latency: no samples\n".into();
    };
    let mut out = format!(
        "mocap→setpoint latency (NatNet read → SET_ATTITUDE_TARGET written), {} ticks: \
         p50 {:.0} µs, p90 {:.0} µs, p99 {:.0} µs, p99.9 {:.0} µs, max {:.0} µs\n",
        s.n, s.p50, s.p90, s.p99, s.p999, s.max
    );
    let mut lower = 0.0;
    for (edge, count) in histogram(latency_us, &LATENCY_EDGES_US) {
        if count > 0 {
            let upper = if edge.is_finite() {
                format!("{edge:.0}")
            } else {
                "∞".into()
            };
            let bar = "#".repeat(((count as f64 / s.n as f64) * 50.0).ceil() as usize);
            out.push_str(&format!(
                "  ({lower:>6.0}, {upper:>6}] µs {count:>7}  {bar}\n"
            ));
        }
        lower = edge;
    }
    out
}

/// The jitter as one line.
pub fn jitter_report(j: &Jitter) -> String {
    let e = &j.period_err_us;
    format!(
        "loop jitter ({:.0} µs period, {} periods): |period error| p50 {:.0} µs, p99 {:.0} µs, \
         p99.9 {:.0} µs, max {:.0} µs; {} over {:.0} µs; {} deadline misses (setpoint later \
         than one period after its frame)\n",
        j.nominal_period_us,
        e.n,
        e.p50,
        e.p99,
        e.p999,
        e.max,
        j.periods_over_threshold,
        j.threshold_us,
        j.deadline_misses
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn given_1000_samples_then_the_quantiles_are_the_nearest_ranks() {
        let v: Vec<f64> = (1..=1000).map(f64::from).collect();
        let s = summarize(&v).unwrap();
        assert_eq!(s.n, 1000);
        assert_eq!(s.p50, 501.0);
        assert_eq!(s.p99, 990.0);
        assert_eq!(s.p999, 999.0);
        assert_eq!(s.max, 1000.0);
        assert!((s.mean - 500.5).abs() < 1e-12);
        assert!(summarize(&[]).is_none());
        assert!(summarize(&[f64::NAN]).is_none());
    }

    #[test]
    fn given_samples_then_every_one_lands_in_one_bucket() {
        let h = histogram(&[5.0, 10.0, 11.0, 1e9, f64::NAN], &[10.0, 100.0]);
        assert_eq!(h, vec![(10.0, 2), (100.0, 1), (f64::INFINITY, 1)]);
        let text = latency_report(&[15.0, 15.0, 600.0]);
        assert!(text.contains("3 ticks"), "{text}");
        assert!(text.contains("(    10,     20] µs       2"), "{text}");
        assert!(text.contains("(   500,   1000] µs       1"), "{text}");
    }

    #[test]
    fn given_a_late_frame_and_a_slow_tick_then_jitter_counts_both() {
        // Given receipts at 100 Hz with one frame 3 ms late (two periods off by 3 ms)
        let mut rx: Vec<f64> = (0..100).map(|k| f64::from(k) * 0.01).collect();
        rx[50] += 0.003;
        // and one tick whose setpoint took 12 ms
        let lat = [100.0, 12_000.0, 150.0];
        let j = jitter(&rx, &lat, 100.0, 1000.0).unwrap();
        // Then
        assert_eq!(j.period_err_us.n, 99);
        assert!((j.period_err_us.max - 3000.0).abs() < 1e-6, "{j:?}");
        assert_eq!(j.periods_over_threshold, 2);
        assert_eq!(j.deadline_misses, 1);
        assert!(jitter(&rx[..1], &lat, 100.0, 1000.0).is_none());
        assert!(jitter_report(&j).contains("1 deadline misses"));
    }
}

/// Timing samples kept for the report's percentiles without growing for ever: every sample
/// up to [`Decimator::CAP`], then every 2nd, every 4th, … (the kept half thinned each time
/// the vector fills), so a long flight keeps an evenly spread subset in bounded memory.
/// With `keep_all` (SITL scorecards) every sample is kept.
#[derive(Debug, Default, Clone)]
pub struct Decimator {
    stride: u64,
    seen: u64,
}

impl Decimator {
    pub const CAP: usize = 1 << 16;

    pub fn push(&mut self, v: &mut Vec<f64>, x: f64, keep_all: bool) {
        if keep_all {
            v.push(x);
            return;
        }
        let stride = self.stride.max(1);
        if self.seen % stride == 0 {
            if v.len() >= Self::CAP {
                let mut i = 0;
                v.retain(|_| {
                    i += 1;
                    i % 2 == 1
                });
                self.stride = stride * 2;
            }
            if self.seen % self.stride.max(1) == 0 {
                v.push(x);
            }
        }
        self.seen += 1;
    }
}

#[cfg(test)]
mod decimator_tests {
    use super::Decimator;

    #[test]
    fn given_a_long_run_then_the_timing_samples_stay_bounded_and_evenly_spread() {
        let mut d = Decimator::default();
        let mut v = Vec::new();
        let n = 10 * Decimator::CAP as u64 + 123;
        for i in 0..n {
            d.push(&mut v, i as f64, false);
        }
        assert!(v.len() <= Decimator::CAP, "{}", v.len());
        assert!(v.len() >= Decimator::CAP / 4, "{}", v.len());
        // Evenly spread over the whole run: the median of the kept samples is the run's.
        let mut s = v.clone();
        s.sort_by(f64::total_cmp);
        let median = s[s.len() / 2];
        assert!(
            (median / n as f64 - 0.5).abs() < 0.02,
            "median {median} of {n}"
        );
        // Keeping everything keeps everything.
        let mut all = Vec::new();
        let mut d = Decimator::default();
        for i in 0..1000 {
            d.push(&mut all, f64::from(i), true);
        }
        assert_eq!(all.len(), 1000);
    }
}

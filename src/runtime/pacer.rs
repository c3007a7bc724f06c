//! Which mocap frames the control loop ticks on: the configured control rate
//! (`runtime.control_rate_hz`), not the stream's.
//!
//! Motive streams at 120, 240 or 360 Hz; the loop runs its position law at the control rate
//! (the paper's experiment: 120 Hz, one tick per frame). The choice is made on Motive's
//! **frame numbers**, which count camera frames at the stream rate, not on arrival times: a
//! frame is ticked on when at least `stream/control − ½` frames have passed since the last
//! one ticked on (so 120 → every frame, 240 → every 2nd, 360 → every 3rd, 200 → every 2nd),
//! which keeps the ticks evenly spaced in camera time whatever the network's jitter, and
//! ticks on a frame the moment it arrives (no waiting for a deadline, which would act on
//! data one period old). A frame that was lost simply lets the next one in. A frame number
//! that goes backwards (Motive restarted its count) is ticked on and restarts the count.
//!
//! Pure: frame numbers in, a yes/no out. [`Watchdog`] decides when the loop ticks without a
//! frame.

use std::time::{Duration, Instant};

/// See the module docs.
#[derive(Debug, Clone)]
pub struct TickPacer {
    /// Frames that must pass between two ticked frames.
    min_frames: f64,
    last: Option<i32>,
}

impl TickPacer {
    /// For a stream of `stream_rate_hz` and a loop of `control_rate_hz`.
    pub fn new(control_rate_hz: f64, stream_rate_hz: f64) -> Self {
        let ratio = if control_rate_hz > 0.0 && stream_rate_hz > 0.0 {
            stream_rate_hz / control_rate_hz
        } else {
            1.0
        };
        Self {
            min_frames: (ratio - 0.5).max(0.0),
            last: None,
        }
    }

    /// Whether to tick on frame `number` (and remember it if so).
    pub fn admit(&mut self, number: i32) -> bool {
        let go = match self.last {
            None => true,
            Some(last) => {
                let d = i64::from(number) - i64::from(last);
                d <= 0 || d as f64 >= self.min_frames
            }
        };
        if go {
            self.last = Some(number);
        }
        go
    }
}

/// The rate the loop ticks at for a stream of `stream_rate_hz` (≤ `control_rate_hz`): the
/// stream's rate divided by the frames between ticks.
pub fn tick_rate_hz(control_rate_hz: f64, stream_rate_hz: f64) -> f64 {
    let p = TickPacer::new(control_rate_hz, stream_rate_hz);
    stream_rate_hz / p.min_frames.ceil().max(1.0)
}

/// When the loop ticks without a frame: after a window (two control periods) of silence so
/// that the guards see a gap in the stream.
///
/// The window counts silence the loop *heard*. A loop that was itself stalled past its window
/// — its process starved, or its host paused, between two waits or inside one — was not
/// listening: it listens one window more, once per tick, before the frame-less tick. So the
/// mocap guards judge the age of the stream, whose frames may be one read away, and not the
/// loop's own stall (`guards::stall` judges that). Once per tick, so a loop that stalls at
/// every wait still ticks: at most a window and a stall later than a loop that does not.
///
/// Pure: instants in, a wait and a yes/no out.
#[derive(Debug, Clone)]
pub struct Watchdog {
    window: Duration,
    due: Instant,
    relistened: bool,
}

impl Watchdog {
    /// Armed at `now`: the first frame-less tick is one window away.
    pub fn new(window: Duration, now: Instant) -> Self {
        Self {
            window,
            due: now + window,
            relistened: false,
        }
    }

    /// The loop is about to wait for a frame at `now`: how long it may wait.
    pub fn wait(&mut self, now: Instant) -> Duration {
        self.relisten_if_stalled(now);
        self.due.saturating_duration_since(now)
    }

    /// A wait ended at `now` without a frame to tick on.
    pub fn heard_nothing(&mut self, now: Instant) {
        self.relisten_if_stalled(now);
    }

    /// Whether the frame-less tick is due at `now`.
    pub fn due(&self, now: Instant) -> bool {
        now >= self.due
    }

    /// The loop ticked at `now` (on a frame or without one).
    pub fn ticked(&mut self, now: Instant) {
        self.due = now + self.window;
        self.relistened = false;
    }

    fn relisten_if_stalled(&mut self, now: Instant) {
        if !self.relistened && now.saturating_duration_since(self.due) > self.window {
            self.due = now + self.window;
            self.relistened = true;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ticked(control: f64, stream: f64, frames: impl Iterator<Item = i32>) -> Vec<i32> {
        let mut p = TickPacer::new(control, stream);
        frames.filter(|&n| p.admit(n)).collect()
    }

    #[test]
    fn given_streams_users_run_then_the_loop_ticks_at_its_own_rate() {
        // 120 Hz stream: every frame.
        assert_eq!(ticked(120.0, 120.0, 0..6), vec![0, 1, 2, 3, 4, 5]);
        // 240 and 360 Hz: every 2nd and 3rd frame — 120 ticks in each second.
        assert_eq!(ticked(120.0, 240.0, 0..240).len(), 120);
        assert_eq!(ticked(120.0, 360.0, 0..360).len(), 120);
        assert_eq!(ticked(120.0, 360.0, 0..7), vec![0, 3, 6]);
        // A stream slower than the loop: every frame (the loop cannot tick without data).
        assert_eq!(ticked(120.0, 100.0, 0..5), vec![0, 1, 2, 3, 4]);
        // 200 Hz: every 2nd frame, 100 ticks a second (never faster than the control rate).
        assert_eq!(ticked(120.0, 200.0, 0..200).len(), 100);
        for (stream, rate) in [
            (120.0, 120.0),
            (240.0, 120.0),
            (360.0, 120.0),
            (200.0, 100.0),
            (100.0, 100.0),
        ] {
            assert_eq!(tick_rate_hz(120.0, stream), rate, "{stream} Hz stream");
        }
    }

    #[test]
    fn given_lost_and_superseded_frames_then_the_next_one_that_arrives_is_ticked_on() {
        // 240 Hz: frame 2 lost, 3 arrives — ticked on (its turn is past); then every 2nd again.
        assert_eq!(
            ticked(120.0, 240.0, [0, 1, 3, 4, 5, 6, 7].into_iter()),
            vec![0, 3, 5, 7]
        );
        // A burst drained to its newest: 0, then 9 (frames 1–8 superseded), then 11.
        assert_eq!(
            ticked(120.0, 240.0, [0, 9, 10, 11].into_iter()),
            vec![0, 9, 11]
        );
    }

    #[test]
    fn given_motive_restarting_its_frame_count_then_the_pacer_follows() {
        assert_eq!(
            ticked(120.0, 240.0, [5000, 5002, 3, 4, 5].into_iter()),
            vec![5000, 5002, 3, 5]
        );
    }

    #[test]
    fn given_silence_heard_then_the_watchdog_ticks_after_its_window() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut w = Watchdog::new(ms(17), t0);
        assert_eq!(w.wait(t0), ms(17));
        w.heard_nothing(t0 + ms(17));
        assert!(!w.due(t0 + ms(16)) && w.due(t0 + ms(17)));
        w.ticked(t0 + ms(17));
        assert_eq!(w.wait(t0 + ms(20)), ms(14));
    }

    #[test]
    fn given_a_stall_of_the_loop_then_it_listens_one_window_more_once_per_tick() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut w = Watchdog::new(ms(17), t0);
        // Stalled 1.7 s before it could wait: not silence it heard. It listens a window.
        let woke = t0 + ms(1700);
        assert_eq!(w.wait(woke), ms(17));
        assert!(!w.due(woke));
        // Stalled again inside that wait: no second reprieve before a tick.
        let again = woke + ms(500);
        w.heard_nothing(again);
        assert!(w.due(again));
        assert_eq!(w.wait(again), Duration::ZERO);
        // After the tick, the next stall gets its window again.
        w.ticked(again);
        let later = again + ms(900);
        w.heard_nothing(later);
        assert!(!w.due(later) && w.due(later + ms(17)));
    }

    #[test]
    fn given_a_wait_that_returned_late_but_within_a_window_then_it_is_silence() {
        let t0 = Instant::now();
        let ms = Duration::from_millis;
        let mut w = Watchdog::new(ms(17), t0);
        // Back 10 ms past the deadline (scheduling jitter): the tick is due, no reprieve.
        w.heard_nothing(t0 + ms(27));
        assert!(w.due(t0 + ms(27)));
    }
}

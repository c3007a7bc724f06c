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
//! Pure: frame numbers in, a yes/no out.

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
}

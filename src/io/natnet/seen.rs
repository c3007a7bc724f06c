//! Which recent frame numbers the client has seen: the second copy of a frame (Motive's
//! multicast and its unicast to registered clients deliver each frame twice) is told from a
//! frame that was never seen but arrives after a newer one (reordered on the way).
//!
//! A ring of [`WINDOW`] bits indexed by frame number: O(1) to test and set, and advancing the
//! newest frame clears only the slots it passes. The window covers [`WINDOW`] frames (2.8 s at
//! 360 Hz) — as far back as a frame number can go before the client takes it for Motive
//! restarting its count — so a burst after a stall, read one socket and then the other,
//! still counts each second copy as the duplicate it is.

/// Frames remembered behind the newest.
pub const WINDOW: i64 = 1024;
const WORDS: usize = (WINDOW / 64) as usize;

#[derive(Debug, Clone)]
pub struct SeenFrames {
    bits: [u64; WORDS],
    newest: Option<i64>,
}

impl Default for SeenFrames {
    fn default() -> Self {
        Self {
            bits: [0; WORDS],
            newest: None,
        }
    }
}

fn slot(n: i64) -> (usize, u64) {
    let i = n.rem_euclid(WINDOW) as usize;
    (i / 64, 1u64 << (i % 64))
}

impl SeenFrames {
    /// Forget everything.
    pub fn clear(&mut self) {
        *self = Self::default();
    }

    /// Whether frame `n` (within the window behind the newest) was seen; false outside it.
    pub fn contains(&self, n: i64) -> bool {
        match self.newest {
            Some(top) if n <= top && top - n < WINDOW => {
                let (w, b) = slot(n);
                self.bits.get(w).is_some_and(|x| x & b != 0)
            }
            _ => false,
        }
    }

    /// Mark frame `n` seen. A frame newer than the newest moves the window up (the slots it
    /// passes are cleared); one that is older than the window is not remembered.
    pub fn insert(&mut self, n: i64) {
        match self.newest {
            Some(top) if n > top => {
                if n - top >= WINDOW {
                    self.bits = [0; WORDS];
                } else {
                    for k in top + 1..n {
                        let (w, b) = slot(k);
                        if let Some(x) = self.bits.get_mut(w) {
                            *x &= !b;
                        }
                    }
                }
                self.newest = Some(n);
            }
            Some(top) if top - n >= WINDOW => return,
            Some(_) => {}
            None => {
                self.bits = [0; WORDS];
                self.newest = Some(n);
            }
        }
        let (w, b) = slot(n);
        if let Some(x) = self.bits.get_mut(w) {
            *x |= b;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_copy_is_seen_however_far_back_within_the_window() {
        let mut s = SeenFrames::default();
        for n in 100..700 {
            s.insert(n);
        }
        // A burst read one socket first: 600 frames later, the other socket's copies.
        assert!((100..700).all(|n| s.contains(n)));
        // Never seen: the gap and the future.
        assert!(!s.contains(99) && !s.contains(700));
    }

    #[test]
    fn advancing_forgets_what_falls_out_and_clears_the_slots_it_passes() {
        let mut s = SeenFrames::default();
        s.insert(0);
        s.insert(5);
        // 1..4 were skipped (lost): not seen, even though their slots once held old frames.
        assert!(s.contains(0) && s.contains(5) && !s.contains(3));
        s.insert(WINDOW + 3);
        // Frame 0 left the window; frame 5 is WINDOW − 2 back, still in it.
        assert!(!s.contains(0) && s.contains(5) && s.contains(WINDOW + 3));
        s.insert(WINDOW + 5);
        // Frame 5's slot is now frame WINDOW + 5's; WINDOW + 4 was passed, never seen.
        assert!(!s.contains(5) && s.contains(WINDOW + 5));
        assert!(!s.contains(WINDOW + 4), "a passed slot is cleared");
        // A jump beyond the window forgets everything.
        s.insert(10 * WINDOW);
        assert!(!s.contains(WINDOW + 5) && s.contains(10 * WINDOW));
        // Too old to remember: ignored.
        s.insert(0);
        assert!(!s.contains(0));
        s.clear();
        assert!(!s.contains(10 * WINDOW));
    }

    #[test]
    fn negative_frame_numbers_index_the_ring_too() {
        let mut s = SeenFrames::default();
        s.insert(-3);
        s.insert(2);
        assert!(s.contains(-3) && s.contains(2) && !s.contains(-1));
    }
}

//! Pairing RGB with depth by stamp, and the one-frame hand-over from the DDS side to inference.
//!
//! Reception never waits on inference: the newest synchronised pair replaces any pair that
//! inference has not yet taken, and each replaced pair is counted as dropped.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::Duration;

/// Something with a capture time, in nanoseconds.
pub trait Stamped {
    fn stamp_nanos(&self) -> i64;
}

/// Matches two streams by stamp: each arrival is paired with the closest waiting message of the
/// other stream within `slop`; messages older than a match are dropped.
pub struct StampPairer<A, B> {
    slop_ns: i64,
    capacity: usize,
    a: VecDeque<A>,
    b: VecDeque<B>,
    /// Messages that never found a partner.
    pub unmatched: u64,
}

impl<A: Stamped, B: Stamped> StampPairer<A, B> {
    pub fn new(slop: Duration, capacity: usize) -> Self {
        Self {
            slop_ns: slop.as_nanos().min(i64::MAX as u128) as i64,
            capacity: capacity.max(1),
            a: VecDeque::new(),
            b: VecDeque::new(),
            unmatched: 0,
        }
    }

    pub fn set_slop(&mut self, slop: Duration) {
        self.slop_ns = slop.as_nanos().min(i64::MAX as u128) as i64;
    }

    pub fn push_a(&mut self, a: A) -> Option<(A, B)> {
        match take_closest(
            &mut self.b,
            a.stamp_nanos(),
            self.slop_ns,
            &mut self.unmatched,
        ) {
            Some(b) => Some((a, b)),
            None => {
                push_bounded(&mut self.a, a, self.capacity, &mut self.unmatched);
                None
            }
        }
    }

    pub fn push_b(&mut self, b: B) -> Option<(A, B)> {
        match take_closest(
            &mut self.a,
            b.stamp_nanos(),
            self.slop_ns,
            &mut self.unmatched,
        ) {
            Some(a) => Some((a, b)),
            None => {
                push_bounded(&mut self.b, b, self.capacity, &mut self.unmatched);
                None
            }
        }
    }
}

fn push_bounded<T>(q: &mut VecDeque<T>, item: T, capacity: usize, unmatched: &mut u64) {
    q.push_back(item);
    while q.len() > capacity {
        q.pop_front();
        *unmatched += 1;
    }
}

/// Removes and returns the message closest to `stamp` within `slop`, dropping older ones.
fn take_closest<T: Stamped>(
    q: &mut VecDeque<T>,
    stamp: i64,
    slop: i64,
    unmatched: &mut u64,
) -> Option<T> {
    let (best, dist) = q
        .iter()
        .enumerate()
        .map(|(i, m)| (i, (m.stamp_nanos() - stamp).saturating_abs()))
        .min_by_key(|&(_, d)| d)?;
    if dist > slop {
        return None;
    }
    for _ in 0..best {
        q.pop_front();
        *unmatched += 1;
    }
    q.pop_front()
}

/// A single-slot mailbox: `put` replaces what is waiting (counting it dropped), `take` waits.
pub struct LatestSlot<T> {
    slot: Mutex<(Option<T>, u64)>,
    ready: Condvar,
}

impl<T> Default for LatestSlot<T> {
    fn default() -> Self {
        Self {
            slot: Mutex::new((None, 0)),
            ready: Condvar::new(),
        }
    }
}

impl<T> LatestSlot<T> {
    pub fn put(&self, item: T) {
        let mut g = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        if g.0.replace(item).is_some() {
            g.1 += 1;
        }
        self.ready.notify_one();
    }

    /// The waiting item, waiting up to `timeout` for one.
    pub fn take(&self, timeout: Duration) -> Option<T> {
        let g = self.slot.lock().unwrap_or_else(|e| e.into_inner());
        let (mut g, _) = self
            .ready
            .wait_timeout_while(g, timeout, |s| s.0.is_none())
            .unwrap_or_else(|e| e.into_inner());
        g.0.take()
    }

    /// Items replaced before inference took them.
    pub fn dropped(&self) -> u64 {
        self.slot.lock().unwrap_or_else(|e| e.into_inner()).1
    }

    /// Wakes a waiting `take` (used at shutdown).
    pub fn wake(&self) {
        self.ready.notify_all();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Debug, PartialEq)]
    struct M(i64);
    impl Stamped for M {
        fn stamp_nanos(&self) -> i64 {
            self.0
        }
    }

    const MS: i64 = 1_000_000;

    #[test]
    fn pairs_within_slop_only() {
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(10), 4);
        assert!(p.push_a(M(100 * MS)).is_none());
        assert!(p.push_b(M(200 * MS)).is_none(), "100 ms apart");
        assert_eq!(p.push_b(M(105 * MS)), Some((M(100 * MS), M(105 * MS))));
        // The 200 ms depth is still waiting for its colour.
        assert_eq!(p.push_a(M(201 * MS)), Some((M(201 * MS), M(200 * MS))));
    }

    #[test]
    fn closest_wins_and_older_are_dropped() {
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(20), 8);
        for t in [0, 10, 20, 30] {
            assert!(p.push_a(M(t * MS)).is_none());
        }
        assert_eq!(p.push_b(M(21 * MS)), Some((M(20 * MS), M(21 * MS))));
        assert_eq!(p.unmatched, 2, "0 and 10 ms are older than the match");
        assert_eq!(p.push_b(M(31 * MS)), Some((M(30 * MS), M(31 * MS))));
    }

    #[test]
    fn queues_are_bounded() {
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(1), 3);
        for t in 0..10 {
            p.push_a(M(t * 100 * MS));
        }
        assert_eq!(p.unmatched, 7);
    }

    #[test]
    fn newest_wins_in_the_slot() {
        let slot = LatestSlot::default();
        slot.put(1);
        slot.put(2);
        slot.put(3);
        assert_eq!(slot.take(Duration::ZERO), Some(3));
        assert_eq!(slot.dropped(), 2);
        assert_eq!(slot.take(Duration::from_millis(5)), None);
    }
}

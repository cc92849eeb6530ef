//! Pairing RGB with depth by stamp, and the one-frame hand-over from the DDS side to inference.
//!
//! Reception never waits on inference: the newest synchronised pair replaces any pair that
//! inference has not yet taken, and each replaced pair is counted as dropped. When the second
//! stream (depth) is missing, the first (RGB) is handed on alone after a time-out.

use std::collections::VecDeque;
use std::sync::{Condvar, Mutex};
use std::time::{Duration, Instant};

/// Something with a capture time, in nanoseconds.
pub trait Stamped {
    fn stamp_nanos(&self) -> i64;
}

/// What the pairer hands on: an A with its B, or an A alone (no B within the time-out).
pub type Paired<A, B> = (A, Option<B>);

/// How long an A waits for its B while B is missing (so that a B arriving just after its A,
/// as when depth resumes, still pairs), unless the time-out itself is shorter.
pub const MISSING_GRACE: Duration = Duration::from_millis(10);

/// A message waiting for its partner, with its arrival time.
struct Waiting<T> {
    msg: T,
    since: Instant,
}

impl<T: Stamped> Stamped for Waiting<T> {
    fn stamp_nanos(&self) -> i64 {
        self.msg.stamp_nanos()
    }
}

/// Matches two streams by stamp: each arrival is paired with the closest waiting message of the
/// other stream within `slop`; messages older than a match are dropped.
///
/// With `alone_after` set, the A stream does not wait for B for ever ([`StampPairer::expire`],
/// called every few milliseconds): once A messages have waited that long with no pair made, the
/// newest of them is handed on alone, and if no B has arrived for as long either, B counts as
/// missing: from then on each A is handed on alone after [`MISSING_GRACE`], until a B arrives.
/// Time here is arrival time, not stamps. While pairs are made nothing changes, and an A only
/// goes alone when it is newer than every A handed on before it.
pub struct StampPairer<A, B> {
    slop_ns: i64,
    capacity: usize,
    a: VecDeque<Waiting<A>>,
    b: VecDeque<B>,
    /// Messages that never found a partner (and were not handed on alone).
    pub unmatched: u64,
    /// The A messages among them: each A is handed on (paired or alone), unmatched or waiting.
    pub unmatched_a: u64,
    alone_after: Option<Duration>,
    /// Since when A messages have waited with no pair made (None: none waiting).
    waiting_since: Option<Instant>,
    /// Arrival of the newest B.
    last_b: Option<Instant>,
    /// No B for `alone_after`: each A goes alone after the grace.
    b_missing: bool,
    /// Stamp of the newest A handed on, so that no older A goes alone after it.
    newest_out: Option<i64>,
}

impl<A: Stamped, B: Stamped> StampPairer<A, B> {
    /// A pairer where A waits for its B for ever (`alone_after` = None) or that long.
    pub fn new(slop: Duration, capacity: usize, alone_after: Option<Duration>) -> Self {
        Self {
            slop_ns: slop.as_nanos().min(i64::MAX as u128) as i64,
            capacity: capacity.max(1),
            a: VecDeque::new(),
            b: VecDeque::new(),
            unmatched: 0,
            unmatched_a: 0,
            alone_after,
            waiting_since: None,
            last_b: None,
            b_missing: false,
            newest_out: None,
        }
    }

    pub fn set_slop(&mut self, slop: Duration) {
        self.slop_ns = slop.as_nanos().min(i64::MAX as u128) as i64;
    }

    pub fn set_alone_after(&mut self, alone_after: Option<Duration>) {
        self.alone_after = alone_after;
        if alone_after.is_none() {
            self.b_missing = false;
        }
    }

    /// Whether B counts as missing (none for `alone_after`): each A then goes alone.
    /// A messages waiting for a partner now.
    pub fn waiting_a(&self) -> usize {
        self.a.len()
    }

    pub fn b_missing(&self) -> bool {
        self.b_missing
    }

    /// An A arrived at `now`: its pair, or nothing (it waits).
    pub fn push_a(&mut self, a: A, now: Instant) -> Option<Paired<A, B>> {
        let (b, older) = take_closest(&mut self.b, a.stamp_nanos(), self.slop_ns);
        self.unmatched += older;
        if let Some(b) = b {
            return Some(self.hand_on(a, Some(b), now));
        }
        let waiting = Waiting { msg: a, since: now };
        let over = push_bounded(&mut self.a, waiting, self.capacity);
        self.unmatched_a_by(over);
        self.waiting_since.get_or_insert(now);
        None
    }

    /// A B arrived at `now`: its pair, or nothing (it waits).
    pub fn push_b(&mut self, b: B, now: Instant) -> Option<Paired<A, B>> {
        self.last_b = Some(now);
        self.b_missing = false;
        let (a, older) = take_closest(&mut self.a, b.stamp_nanos(), self.slop_ns);
        self.unmatched_a_by(older);
        match a {
            Some(a) => Some(self.hand_on(a.msg, Some(b), now)),
            None => {
                self.unmatched += push_bounded(&mut self.b, b, self.capacity);
                None
            }
        }
    }

    /// `n` A messages given up.
    fn unmatched_a_by(&mut self, n: u64) {
        self.unmatched += n;
        self.unmatched_a += n;
    }

    /// The A that goes alone at `now`, if one does (older ones waiting with it are unmatched).
    pub fn expire(&mut self, now: Instant) -> Option<Paired<A, B>> {
        let after = self.alone_after?;
        if self.b_missing {
            // Each A on its own, once it waited the grace.
            let grace = after.min(MISSING_GRACE);
            let mut newest = None;
            while let Some(w) = self
                .a
                .pop_front_if(|w| now.saturating_duration_since(w.since) >= grace)
            {
                if newest.replace(w.msg).is_some() {
                    self.unmatched_a_by(1);
                }
            }
            self.waiting_since = self.a.front().map(|w| w.since);
            return newest.and_then(|a| self.alone_if_newest(a));
        }
        let since = self.waiting_since?;
        if now.saturating_duration_since(since) < after {
            return None;
        }
        self.waiting_since = None;
        self.b_missing = self
            .last_b
            .is_none_or(|t| now.saturating_duration_since(t) >= after);
        let newest = self.a.pop_back()?;
        self.unmatched_a_by(self.a.len() as u64);
        self.a.clear();
        self.alone_if_newest(newest.msg)
    }

    fn hand_on(&mut self, a: A, b: Option<B>, now: Instant) -> Paired<A, B> {
        let stamp = a.stamp_nanos();
        self.newest_out = Some(self.newest_out.map_or(stamp, |s| s.max(stamp)));
        // Those still waiting get a fresh window from this pair on.
        self.waiting_since = (!self.a.is_empty()).then_some(now);
        (a, b)
    }

    /// `a` alone, unless an A at least as new was handed on already (then it is unmatched).
    fn alone_if_newest(&mut self, a: A) -> Option<Paired<A, B>> {
        let stamp = a.stamp_nanos();
        if self.newest_out.is_some_and(|s| stamp <= s) {
            self.unmatched_a_by(1);
            return None;
        }
        self.newest_out = Some(stamp);
        Some((a, None))
    }
}

/// Appends `item`, dropping the oldest beyond `capacity`; how many were dropped.
fn push_bounded<T>(q: &mut VecDeque<T>, item: T, capacity: usize) -> u64 {
    q.push_back(item);
    let mut dropped = 0;
    while q.len() > capacity {
        q.pop_front();
        dropped += 1;
    }
    dropped
}

/// Removes and returns the message closest to `stamp` within `slop`, dropping older ones;
/// with how many were dropped.
fn take_closest<T: Stamped>(q: &mut VecDeque<T>, stamp: i64, slop: i64) -> (Option<T>, u64) {
    let Some((best, dist)) = q
        .iter()
        .enumerate()
        .map(|(i, m)| (i, (m.stamp_nanos() - stamp).saturating_abs()))
        .min_by_key(|&(_, d)| d)
    else {
        return (None, 0);
    };
    if dist > slop {
        return (None, 0);
    }
    q.drain(..best);
    (q.pop_front(), best as u64)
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

    fn at(ms: u64) -> Instant {
        // One fixed origin per test run: arrival times as offsets from it.
        static ORIGIN: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
        *ORIGIN.get_or_init(Instant::now) + Duration::from_millis(ms)
    }

    fn pair(a: i64, b: i64) -> Option<Paired<M, M>> {
        Some((M(a * MS), Some(M(b * MS))))
    }

    fn alone(a: i64) -> Option<Paired<M, M>> {
        Some((M(a * MS), None))
    }

    #[test]
    fn pairs_within_slop_only() {
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(10), 4, None);
        assert!(p.push_a(M(100 * MS), at(0)).is_none());
        assert!(p.push_b(M(200 * MS), at(0)).is_none(), "100 ms apart");
        assert_eq!(p.push_b(M(105 * MS), at(0)), pair(100, 105));
        // The 200 ms depth is still waiting for its colour.
        assert_eq!(p.push_a(M(201 * MS), at(0)), pair(201, 200));
        // Without a time-out, colour waits for ever.
        assert!(p.push_a(M(300 * MS), at(0)).is_none());
        assert!(p.expire(at(60_000)).is_none());
    }

    #[test]
    fn closest_wins_and_older_are_dropped() {
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(20), 8, None);
        for t in [0, 10, 20, 30] {
            assert!(p.push_a(M(t * MS), at(0)).is_none());
        }
        assert_eq!(p.push_b(M(21 * MS), at(0)), pair(20, 21));
        assert_eq!(p.unmatched, 2, "0 and 10 ms are older than the match");
        assert_eq!(p.unmatched_a, 2);
        assert_eq!(p.push_b(M(31 * MS), at(0)), pair(30, 31));
    }

    #[test]
    fn queues_are_bounded() {
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(1), 3, None);
        for t in 0..10 {
            p.push_a(M(t * 100 * MS), at(0));
        }
        assert_eq!((p.unmatched, p.unmatched_a), (7, 7));
        for t in 0..10 {
            p.push_b(M(t * 100 * MS + 50 * MS), at(0));
        }
        assert_eq!(
            (p.unmatched, p.unmatched_a),
            (14, 7),
            "depth given up is not colour"
        );
    }

    #[test]
    fn colour_goes_alone_without_depth_and_pairs_again_when_depth_returns() {
        let timeout = Some(Duration::from_millis(500));
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(10), 3, timeout);
        // No depth at all: colour at 30 Hz waits half a second (more frames than the queue
        // holds), then the newest goes alone, and each later one after the grace.
        let mut out = Vec::new();
        for i in 0..30u64 {
            let t = i * 33;
            out.extend(p.expire(at(t)));
            out.extend(p.push_a(M(t as i64 * MS), at(t)));
        }
        assert_eq!(out.first(), alone(495).as_ref(), "{out:?}");
        assert!(p.b_missing());
        assert_eq!(p.expire(at(957 + 9)), None, "within the grace");
        assert_eq!(p.expire(at(957 + 10)), alone(957));
        out.push((M(957 * MS), None));
        assert_eq!(
            out.len(),
            1 + (29 - 15),
            "every frame after the first time-out"
        );
        assert!(out.iter().all(|(_, b)| b.is_none()));
        assert_eq!(
            p.unmatched, 15,
            "the frames waiting before the first went alone"
        );
        // Depth returns, just after its colour: they pair, and colour waits for depth again.
        assert!(p.push_a(M(1000 * MS), at(1000)).is_none());
        assert_eq!(p.push_b(M(1000 * MS), at(1003)), pair(1000, 1000));
        assert!(!p.b_missing());
        assert!(p.push_a(M(1033 * MS), at(1033)).is_none());
        assert_eq!(p.expire(at(1100)), None, "waits for its depth again");
        assert_eq!(p.push_b(M(1034 * MS), at(1140)), pair(1033, 1034));
        assert!(p.expire(at(5000)).is_none(), "nothing waits");
    }

    #[test]
    fn with_depth_flowing_a_lost_depth_gives_no_late_colour_frame() {
        let timeout = Some(Duration::from_millis(100));
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(10), 8, timeout);
        assert_eq!(p.push_a(M(0), at(0)), None);
        assert_eq!(p.push_b(M(0), at(1)), pair(0, 0));
        // The depth of 33 ms is lost; colour of 66 ms pairs after its depth came first.
        assert_eq!(p.push_a(M(33 * MS), at(33)), None);
        assert_eq!(p.push_b(M(66 * MS), at(66)), None);
        assert_eq!(p.push_a(M(66 * MS), at(67)), pair(66, 66));
        // 33 ms is older than what went on: it never goes alone, however long it waits.
        assert_eq!(p.expire(at(300)), None);
        assert_eq!(p.unmatched, 1);
        assert!(p.b_missing(), "no depth since 66 ms");
        assert_eq!(p.push_b(M(400 * MS), at(400)), None);
        assert!(!p.b_missing());
        assert_eq!(p.push_a(M(400 * MS), at(401)), pair(400, 400));
        // A single frame whose depth is lost goes alone after the time-out.
        assert_eq!(p.push_a(M(500 * MS), at(500)), None);
        assert_eq!(p.expire(at(550)), None, "still within the time-out");
        assert_eq!(p.expire(at(600)), alone(500));
    }

    #[test]
    fn turning_the_time_out_off_makes_colour_wait_again() {
        let mut p = StampPairer::<M, M>::new(
            Duration::from_millis(10),
            4,
            Some(Duration::from_millis(100)),
        );
        assert_eq!(p.push_a(M(0), at(0)), None);
        assert_eq!(p.expire(at(100)), alone(0));
        assert_eq!(p.push_a(M(33 * MS), at(133)), None);
        assert_eq!(p.expire(at(143)), alone(33));
        p.set_alone_after(None);
        assert!(!p.b_missing());
        assert_eq!(p.push_a(M(66 * MS), at(166)), None);
        assert_eq!(p.expire(at(10_000)), None);
        assert_eq!(p.push_b(M(66 * MS), at(10_001)), pair(66, 66));
    }

    #[test]
    fn every_colour_image_is_handed_on_unmatched_or_waiting() {
        // A camera that loses, repeats and reorders messages of both streams at random; the
        // node's diagnostics rely on: pushed A == A handed on + unmatched_a + A waiting.
        let timeout = Some(Duration::from_millis(50));
        let mut p = StampPairer::<M, M>::new(Duration::from_millis(5), 4, timeout);
        let (mut seed, mut pushed, mut out) = (12345u64, 0u64, 0u64);
        let mut rand = |n: u64| {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 33) % n
        };
        for step in 0..5000u64 {
            let now = at(step);
            let stamp = (step as i64 - rand(40) as i64) * MS;
            let handed = match rand(5) {
                0 | 1 => {
                    pushed += 1;
                    p.push_a(M(stamp), now)
                }
                2 | 3 => p.push_b(M(stamp), now),
                _ => p.expire(now),
            };
            out += u64::from(handed.is_some());
            assert_eq!(
                pushed,
                out + p.unmatched_a + p.a.len() as u64,
                "step {step}"
            );
        }
        out += u64::from(p.expire(at(10_000)).is_some());
        assert!(p.a.is_empty(), "nothing waits once the time-out passed");
        assert_eq!(pushed, out + p.unmatched_a);
        assert!(
            p.unmatched_a > 0 && p.unmatched > p.unmatched_a,
            "both streams given up"
        );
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

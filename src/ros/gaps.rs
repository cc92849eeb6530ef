//! Camera images a publisher wrote that the node never took: gaps in each publisher's sequence
//! numbers (lost on the network, or overwritten in the reader's history while the host was busy).

use std::collections::HashMap;
use std::hash::Hash;

/// Publishers of one topic remembered at once; the one heard from longest ago is forgotten.
const MAX_PUBLISHERS: usize = 32;

/// What one sample says about the samples before it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Gap {
    /// The publisher's next sample, or its first one (what it wrote before the node matched it
    /// is not counted).
    None,
    /// This many samples of the publisher were skipped since the one taken before.
    Skipped(u64),
    /// A sample older than one taken before: it was counted as skipped and came late.
    Late,
}

/// The last sequence number taken from each publisher of a topic.
#[derive(Debug)]
pub struct SequenceGaps<K> {
    /// Per publisher: its last sequence number and when it was heard (`heard` then).
    last: HashMap<K, (i64, u64)>,
    heard: u64,
}

impl<K: Eq + Hash + Clone> Default for SequenceGaps<K> {
    fn default() -> Self {
        Self {
            last: HashMap::new(),
            heard: 0,
        }
    }
}

impl<K: Eq + Hash + Clone> SequenceGaps<K> {
    /// Notes sample `seq` of `publisher`.
    pub fn observe(&mut self, publisher: K, seq: i64) -> Gap {
        self.heard += 1;
        let heard = self.heard;
        let gap = match self.last.get(&publisher) {
            None => Gap::None,
            Some(&(before, _)) if seq == before => return Gap::None,
            Some(&(before, _)) if seq < before => return Gap::Late,
            Some(&(before, _)) => match seq.abs_diff(before) - 1 {
                0 => Gap::None,
                n => Gap::Skipped(n),
            },
        };
        self.last.insert(publisher, (seq, heard));
        if self.last.len() > MAX_PUBLISHERS {
            let oldest = self
                .last
                .iter()
                .min_by_key(|(_, &(_, at))| at)
                .map(|(k, _)| k.clone());
            if let Some(k) = oldest {
                self.last.remove(&k);
            }
        }
        gap
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn consecutive_samples_leave_no_gap_and_a_skip_is_counted() {
        let mut g = SequenceGaps::default();
        assert_eq!(
            g.observe("cam", 7),
            Gap::None,
            "the first sample sets the start"
        );
        assert_eq!(g.observe("cam", 8), Gap::None);
        assert_eq!(g.observe("cam", 11), Gap::Skipped(2));
        assert_eq!(g.observe("cam", 12), Gap::None);
    }

    #[test]
    fn publishers_are_counted_apart_and_a_late_sample_is_told() {
        let mut g = SequenceGaps::default();
        g.observe("a", 1);
        g.observe("b", 100);
        assert_eq!(g.observe("a", 2), Gap::None);
        assert_eq!(g.observe("b", 103), Gap::Skipped(2));
        assert_eq!(g.observe("b", 102), Gap::Late);
        assert_eq!(g.observe("b", 103), Gap::None, "a repeat is no gap");
        assert_eq!(
            g.observe("b", 104),
            Gap::None,
            "the late one did not move the start"
        );
    }

    #[test]
    fn the_publisher_heard_from_longest_ago_is_forgotten() {
        let mut g = SequenceGaps::default();
        for p in 0..=MAX_PUBLISHERS as i64 {
            g.observe(p, 1);
        }
        assert_eq!(g.last.len(), MAX_PUBLISHERS);
        assert_eq!(g.observe(0, 5), Gap::None, "publisher 0 starts again");
        assert_eq!(g.observe(MAX_PUBLISHERS as i64, 5), Gap::Skipped(3));
    }
}

//! Fixed-capacity, time-ordered event history with a state snapshot after every event, so that a
//! late measurement can be inserted in the past and the events after it re-applied.
//!
//! The buffer is allocated once; inserting never grows it (the oldest events are folded into the
//! base snapshot first).

use std::collections::VecDeque;
use std::time::Duration;

#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Entry<E, S> {
    pub t: Duration,
    pub event: E,
    /// State after applying `event`.
    pub after: S,
}

#[derive(Debug, Clone)]
pub(crate) struct History<E, S> {
    entries: VecDeque<Entry<E, S>>,
    capacity: usize,
    /// State before the oldest stored event, valid at `base_t`.
    base: S,
    base_t: Duration,
}

impl<E: Copy, S: Copy> History<E, S> {
    pub fn new(capacity: usize, base: S, base_t: Duration) -> Self {
        Self {
            entries: VecDeque::with_capacity(capacity),
            capacity,
            base,
            base_t,
        }
    }

    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Time of the oldest state that can still be restored.
    pub fn base_time(&self) -> Duration {
        self.base_t
    }

    /// Folds the oldest `n` events into the base: one snapshot copy however many are dropped
    /// (a snapshot is the size of the filter state, ~1 KB with disturbances).
    fn fold(&mut self, n: usize) {
        let n = n.min(self.entries.len());
        if n == 0 {
            return;
        }
        let last = &self.entries[n - 1];
        self.base = last.after;
        self.base_t = last.t;
        self.entries.drain(..n);
    }

    /// Folds the oldest events into the base until `n` more fit. When it has to fold, it folds
    /// at least 1/32 of the capacity, so a full buffer copies the base snapshot once per batch
    /// rather than on every event (the depth then varies between 31/32 and all of the capacity).
    pub fn make_room(&mut self, n: usize) {
        let over = (self.entries.len() + n).saturating_sub(self.capacity);
        if over > 0 {
            self.fold(over.max(self.capacity / 32));
        }
    }

    /// Folds every event older than `cutoff` into the base.
    pub fn forget_before(&mut self, cutoff: Duration) {
        self.fold(self.entries.partition_point(|e| e.t < cutoff));
    }

    /// Time of the oldest stored event (the base time when empty).
    pub fn oldest_time(&self) -> Duration {
        self.entries.front().map_or(self.base_t, |e| e.t)
    }

    /// The last stored entry.
    pub fn last(&self) -> Option<&Entry<E, S>> {
        self.entries.back()
    }

    /// Appends; returns false (and stores nothing) if the buffer is full.
    pub fn push(&mut self, e: Entry<E, S>) -> bool {
        if self.entries.len() >= self.capacity {
            return false;
        }
        self.entries.push_back(e);
        true
    }

    /// Inserts before index `i` (clamped to the end); returns false if the buffer is full.
    pub fn insert(&mut self, i: usize, e: Entry<E, S>) -> bool {
        if self.entries.len() >= self.capacity {
            return false;
        }
        self.entries.insert(i.min(self.entries.len()), e);
        true
    }

    /// Index of the first event later than `t` (events at `t` stay before it).
    pub fn index_after(&self, t: Duration) -> usize {
        self.entries.partition_point(|e| e.t <= t)
    }

    /// The first entry at or after index `i` whose event satisfies `pred`.
    pub fn find_from(&self, i: usize, pred: impl Fn(&E) -> bool) -> Option<&Entry<E, S>> {
        self.entries.iter().skip(i).find(|e| pred(&e.event))
    }

    /// State before the event at index `i`.
    pub fn state_before(&self, i: usize) -> S {
        match i.checked_sub(1).and_then(|j| self.entries.get(j)) {
            Some(e) => e.after,
            None if i == 0 => self.base,
            None => self.entries.back().map_or(self.base, |e| e.after),
        }
    }

    /// Re-applies every event from index `i` on, starting from the state before it, refreshing
    /// the snapshots; `apply(index, time, event, state)`. Returns the final state.
    pub fn replay_from(
        &mut self,
        i: usize,
        mut apply: impl FnMut(usize, Duration, &E, &mut S),
    ) -> S {
        let mut state = self.state_before(i);
        for (k, e) in self.entries.iter_mut().enumerate().skip(i) {
            apply(k, e.t, &e.event, &mut state);
            e.after = state;
        }
        state
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(t: u64) -> Duration {
        Duration::from_secs(t)
    }

    /// Events add their value; the state is the running sum.
    fn entry(t: u64, v: i64, after: i64) -> Entry<i64, i64> {
        Entry {
            t: s(t),
            event: v,
            after,
        }
    }

    #[test]
    fn capacity_is_fixed_and_old_events_fold_into_the_base() {
        let mut h = History::new(4, 0i64, s(0));
        let mut sum = 0;
        for t in 1..=10u64 {
            sum += t as i64;
            h.make_room(1);
            assert!(h.push(entry(t, t as i64, sum)));
            assert!(h.len() <= 4);
        }
        assert_eq!(h.capacity(), 4);
        assert_eq!(h.base_time(), s(6));
        assert_eq!(h.state_before(0), 21);
        assert!(
            !h.push(entry(11, 0, 0)),
            "full buffer refuses instead of growing"
        );
        h.forget_before(s(9));
        assert_eq!((h.len(), h.base_time(), h.state_before(0)), (2, s(8), 36));
    }

    #[test]
    fn insert_in_the_past_and_replay() {
        let mut h = History::new(8, 0i64, s(0));
        for (t, v) in [(1, 1), (2, 2), (4, 4)] {
            let prev = h.state_before(h.len());
            h.push(entry(t, v, prev + v));
        }
        let i = h.index_after(s(2));
        assert_eq!(i, 2);
        assert!(h.insert(i, entry(2, 100, 0)));
        let mut seen = Vec::new();
        let end = h.replay_from(i, |k, t, e, st| {
            seen.push((k, t.as_secs()));
            *st += e;
        });
        assert_eq!(end, 107);
        assert_eq!(seen, vec![(2, 2), (3, 4)]);
        assert_eq!(h.state_before(3), 103);
        assert_eq!(h.find_from(0, |e| *e > 3).map(|e| e.t), Some(s(2)));
        assert_eq!(h.index_after(s(0)), 0);
        assert_eq!(h.index_after(s(9)), 4);
    }
}

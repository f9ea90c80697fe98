//! The sliding window of observations, a fixed-capacity ring allocated once.
//!
//! Owns the samples the batch fit sees: capture time (ns), the six pose values and their
//! validity bits, in time order. Capacity is fixed at construction; pushing into a full
//! window overwrites the oldest sample and counts it. No allocation after `new`.

/// Fixed-capacity, time-ordered sample ring.
#[derive(Debug, Clone)]
pub(super) struct SampleWindow {
    t_ns: Vec<u64>,
    y: Vec<[f64; 6]>,
    valid: Vec<u8>,
    head: usize,
    len: usize,
    overwritten: u64,
}

impl SampleWindow {
    pub(super) fn new(capacity: usize) -> Self {
        SampleWindow {
            t_ns: vec![0; capacity],
            y: vec![[0.0; 6]; capacity],
            valid: vec![0; capacity],
            head: 0,
            len: 0,
            overwritten: 0,
        }
    }

    pub(super) fn capacity(&self) -> usize {
        self.t_ns.len()
    }

    pub(super) fn len(&self) -> usize {
        self.len
    }

    /// Samples lost because the window was full (rate above `max_rate_hz`).
    pub(super) fn overwritten(&self) -> u64 {
        self.overwritten
    }

    fn slot(&self, i: usize) -> usize {
        (self.head + i) % self.capacity()
    }

    /// Time of the newest sample.
    pub(super) fn newest_t(&self) -> Option<u64> {
        (self.len > 0).then(|| self.t_ns[self.slot(self.len - 1)])
    }

    /// Time of the oldest sample.
    pub(super) fn oldest_t(&self) -> Option<u64> {
        (self.len > 0).then(|| self.t_ns[self.head])
    }

    /// Append a sample (the caller guarantees increasing time).
    pub(super) fn push(&mut self, t_ns: u64, y: [f64; 6], valid: u8) {
        let cap = self.capacity();
        if self.len == cap {
            self.head = (self.head + 1) % cap;
            self.len -= 1;
            self.overwritten += 1;
        }
        let s = self.slot(self.len);
        self.t_ns[s] = t_ns;
        self.y[s] = y;
        self.valid[s] = valid;
        self.len += 1;
    }

    /// Drop samples older than `t_min_ns`.
    pub(super) fn evict_before(&mut self, t_min_ns: u64) {
        while self.len > 0 && self.t_ns[self.head] < t_min_ns {
            self.head = (self.head + 1) % self.capacity();
            self.len -= 1;
        }
    }

    /// Index of the first sample at or after `t_ns` (`len()` when none is).
    pub(super) fn first_at_or_after(&self, t_ns: u64) -> usize {
        let (mut lo, mut hi) = (0, self.len);
        while lo < hi {
            let mid = (lo + hi) / 2;
            if self.t_ns[self.slot(mid)] < t_ns {
                lo = mid + 1;
            } else {
                hi = mid;
            }
        }
        lo
    }

    /// Sample `i` in time order (0 = oldest).
    pub(super) fn get(&self, i: usize) -> (u64, &[f64; 6], u8) {
        let s = self.slot(i);
        (self.t_ns[s], &self.y[s], self.valid[s])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keeps_order_overwrites_and_evicts() {
        let mut w = SampleWindow::new(3);
        for k in 0..5u64 {
            w.push(k * 10, [k as f64; 6], 1);
        }
        assert_eq!((w.len(), w.overwritten()), (3, 2));
        assert_eq!((w.oldest_t(), w.newest_t()), (Some(20), Some(40)));
        assert_eq!(w.get(1).0, 30);
        assert_eq!(
            [0, 20, 25, 30, 40, 41].map(|t| w.first_at_or_after(t)),
            [0, 0, 1, 1, 2, 3]
        );
        w.evict_before(35);
        assert_eq!((w.len(), w.oldest_t()), (1, Some(40)));
        w.evict_before(100);
        assert_eq!((w.len(), w.newest_t()), (0, None));
    }
}

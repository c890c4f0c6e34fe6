//! First batches of recent frames (by content), carried from one job to the next: a sweep's
//! later waves start where the earlier ones did. Bounded: the oldest frame goes first.

use crate::shared::Carried;
use std::collections::{HashMap, VecDeque};

pub struct CarriedCache {
    cap: usize,
    batches: HashMap<u64, Vec<Carried>>,
    /// Frames in the order they were first kept.
    order: VecDeque<u64>,
}

impl CarriedCache {
    pub fn new(cap: usize) -> Self {
        CarriedCache { cap, batches: HashMap::new(), order: VecDeque::new() }
    }

    pub fn get(&self, content: u64) -> Option<&[Carried]> {
        self.batches.get(&content).map(Vec::as_slice)
    }

    /// Keeps a frame's first batches (replacing what was kept for it), dropping the oldest
    /// frames past the bound.
    pub fn keep(&mut self, content: u64, first: Vec<Carried>) {
        if self.batches.insert(content, first).is_none() {
            self.order.push_back(content);
        }
        while self.order.len() > self.cap {
            let old = self.order.pop_front().expect("longer than the bound");
            self.batches.remove(&old);
        }
    }

    #[cfg(test)]
    pub fn len(&self) -> usize {
        self.batches.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(k: u64) -> Vec<Carried> {
        vec![(k, vec![], vec![k as f32], k)]
    }

    #[test]
    fn the_oldest_frame_goes_first_and_a_frame_kept_again_keeps_its_place() {
        let mut c = CarriedCache::new(2);
        c.keep(1, batch(1));
        c.keep(2, batch(2));
        c.keep(1, batch(10));
        assert_eq!(c.get(1).unwrap()[0].2, vec![10.0], "replaced");
        c.keep(3, batch(3));
        assert!(c.get(1).is_none(), "frame 1 was kept first, so it goes first");
        assert_eq!((c.get(2).is_some(), c.get(3).is_some(), c.len()), (true, true, 2));
    }
}

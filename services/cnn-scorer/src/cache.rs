//! The prepared frames a scorer holds, least recently used dropped first. A dropped frame is
//! not lost: a batch for it is answered UNKNOWN_FRAME and the orchestrator sends it again.

use grasp_core::RgbImage;
use std::collections::VecDeque;
use std::sync::Arc;

pub struct FrameCache {
    cap: usize,
    /// (run, frame) -> image, most recently used last. Shared with the worker passes that
    /// cut from it, so dropping a frame here never pulls it from under a pass.
    frames: VecDeque<((u64, u64), Arc<RgbImage>)>,
}

impl FrameCache {
    pub fn new(cap: usize) -> Self {
        FrameCache { cap: cap.max(1), frames: VecDeque::new() }
    }

    pub fn insert(&mut self, key: (u64, u64), img: RgbImage) {
        self.remove(key);
        if self.frames.len() >= self.cap {
            self.frames.pop_front();
        }
        self.frames.push_back((key, Arc::new(img)));
    }

    pub fn remove(&mut self, key: (u64, u64)) {
        self.frames.retain(|(k, _)| *k != key);
    }

    pub fn contains(&self, key: (u64, u64)) -> bool {
        self.frames.iter().any(|(k, _)| *k == key)
    }

    pub fn get(&self, key: (u64, u64)) -> Option<&Arc<RgbImage>> {
        self.frames.iter().find(|(k, _)| *k == key).map(|(_, i)| i)
    }

    /// Marks `key` as just used.
    pub fn touch(&mut self, key: (u64, u64)) {
        if let Some(i) = self.frames.iter().position(|(k, _)| *k == key) {
            let e = self.frames.remove(i).expect("index from position");
            self.frames.push_back(e);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn least_recently_used_frames_go_first() {
        let mut c = FrameCache::new(2);
        c.insert((0, 1), RgbImage::new(1, 1));
        c.insert((0, 2), RgbImage::new(1, 1));
        c.touch((0, 1));
        c.insert((0, 3), RgbImage::new(1, 1));
        assert!(c.contains((0, 1)) && c.contains((0, 3)) && !c.contains((0, 2)));
        c.remove((0, 1));
        assert!(c.get((0, 1)).is_none());
    }
}

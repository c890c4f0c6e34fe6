//! Newest-wins per camera, cameras served in turn. A camera's waiting frame is replaced by a
//! newer one (counted as dropped), so a busy detector never queues a camera's backlog; the
//! next frame served is from the camera after the one served last, so a fast camera cannot
//! starve a slow one.

use std::collections::BTreeMap;

pub struct Slots<F> {
    waiting: BTreeMap<String, F>,
    dropped: BTreeMap<String, u64>,
    last: Option<String>,
}

impl<F> Default for Slots<F> {
    fn default() -> Self {
        Slots { waiting: BTreeMap::new(), dropped: BTreeMap::new(), last: None }
    }
}

impl<F> Slots<F> {
    /// A camera's newest frame: it replaces the one waiting, if any.
    pub fn put(&mut self, camera: &str, frame: F) {
        if self.waiting.insert(camera.to_string(), frame).is_some() {
            *self.dropped.entry(camera.to_string()).or_default() += 1;
        }
    }

    /// The next frame to serve: the first camera after the last one served that has one.
    pub fn take_next(&mut self) -> Option<(String, F)> {
        let after =
            self.last.as_deref().and_then(|l| self.waiting.range::<str, _>((std::ops::Bound::Excluded(l), std::ops::Bound::Unbounded)).next());
        let camera = after.or_else(|| self.waiting.iter().next()).map(|(c, _)| c.clone())?;
        let frame = self.waiting.remove(&camera).expect("found above");
        self.last = Some(camera.clone());
        Some((camera, frame))
    }

    /// Returns a frame taken but not served yet (it waits for its depth): it waits again,
    /// unless a newer frame of its camera arrived meanwhile, which replaces it.
    pub fn put_back(&mut self, camera: &str, frame: F) {
        if self.waiting.contains_key(camera) {
            *self.dropped.entry(camera.to_string()).or_default() += 1;
        } else {
            self.waiting.insert(camera.to_string(), frame);
        }
    }

    pub fn len(&self) -> usize {
        self.waiting.len()
    }

    pub fn is_empty(&self) -> bool {
        self.waiting.is_empty()
    }

    /// Frames of `camera` replaced before they were served.
    pub fn dropped(&self, camera: &str) -> u64 {
        self.dropped.get(camera).copied().unwrap_or(0)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_newest_frame_wins_and_the_replaced_ones_are_counted() {
        let mut s = Slots::default();
        for n in 0..5 {
            s.put("1", n);
        }
        assert_eq!(s.take_next(), Some(("1".to_string(), 4)));
        assert_eq!((s.dropped("1"), s.take_next()), (4, None));
    }

    #[test]
    fn cameras_are_served_in_turn_however_fast_one_publishes() {
        let mut s = Slots::default();
        let mut served = Vec::new();
        for round in 0..6 {
            // Camera "a" puts a frame every round, "b" every third.
            s.put("a", round);
            if round % 3 == 0 {
                s.put("b", round);
            }
            served.push(s.take_next().unwrap().0);
        }
        // b is served in the round after it puts a frame, even though a always has one waiting.
        assert_eq!(served, ["a", "b", "a", "b", "a", "a"]);
        assert_eq!(s.dropped("a"), 2, "a's frames that waited were replaced");
    }
}

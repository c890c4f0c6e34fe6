//! What the runs of one job share per frame: the prepared frame (sent to each scorer once, for
//! every run) and, when the job shares scores, every batch scored so far. Trials of a sweep
//! with the same seed and swarm size draw the same initial swarm, so their first batches are
//! identical: one is scored, the others wait for its scores. A patch's score depends only on
//! the frame, the particle and the model, so a run gets exactly what a scorer would give it.

use grasp_core::Grasp;
use std::collections::HashMap;

/// A prepared frame's identity for the model that scores it: its bytes and the model's
/// fingerprint, hashed.
pub fn content_key(frame: &[u8], model: &str) -> u64 {
    grasp_core::rng::fnv1a64(frame) ^ grasp_core::rng::fnv1a64(model.as_bytes()).rotate_left(1)
}

/// A batch's identity: its particles, bit for bit.
pub fn batch_key(particles: &[Grasp]) -> u64 {
    let mut bytes = Vec::with_capacity(particles.len() * 40);
    for g in particles {
        for v in [g.x, g.y, g.theta, g.h, g.w] {
            bytes.extend_from_slice(&v.to_bits().to_le_bytes());
        }
    }
    grasp_core::rng::fnv1a64(&bytes)
}

enum Memo {
    /// Out for scoring by `owner`'s batch; these runs wait for its scores.
    Scoring { owner: u64, waiting: Vec<u64> },
    /// `keep`: a swarm's first batch, carried over to later jobs on the same frame.
    Scored { particles: Vec<Grasp>, scores: Vec<f32>, busy_ns: u64, keep: bool },
}

/// A scored first batch carried from one job to the next (a sweep's next wave of trials on
/// the same frame): key, particles, scores, scorer ns.
pub type Carried = (u64, Vec<Grasp>, Vec<f32>, u64);

/// What a run should do with its pending batch.
pub enum Lookup {
    /// Scored before: these scores, and the scorer time they cost.
    Scored(Vec<f32>, u64),
    /// Being scored for another run: wait (the run is handed the scores when they come).
    Wait,
    /// Score it (this run now owns the batch).
    Score,
}

pub struct SharedFrame {
    pub width: u32,
    pub height: u32,
    pub frame: Vec<u8>,
    /// The prepared frame's bytes and the model, hashed ([`content_key`]): what scores carried
    /// from another job may be reused for. Only for jobs that share scores.
    pub content: Option<u64>,
    /// Runs still searching this frame; at 0 the frame is forgotten.
    pub searching: usize,
    memo: HashMap<u64, Memo>,
}

impl SharedFrame {
    pub fn new(width: u32, height: u32, frame: Vec<u8>, runs: usize, content: Option<u64>) -> Self {
        SharedFrame { width, height, frame, content, searching: runs, memo: HashMap::new() }
    }

    /// First batches scored for this frame by an earlier job.
    pub fn remember(&mut self, carried: &[Carried]) {
        for (key, particles, scores, busy_ns) in carried {
            self.memo.entry(*key).or_insert_with(|| Memo::Scored {
                particles: particles.clone(),
                scores: scores.clone(),
                busy_ns: *busy_ns,
                keep: true,
            });
        }
    }

    /// The first batches scored for this frame, to carry to a later job.
    pub fn first_batches(&self) -> Vec<Carried> {
        self.memo
            .iter()
            .filter_map(|(k, m)| match m {
                Memo::Scored { particles, scores, busy_ns, keep: true } => Some((*k, particles.clone(), scores.clone(), *busy_ns)),
                _ => None,
            })
            .collect()
    }

    pub fn lookup(&mut self, key: u64, particles: &[Grasp], run: u64) -> Lookup {
        match self.memo.get_mut(&key) {
            Some(Memo::Scored { particles: p, scores, busy_ns, .. }) if p == particles => Lookup::Scored(scores.clone(), *busy_ns),
            // A hash collision with another batch: score this one (and keep the first).
            Some(Memo::Scored { .. }) => Lookup::Score,
            Some(Memo::Scoring { owner, waiting }) if *owner != run => {
                waiting.push(run);
                Lookup::Wait
            }
            Some(Memo::Scoring { .. }) => Lookup::Score,
            None => {
                self.memo.insert(key, Memo::Scoring { owner: run, waiting: Vec::new() });
                Lookup::Score
            }
        }
    }

    /// The owner's batch came back scored: remembered, and the runs that waited for it.
    /// `first`: it was its swarm's first batch.
    pub fn scored(&mut self, key: u64, particles: &[Grasp], scores: &[f32], busy_ns: u64, first: bool) -> Vec<u64> {
        let waiting = match self.memo.remove(&key) {
            Some(Memo::Scoring { waiting, .. }) => waiting,
            _ => Vec::new(),
        };
        self.memo.insert(key, Memo::Scored { particles: particles.to_vec(), scores: scores.to_vec(), busy_ns, keep: first });
        waiting
    }

    /// The owner's batch was lost (scorer died, refused it): the waiting runs must try again
    /// themselves.
    pub fn abandon(&mut self, key: u64) -> Vec<u64> {
        match self.memo.remove(&key) {
            Some(Memo::Scoring { waiting, .. }) => waiting,
            Some(m) => {
                self.memo.insert(key, m);
                Vec::new()
            }
            None => Vec::new(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(x: f64) -> Vec<Grasp> {
        vec![Grasp { x, y: 2.0, theta: 0.1, h: 10.0, w: 20.0 }]
    }

    #[test]
    fn one_run_scores_the_others_wait_then_reuse() {
        let mut f = SharedFrame::new(1, 1, vec![0; 3], 3, Some(content_key(&[0; 3], "m")));
        let b = batch(1.0);
        let k = batch_key(&b);
        assert!(matches!(f.lookup(k, &b, 10), Lookup::Score));
        assert!(matches!(f.lookup(k, &b, 11), Lookup::Wait));
        assert_eq!(f.scored(k, &b, &[0.5], 7, true), vec![11]);
        assert!(matches!(f.lookup(k, &b, 12), Lookup::Scored(s, 7) if s == vec![0.5]));
        assert_ne!(batch_key(&batch(1.0)), batch_key(&batch(1.0000001)));
        // A later job on the same frame starts with the first batch already scored.
        let mut later = SharedFrame::new(1, 1, vec![0; 3], 1, Some(content_key(&[0; 3], "m")));
        assert_eq!(later.content, f.content);
        later.remember(&f.first_batches());
        assert!(matches!(later.lookup(k, &b, 20), Lookup::Scored(s, 7) if s == vec![0.5]));
        assert_ne!(content_key(&[0; 3], "other model"), content_key(&[0; 3], "m"));
    }

    #[test]
    fn a_lost_batch_releases_its_waiters() {
        let mut f = SharedFrame::new(1, 1, vec![0; 3], 2, None);
        let b = batch(3.0);
        let k = batch_key(&b);
        assert!(matches!(f.lookup(k, &b, 1), Lookup::Score));
        assert!(matches!(f.lookup(k, &b, 2), Lookup::Wait));
        assert_eq!(f.abandon(k), vec![2]);
        // The waiter now scores it itself.
        assert!(matches!(f.lookup(k, &b, 2), Lookup::Score));
    }
}

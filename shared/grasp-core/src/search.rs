//! Many swarms searched at once. A swarm's batch (48 particles) is too small to keep a CPU's
//! convolution kernels busy; each round here hands every in-flight swarm's pending batch to
//! one [`MergedScorer`] call, so the CNN sees K x 48 patches per forward pass. The swarms are
//! the same [`Swarm`] state machines the orchestrator drives, and a patch's score does not
//! depend on what shares its pass, so the results equal searching the frames one by one.

use crate::geometry::{Grasp, Rectangle};
use crate::image::RgbImage;
use crate::pso::{ScoreError, Swarm, SwarmResult};
use std::time::{Duration, Instant};

/// One swarm's pending batch in a merged call: the prepared frame it is cut from, the labels
/// in frame coordinates (only the oracle reads them) and the particles.
#[derive(Debug, Clone, Copy)]
pub struct FrameBatch<'a> {
    pub image: &'a RgbImage,
    pub labels: &'a [Rectangle],
    pub grasps: &'a [Grasp],
}

/// Scores the batches of several frames in one call; the scores of all batches come back
/// concatenated in the order of `batches`.
pub trait MergedScorer {
    fn score_merged(&mut self, batches: &[FrameBatch<'_>]) -> Result<Vec<f32>, ScoreError>;

    /// `grasps` on `image` moved `steps` times by a learned correction (see [`crate::refine`]),
    /// or `None` when the scorer has no refinement (the default).
    fn refine(&mut self, _image: &RgbImage, _grasps: &[Grasp], _steps: usize) -> Option<Vec<Grasp>> {
        None
    }

    /// Time spent so far cutting patches and in the forward pass, when the scorer keeps it.
    fn stage_times(&self) -> StageTimes {
        StageTimes::default()
    }
}

/// Where a detector's time goes, summed over the images it worked on.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct StageTimes {
    pub decode_s: f64,
    pub preprocess_s: f64,
    pub cut_s: f64,
    pub forward_s: f64,
    /// Swarm updates, batch bookkeeping and the final top-k selection.
    pub pso_s: f64,
}

impl StageTimes {
    pub fn total_s(&self) -> f64 {
        self.decode_s + self.preprocess_s + self.cut_s + self.forward_s + self.pso_s
    }

    pub fn add(&mut self, o: &StageTimes) {
        self.decode_s += o.decode_s;
        self.preprocess_s += o.preprocess_s;
        self.cut_s += o.cut_s;
        self.forward_s += o.forward_s;
        self.pso_s += o.pso_s;
    }
}

/// A swarm in flight with the caller's job and the frame it searches.
struct Slot<J> {
    job: J,
    image: RgbImage,
    labels: Vec<Rectangle>,
    swarm: Swarm,
    started: Instant,
}

/// A finished search.
pub struct Finished<J> {
    pub job: J,
    pub result: SwarmResult,
    /// The prepared frame it searched (for a refinement step after the search).
    pub image: RgbImage,
    /// From [`InFlight::push`] to the last batch's scores: the image's latency in the batch.
    pub latency: Duration,
}

/// The swarms being searched together.
pub struct InFlight<J> {
    slots: Vec<Slot<J>>,
    pso: Duration,
}

impl<J> Default for InFlight<J> {
    fn default() -> Self {
        Self { slots: Vec::new(), pso: Duration::ZERO }
    }
}

impl<J> InFlight<J> {
    pub fn new() -> Self {
        Self::default()
    }

    pub fn len(&self) -> usize {
        self.slots.len()
    }

    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    /// Time spent in swarm updates so far.
    pub fn pso_time(&self) -> Duration {
        self.pso
    }

    /// Adds a swarm (its first batch already drawn) over `image`.
    pub fn push(&mut self, job: J, image: RgbImage, labels: Vec<Rectangle>, swarm: Swarm) {
        self.slots.push(Slot { job, image, labels, swarm, started: Instant::now() });
    }

    /// One round: every pending batch through one scorer call, then every swarm advanced.
    /// Returns the searches that finished. On a scoring error every search in flight is
    /// handed back with it (their batches shared the failed call).
    pub fn step(&mut self, scorer: &mut dyn MergedScorer) -> Result<Vec<Finished<J>>, (ScoreError, Vec<J>)> {
        if self.slots.is_empty() {
            return Ok(Vec::new());
        }
        let scores = {
            let batches: Vec<FrameBatch<'_>> = self
                .slots
                .iter()
                .map(|s| FrameBatch { image: &s.image, labels: &s.labels, grasps: s.swarm.pending().expect("done swarms leave the set") })
                .collect();
            scorer.score_merged(&batches)
        };
        let scores = match scores {
            Ok(s) => s,
            Err(e) => return Err((e, self.slots.drain(..).map(|s| s.job).collect())),
        };
        let t0 = Instant::now();
        let mut at = 0;
        let mut finished = Vec::new();
        let mut kept = Vec::with_capacity(self.slots.len());
        let mut failure = None;
        for mut s in self.slots.drain(..) {
            let n = s.swarm.pending().map_or(0, <[Grasp]>::len);
            let Some(part) = scores.get(at..at + n) else {
                failure = Some(ScoreError(format!("the scorer returned {} scores for {} or more particles", scores.len(), at + n)));
                kept.push(s);
                continue;
            };
            at += n;
            if let Err(e) = s.swarm.submit(part) {
                failure = Some(ScoreError(e));
                kept.push(s);
                continue;
            }
            if s.swarm.is_done() {
                finished.push(Finished { latency: s.started.elapsed(), result: s.swarm.result(), job: s.job, image: s.image });
            } else {
                kept.push(s);
            }
        }
        self.pso += t0.elapsed();
        if let Some(e) = failure {
            let mut jobs: Vec<J> = kept.into_iter().map(|s| s.job).collect();
            jobs.extend(finished.into_iter().map(|f| f.job));
            return Err((e, jobs));
        }
        self.slots = kept;
        Ok(finished)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point;
    use crate::pso::{self, BatchScorer, PsoConfig, SwarmPrior};

    /// A merged scorer from a per-batch function.
    struct PerBatch<F: FnMut(&FrameBatch<'_>) -> Vec<f32>>(F);

    impl<F: FnMut(&FrameBatch<'_>) -> Vec<f32>> MergedScorer for PerBatch<F> {
        fn score_merged(&mut self, batches: &[FrameBatch<'_>]) -> Result<Vec<f32>, ScoreError> {
            Ok(batches.iter().flat_map(|b| (self.0)(b)).collect())
        }
    }

    fn peak(x: f64, y: f64) -> impl Fn(&Grasp) -> f32 {
        move |g: &Grasp| (-((g.x - x).powi(2) + (g.y - y).powi(2)) / 900.0).exp() as f32
    }

    struct One<F: Fn(&Grasp) -> f32>(F);
    impl<F: Fn(&Grasp) -> f32> BatchScorer for One<F> {
        fn score(&mut self, g: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
            Ok(g.iter().map(&self.0).collect())
        }
    }

    #[test]
    fn swarms_searched_together_equal_swarms_searched_alone() {
        let prior = SwarmPrior { center: Point::new(112.0, 112.0), radius: 40.0, size: 30.0, frame_width: 224.0, frame_height: 224.0 };
        let cfg = PsoConfig { swarm_size: 16, max_iter: 6, max_init: 3, init_threshold: 0.9, ..PsoConfig::default() };
        // Frame i's "image" is tagged by its width so the merged scorer knows whose batch it scores.
        let peaks = [(100.0, 90.0), (130.0, 120.0), (80.0, 150.0), (112.0, 112.0), (60.0, 60.0)];
        let mut set = InFlight::new();
        for i in 0..peaks.len() {
            set.push(i, RgbImage::new(i + 1, 1), Vec::new(), pso::Swarm::new(cfg.clone(), prior, 7 + i as u64));
        }
        let mut merged = PerBatch(|b: &FrameBatch<'_>| {
            let (x, y) = peaks[b.image.width - 1];
            b.grasps.iter().map(peak(x, y)).collect()
        });
        let mut got: Vec<Option<SwarmResult>> = vec![None; peaks.len()];
        while !set.is_empty() {
            for f in set.step(&mut merged).unwrap_or_else(|(e, _)| panic!("{e}")) {
                got[f.job] = Some(f.result);
            }
        }
        for (i, &(x, y)) in peaks.iter().enumerate() {
            let alone = pso::run(&cfg, prior, 7 + i as u64, &mut One(peak(x, y)), |_| {}).unwrap();
            assert_eq!(got[i].as_ref(), Some(&alone), "frame {i}");
        }
    }

    #[test]
    fn a_scorer_that_returns_too_few_scores_fails_every_search_in_flight() {
        struct Short;
        impl MergedScorer for Short {
            fn score_merged(&mut self, b: &[FrameBatch<'_>]) -> Result<Vec<f32>, ScoreError> {
                Ok(vec![0.5; b.iter().map(|b| b.grasps.len()).sum::<usize>() - 1])
            }
        }
        let prior = SwarmPrior { center: Point::new(112.0, 112.0), radius: 40.0, size: 30.0, frame_width: 224.0, frame_height: 224.0 };
        let mut set = InFlight::new();
        for i in 0..3 {
            set.push(i, RgbImage::new(1, 1), Vec::new(), pso::Swarm::new(PsoConfig::default(), prior, i as u64));
        }
        let (e, mut jobs) = set.step(&mut Short).err().expect("short scores are an error");
        jobs.sort_unstable();
        assert_eq!(jobs, [0, 1, 2]);
        assert!(e.0.contains("scores for"), "{e}");
    }
}

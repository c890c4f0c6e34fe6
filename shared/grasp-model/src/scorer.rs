//! The CNN scorers: cut the patches of one swarm ([`CnnScorer`]) or of many frames' swarms at
//! once ([`MergedCnnScorer`]) and score them in one forward pass. The cnn-scorer service and
//! the in-process detector both go through [`GraspNet::score_frames`], so a batch is cut and
//! scored the same way wherever it runs.

use crate::net::GraspNet;
use grasp_core::patch::{PATCH, cut_patch_as, cut_patches_into_as};
use grasp_core::pso::{BatchScorer, ScoreError};
use grasp_core::refine;
use grasp_core::search::{FrameBatch, MergedScorer, StageTimes};
use grasp_core::{Grasp, RgbImage};
use std::time::Instant;

/// How patches are cut before a merged forward pass.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Cutting {
    /// On the calling thread: for workers that each own a core.
    Serial,
    /// Over rayon's pool: for one process that owns every core.
    Parallel,
}

/// Reusable buffers and the time split of [`GraspNet::score_frames`].
#[derive(Debug, Default)]
pub struct ScoreBuffers {
    patches: Vec<f32>,
    sizes: Vec<f32>,
    pub cut_s: f64,
    pub forward_s: f64,
}

impl GraspNet {
    /// Scores the particles of several frames in one forward pass: `batches[i].1` cut from
    /// `batches[i].0`. Returns every batch's scores concatenated in order.
    pub fn score_frames(&self, batches: &[(&RgbImage, &[Grasp])], cutting: Cutting, buf: &mut ScoreBuffers) -> Vec<f32> {
        let t0 = Instant::now();
        let total: usize = batches.iter().map(|(_, g)| g.len()).sum();
        let input = self.meta.spec.input;
        let len = self.patch_len();
        buf.patches.resize(total * len, 0.0);
        buf.sizes.clear();
        let mut at = 0;
        for (frame, grasps) in batches {
            let n = grasps.len() * len;
            let out = &mut buf.patches[at..at + n];
            match cutting {
                Cutting::Parallel => cut_patches_into_as(input, frame, grasps, out),
                Cutting::Serial => {
                    for (o, g) in out.chunks_exact_mut(len).zip(grasps.iter()) {
                        cut_patch_as(input, frame, g, o);
                    }
                }
            }
            buf.sizes.extend(grasps.iter().flat_map(Self::size_feature));
            at += n;
        }
        if self.flip_tta {
            // Each patch's mirror across its long axis (rows reversed) after the originals.
            let n = total * len;
            let row = PATCH * input.channels();
            buf.patches.resize(2 * n, 0.0);
            let (orig, mirrored) = buf.patches.split_at_mut(n);
            for (o, m) in orig.chunks_exact(len).zip(mirrored.chunks_exact_mut(len)) {
                for (src, dst) in o.chunks_exact(row).zip(m.chunks_exact_mut(row).rev()) {
                    dst.copy_from_slice(src);
                }
            }
            buf.sizes.extend_from_within(..);
        }
        let t1 = Instant::now();
        let mut scores = self.score_patches(&buf.patches, &buf.sizes);
        if self.flip_tta {
            let (a, b) = scores.split_at(total);
            scores = a.iter().zip(b).map(|(x, y)| 0.5 * (x + y)).collect();
            buf.patches.truncate(total * len);
        }
        buf.cut_s += (t1 - t0).as_secs_f64();
        buf.forward_s += t1.elapsed().as_secs_f64();
        scores
    }

    /// `grasps` on `frame` moved by the refinement head's corrections, `steps` times (each step
    /// cuts the moved rectangles afresh); `None` for a network without the head. One forward
    /// pass of `grasps.len()` patches per step, timed into `buf`.
    pub fn refine_frame(&self, frame: &RgbImage, grasps: &[Grasp], steps: usize, buf: &mut ScoreBuffers) -> Option<Vec<Grasp>> {
        if !self.refines() {
            return None;
        }
        let mut moved = grasps.to_vec();
        for _ in 0..steps {
            let t0 = Instant::now();
            let len = self.patch_len();
            buf.patches.resize(moved.len() * len, 0.0);
            for (o, g) in buf.patches.chunks_exact_mut(len).zip(&moved) {
                cut_patch_as(self.meta.spec.input, frame, g, o);
            }
            buf.sizes.clear();
            buf.sizes.extend(moved.iter().flat_map(Self::size_feature));
            let t1 = Instant::now();
            let corrections = self.correct_patches(&buf.patches, &buf.sizes)?;
            buf.cut_s += (t1 - t0).as_secs_f64();
            buf.forward_s += t1.elapsed().as_secs_f64();
            moved = moved.iter().zip(&corrections).map(|(g, c)| refine::apply(g, c)).collect();
        }
        Some(moved)
    }
}

/// One swarm's scorer over one frame (the single-image path: `grasp detect`, training's
/// hard-negative mining).
pub struct CnnScorer<'a> {
    net: &'a GraspNet,
    frame: &'a RgbImage,
    buf: ScoreBuffers,
}

impl<'a> CnnScorer<'a> {
    pub fn new(net: &'a GraspNet, frame: &'a RgbImage) -> Self {
        Self { net, frame, buf: ScoreBuffers::default() }
    }
}

impl BatchScorer for CnnScorer<'_> {
    fn score(&mut self, grasps: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
        Ok(self.net.score_frames(&[(self.frame, grasps)], Cutting::Parallel, &mut self.buf))
    }

    fn refine(&mut self, grasps: &[Grasp], steps: usize) -> Option<Vec<Grasp>> {
        self.net.refine_frame(self.frame, grasps, steps, &mut self.buf)
    }
}

/// Many frames' batches in one forward pass (the in-process detector's scorer). It owns its
/// network: each worker thread of the detector has one.
pub struct MergedCnnScorer {
    net: GraspNet,
    cutting: Cutting,
    buf: ScoreBuffers,
}

impl MergedCnnScorer {
    pub fn new(net: GraspNet, cutting: Cutting) -> Self {
        Self { net, cutting, buf: ScoreBuffers::default() }
    }
}

impl MergedScorer for MergedCnnScorer {
    fn score_merged(&mut self, batches: &[FrameBatch<'_>]) -> Result<Vec<f32>, ScoreError> {
        let pairs: Vec<(&RgbImage, &[Grasp])> = batches.iter().map(|b| (b.image, b.grasps)).collect();
        Ok(self.net.score_frames(&pairs, self.cutting, &mut self.buf))
    }

    fn refine(&mut self, image: &RgbImage, grasps: &[Grasp], steps: usize) -> Option<Vec<Grasp>> {
        self.net.refine_frame(image, grasps, steps, &mut self.buf)
    }

    fn stage_times(&self) -> StageTimes {
        StageTimes { cut_s: self.buf.cut_s, forward_s: self.buf.forward_s, ..StageTimes::default() }
    }
}

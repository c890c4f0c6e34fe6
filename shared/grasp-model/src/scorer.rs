//! The CNN scorer: cuts a swarm's patches from the prepared frame (in parallel) and scores them
//! in one forward pass.

use crate::net::GraspNet;
use grasp_core::patch::{PATCH_LEN, cut_patches_into};
use grasp_core::pso::{BatchScorer, ScoreError};
use grasp_core::{Grasp, RgbImage};

pub struct CnnScorer<'a> {
    net: &'a GraspNet,
    frame: &'a RgbImage,
    /// Reused across iterations: a swarm's batches all have the same size.
    buf: Vec<f32>,
}

impl<'a> CnnScorer<'a> {
    pub fn new(net: &'a GraspNet, frame: &'a RgbImage) -> Self {
        Self { net, frame, buf: Vec::new() }
    }
}

impl BatchScorer for CnnScorer<'_> {
    fn score(&mut self, grasps: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
        self.buf.resize(grasps.len() * PATCH_LEN, 0.0);
        cut_patches_into(self.frame, grasps, &mut self.buf);
        let sizes = GraspNet::size_features(grasps);
        Ok(self.net.score_patches(&self.buf, &sizes))
    }
}

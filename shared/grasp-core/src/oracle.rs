//! The oracle scorer: scores a rectangle by its best match with the labels. It tests the search
//! independently of any CNN (PSO + oracle must find a matching grasp on nearly every image).

use crate::geometry::{Grasp, Rectangle};
use crate::metric::{angle_error, pixel_iou};
use crate::pso::{BatchScorer, ScoreError};
use std::f64::consts::FRAC_PI_2;

/// Labels in the coordinates of the frame the swarm searches.
pub struct OracleScorer {
    labels: Vec<Rectangle>,
}

impl OracleScorer {
    pub fn new(labels_in_frame: Vec<Rectangle>) -> Self {
        Self { labels: labels_in_frame }
    }

    /// max over labels of IoU * (1 - |dtheta| / 90 deg): continuous, 1 only for a perfect
    /// match, and high only where the metric's angle gate and IoU both pass.
    pub fn score_one(&self, g: &Grasp) -> f32 {
        let r = g.rectangle();
        self.labels.iter().map(|l| pixel_iou(&r, l) * (1.0 - angle_error(&r, l) / FRAC_PI_2).max(0.0)).fold(0.0, f64::max) as f32
    }

    pub fn scores(&self, grasps: &[Grasp]) -> Vec<f32> {
        grasps.iter().map(|g| self.score_one(g)).collect()
    }
}

impl BatchScorer for OracleScorer {
    fn score(&mut self, grasps: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
        Ok(self.scores(grasps))
    }
}

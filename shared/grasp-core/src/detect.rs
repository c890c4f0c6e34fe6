//! One image through the whole in-process detector: the prepared frame's swarm, scored by any
//! [`BatchScorer`], its grasps mapped back to original pixels.

use crate::config::DetectorConfig;
use crate::geometry::Grasp;
use crate::preprocess::{CropTransform, PreparedFrame};
use crate::pso::{BatchScorer, ScoreError, StepRecord, SwarmResult, run};

/// A grasp with its score, in original image pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detected {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub w: f64,
    pub h: f64,
    pub score: f32,
}

impl Detected {
    pub fn grasp(&self) -> Grasp {
        Grasp::new(self.x, self.y, self.theta, self.h, self.w)
    }
}

/// The detector's answer for one image.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Detection {
    /// Best first, original pixels.
    pub grasps: Vec<Detected>,
    pub iterations: usize,
    pub evaluations: usize,
    pub converged: bool,
}

/// Runs the swarm on a prepared frame, refines its grasps `cfg.refine_steps` times where the
/// scorer can, and maps the result back to original pixels.
pub fn detect(
    frame: &PreparedFrame,
    cfg: &DetectorConfig,
    seed: u64,
    scorer: &mut dyn BatchScorer,
    observe: impl FnMut(&StepRecord<'_>),
) -> Result<Detection, ScoreError> {
    let mut res = run(&cfg.pso, frame.prior, seed, scorer, observe)?;
    if cfg.refine_steps > 0 {
        res.refine_with(|g| scorer.refine(g, cfg.refine_steps));
    }
    Ok(Detection::from_swarm(&res, &frame.transform))
}

impl Detection {
    /// A finished swarm's answer in original pixels: the one mapping used in-process and by the
    /// distributed orchestrator, so both report the same numbers.
    pub fn from_swarm(res: &SwarmResult, transform: &CropTransform) -> Self {
        let grasps = res
            .grasps
            .iter()
            .map(|s| {
                let g = transform.to_original(&s.grasp);
                Detected { x: g.x, y: g.y, theta: g.theta, w: g.w, h: g.h, score: s.score }
            })
            .collect();
        Detection { grasps, iterations: res.iterations, evaluations: res.evaluations, converged: res.converged }
    }
}

//! The detector's configuration (the `[pso]` table and what surrounds it in configs/grasp.toml),
//! shared by the in-process `grasp eval` and the distributed pipeline so both run one detector.

use crate::geometry::{Point, Rectangle};
use crate::preprocess::CenterSource;
use crate::pso::PsoConfig;

/// Where the crop is centred.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CenterMode {
    /// Object centre estimated from the image (the method's preprocessing).
    Image,
    /// Centre of the positive labels, as GR-ConvNet's evaluation crops (for comparisons).
    Labels,
}

impl std::str::FromStr for CenterMode {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "image" => Ok(CenterMode::Image),
            "labels" => Ok(CenterMode::Labels),
            _ => Err(format!("unknown centre mode {s:?} (expected image or labels)")),
        }
    }
}

#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DetectorConfig {
    /// Run seed: each image's swarm is seeded from (seed, image id).
    pub seed: u64,
    pub center: CenterMode,
    /// Use the dataset's background images (when the object map names them) for the object
    /// estimate.
    pub use_backgrounds: bool,
    pub pso: PsoConfig,
    /// Refinement steps after the search: the best grasps are moved by the model's refinement
    /// head (see [`crate::refine`]) this many times, each step cut afresh; 0 = off. A model
    /// without the head ignores it. Two: in leave-category-out CV a second step added -0.3 to
    /// 2.1 points of top-1 to the first, a third -0.2 to 0.7 (models/MODEL_CARD.md).
    pub refine_steps: usize,
}

impl Default for DetectorConfig {
    fn default() -> Self {
        Self { seed: 0, center: CenterMode::Image, use_backgrounds: true, pso: PsoConfig::default(), refine_steps: 2 }
    }
}

impl DetectorConfig {
    /// Where one image's crop is centred under this configuration.
    pub fn center_source(&self, positives: &[Rectangle]) -> Result<CenterSource, String> {
        match self.center {
            CenterMode::Image => Ok(CenterSource::Image),
            CenterMode::Labels => {
                labels_center(positives).map(CenterSource::Given).ok_or_else(|| "centre = labels needs positive labels".to_string())
            }
        }
    }
}

/// Centre of the labels as GR-ConvNet computes it: the mean of all corners, truncated to int.
pub fn labels_center(positives: &[Rectangle]) -> Option<Point> {
    let n = positives.len() * 4;
    (n > 0).then(|| {
        let (sx, sy) = positives.iter().flat_map(|r| r.corners).fold((0.0, 0.0), |(a, b), p| (a + p.x, b + p.y));
        Point::new((sx / n as f64).trunc(), (sy / n as f64).trunc())
    })
}

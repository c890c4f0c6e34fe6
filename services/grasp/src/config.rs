//! The detector's TOML configuration (configs/grasp.toml) and the CLI overrides on top of it.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};

pub use grasp_core::config::{CenterMode, DetectorConfig};

/// Reads a detector config; errors name the file and the offending key.
pub fn load_detector_config(path: &Path) -> Result<DetectorConfig> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read config {}", path.display()))?;
    let cfg: DetectorConfig = toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    cfg.pso.validate().map_err(|e| anyhow::anyhow!("{}: [pso] {e}", path.display()))?;
    Ok(cfg)
}

/// Overrides shared by `detect` and `eval`.
#[derive(Debug, Clone, Default, clap::Args)]
pub struct Overrides {
    /// TOML config (see configs/grasp.toml); built-in defaults (the same values) without it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    #[command(flatten)]
    pub flags: DetectorFlags,
}

/// Detector settings every command that runs the detector takes (detect, eval, run, sweep).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct CommonFlags {
    /// Run seed (a sweep's sampler too).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Grasps to return per image (multigrasp); eval reports top-1 and top-k.
    #[arg(long = "top-k", value_name = "K")]
    pub top_k: Option<usize>,
    /// Crop centre: `image` (estimated from the image) or `labels` (the labels' centre, as
    /// GR-ConvNet's evaluation crops; needs labelled images).
    #[arg(long)]
    pub center: Option<CenterMode>,
    /// Stop a search whose best score has not risen (by more than 0.005) for N iterations
    /// (0 = never).
    #[arg(long, value_name = "N")]
    pub patience: Option<usize>,
}

/// Detector settings a flag can override (detect, eval and run; a sweep takes the PSO ones
/// as ranges instead).
#[derive(Debug, Clone, Default, clap::Args)]
pub struct DetectorFlags {
    #[command(flatten)]
    pub common: CommonFlags,
    /// Particles per swarm.
    #[arg(long = "swarm-size", value_name = "N")]
    pub swarm_size: Option<usize>,
    /// Search iterations after initialisation.
    #[arg(long = "max-iter", value_name = "N")]
    pub max_iter: Option<usize>,
    /// Stop once the best score reaches this (> 1 never stops early).
    #[arg(long = "prob", value_name = "P")]
    pub prob_threshold: Option<f32>,
    /// PSO inertia weight.
    #[arg(long)]
    pub w: Option<f64>,
    /// PSO cognitive coefficient.
    #[arg(long)]
    pub c1: Option<f64>,
    /// PSO social coefficient.
    #[arg(long)]
    pub c2: Option<f64>,
    /// Re-rank the search's best max(N, top-k) distinct candidates by the mean of their score
    /// and the score of their patch turned by 180 degrees (that many evaluations more per
    /// image; 0 = off) [default: 5].
    #[arg(long, value_name = "N")]
    pub rerank: Option<usize>,
    /// Shrink the swarm after N search iterations to its --shrink-to particles with the best
    /// personal bests (0 = never) [default: 3].
    #[arg(long = "shrink-after", value_name = "N")]
    pub shrink_after: Option<usize>,
    /// Particles a shrinking swarm keeps [default: 24].
    #[arg(long = "shrink-to", value_name = "N")]
    pub shrink_to: Option<usize>,
    /// Move the best grasps by the model's refinement head N times after the search (0 = off;
    /// a model without the head ignores it) [default: 2].
    #[arg(long = "refine-steps", value_name = "N")]
    pub refine_steps: Option<usize>,
}

impl Overrides {
    pub fn resolve(&self) -> Result<DetectorConfig> {
        self.flags.resolve(self.config.as_deref())
    }
}

impl DetectorFlags {
    /// The detector config from `file` (or the defaults) with these flags on top.
    pub fn resolve(&self, file: Option<&Path>) -> Result<DetectorConfig> {
        let mut cfg = match file {
            Some(p) => load_detector_config(p)?,
            None => DetectorConfig::default(),
        };
        let c = &self.common;
        if let Some(v) = c.seed {
            cfg.seed = v;
        }
        if let Some(v) = c.center {
            cfg.center = v;
        }
        if let Some(v) = self.refine_steps {
            cfg.refine_steps = v;
        }
        let p = &mut cfg.pso;
        macro_rules! set {
            ($from:expr; $($field:ident),*) => { $( if let Some(v) = $from.$field { p.$field = v; } )* };
        }
        set!(c; top_k, patience);
        set!(self; swarm_size, max_iter, prob_threshold, w, c1, c2, rerank, shrink_after, shrink_to);
        p.validate().map_err(|e| anyhow::anyhow!("invalid PSO settings: {e}"))?;
        Ok(cfg)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_config_equals_built_in_defaults() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/grasp.toml");
        assert_eq!(load_detector_config(&p).unwrap(), DetectorConfig::default());
    }

    #[test]
    fn bad_config_names_file_and_field() {
        let dir = std::env::temp_dir().join(format!("grasp-cfg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("bad.toml");
        std::fs::write(&p, "seed = 1\n[pso]\nswarm_sise = 3\n").unwrap();
        let e = format!("{:#}", load_detector_config(&p).unwrap_err());
        assert!(e.contains("bad.toml") && e.contains("swarm_sise"), "{e}");
        std::fs::write(&p, "[pso]\nswarm_size = 0\n").unwrap();
        let e = format!("{:#}", load_detector_config(&p).unwrap_err());
        assert!(e.contains("swarm_size must be > 0"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn overrides_win_over_the_file() {
        let common = CommonFlags { seed: Some(9), top_k: Some(1), ..Default::default() };
        let o = Overrides { flags: DetectorFlags { common, w: Some(0.4), ..Default::default() }, ..Default::default() };
        let c = o.resolve().unwrap();
        assert_eq!((c.seed, c.pso.w, c.pso.top_k), (9, 0.4, 1));
        assert!(DetectorFlags { swarm_size: Some(0), ..Default::default() }.resolve(None).is_err());
    }
}

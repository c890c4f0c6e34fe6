//! Which scorer the swarm asks: the oracle (labels) or the CNN (a checkpoint).

use anyhow::{Context, Result};
use grasp_core::Rectangle;
use grasp_core::oracle::OracleScorer;
use grasp_core::preprocess::PreparedFrame;
use grasp_core::pso::{BatchScorer, ScoreError};
use grasp_core::search::{FrameBatch, MergedScorer, StageTimes};
use grasp_model::{CnnScorer, Cutting, GraspNet, MergedCnnScorer, Precision};
use std::path::{Path, PathBuf};

/// Builds one frame's scorer.
pub enum Scorers {
    Oracle,
    Cnn { net: Box<GraspNet>, path: PathBuf },
}

/// One detector worker's scorer: it owns what it scores with.
pub enum WorkerScorer {
    Oracle,
    Cnn(Box<MergedCnnScorer>),
}

impl MergedScorer for WorkerScorer {
    fn score_merged(&mut self, batches: &[FrameBatch<'_>]) -> Result<Vec<f32>, ScoreError> {
        match self {
            WorkerScorer::Oracle => Ok(batches.iter().flat_map(|b| OracleScorer::new(b.labels.to_vec()).scores(b.grasps)).collect()),
            WorkerScorer::Cnn(s) => s.score_merged(batches),
        }
    }

    fn refine(&mut self, image: &grasp_core::RgbImage, grasps: &[grasp_core::Grasp], steps: usize) -> Option<Vec<grasp_core::Grasp>> {
        match self {
            WorkerScorer::Oracle => None,
            WorkerScorer::Cnn(s) => s.refine(image, grasps, steps),
        }
    }

    fn stage_times(&self) -> StageTimes {
        match self {
            WorkerScorer::Oracle => StageTimes::default(),
            WorkerScorer::Cnn(s) => s.stage_times(),
        }
    }
}

impl Scorers {
    pub fn oracle() -> Self {
        Scorers::Oracle
    }

    pub fn model(path: &Path) -> Result<Self> {
        Self::ensemble(std::slice::from_ref(&path.to_path_buf()))
    }

    /// The mean score of several checkpoints (an ensemble: one forward pass per model), or
    /// of one; the error names the file that does not fit.
    pub fn ensemble(paths: &[PathBuf]) -> Result<Self> {
        let (first, rest) = paths.split_first().context("no model given")?;
        let mut net = GraspNet::load(first)?;
        for p in rest {
            net.add_to_ensemble(GraspNet::load(p)?).map_err(|e| anyhow::anyhow!("{} beside {}: {e}", p.display(), first.display()))?;
        }
        let names: Vec<String> = paths.iter().map(|p| p.display().to_string()).collect();
        Ok(Scorers::Cnn { net: Box::new(net), path: PathBuf::from(names.join("+")) })
    }

    /// A scorer around a network already in memory (cross-validation).
    pub fn from_net(net: GraspNet, path: &Path) -> Self {
        Scorers::Cnn { net: Box::new(net), path: path.to_path_buf() }
    }

    /// The CNN's checkpoint (`None` for the oracle).
    /// Moves the CNN's grasps by the refinement head of the checkpoint at `path` (see
    /// [`GraspNet::set_refiner`]); the oracle has nothing to refine.
    pub fn set_refiner(&mut self, path: &Path) -> Result<()> {
        match self {
            Scorers::Oracle => anyhow::bail!("the oracle scorer takes no refiner"),
            Scorers::Cnn { net, .. } => net.set_refiner(GraspNet::load(path)?).map_err(|e| anyhow::anyhow!("{}: {e}", path.display())),
        }
    }

    pub fn model_path(&self) -> Option<&Path> {
        match self {
            Scorers::Oracle => None,
            Scorers::Cnn { path, .. } => Some(path),
        }
    }

    pub fn name(&self) -> String {
        match self {
            Scorers::Oracle => "oracle".into(),
            Scorers::Cnn { path, .. } => format!("model:{}", path.display()),
        }
    }

    /// Resolves `p` for the model (int8 needs a calibrated one) and switches to it; the
    /// error names the model file.
    pub fn set_precision(&mut self, p: grasp_model::PrecisionChoice) -> Result<()> {
        if let Scorers::Cnn { net, path } = self {
            net.choose_precision(p).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
        }
        Ok(())
    }

    /// Test-time flips of the CNN (no effect on the oracle).
    pub fn set_flip_tta(&mut self, on: bool) {
        if let Scorers::Cnn { net, .. } = self {
            net.set_flip_tta(on);
        }
    }

    /// The CNN's inference precision (`None` for the oracle).
    pub fn precision(&self) -> Option<Precision> {
        match self {
            Scorers::Oracle => None,
            Scorers::Cnn { net, .. } => Some(net.precision()),
        }
    }

    /// The CNN's FLOP per scored particle: its forward pass, twice with test-time flips, once
    /// per network of an ensemble.
    pub fn flop_per_patch(&self) -> Option<f64> {
        match self {
            Scorers::Oracle => None,
            Scorers::Cnn { net, .. } => {
                let passes = net.ensemble_size() as f64 * if net.flip_tta() { 2.0 } else { 1.0 };
                Some(grasp_model::arch::flop_per_patch(&net.meta.spec) * passes)
            }
        }
    }

    /// What each pixel of the frames must hold: depth in place of blue for RG-D models.
    pub fn input(&self) -> grasp_core::InputChannels {
        match self {
            Scorers::Oracle => grasp_core::InputChannels::Rgb,
            Scorers::Cnn { net, .. } => net.meta.spec.input,
        }
    }

    pub fn needs_labels(&self) -> bool {
        matches!(self, Scorers::Oracle)
    }

    /// The scorer for one frame; `labels_in_frame` are only used by the oracle.
    pub fn for_frame<'a>(&'a self, frame: &'a PreparedFrame, labels_in_frame: Vec<Rectangle>) -> Box<dyn BatchScorer + 'a> {
        match self {
            Scorers::Oracle => Box::new(OracleScorer::new(labels_in_frame)),
            Scorers::Cnn { net, .. } => Box::new(CnnScorer::new(net, &frame.image)),
        }
    }

    /// One scorer per detector worker, each with its own copy of the network.
    pub fn for_workers(&self, workers: usize, cutting: Cutting) -> Result<Vec<WorkerScorer>> {
        (0..workers)
            .map(|_| match self {
                Scorers::Oracle => Ok(WorkerScorer::Oracle),
                Scorers::Cnn { net, path } => {
                    let copy = net.try_clone().with_context(|| format!("cannot copy the network of {}", path.display()))?;
                    Ok(WorkerScorer::Cnn(Box::new(MergedCnnScorer::new(copy, cutting))))
                }
            })
            .collect()
    }
}

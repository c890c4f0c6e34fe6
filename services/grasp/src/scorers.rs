//! Which scorer the swarm asks: the oracle (labels) or the CNN (a checkpoint).

use anyhow::Result;
use grasp_core::Rectangle;
use grasp_core::oracle::OracleScorer;
use grasp_core::preprocess::PreparedFrame;
use grasp_core::pso::BatchScorer;
use grasp_model::{CnnScorer, GraspNet};
use std::path::{Path, PathBuf};

/// Builds one frame's scorer.
pub enum Scorers {
    Oracle,
    Cnn { net: GraspNet, path: PathBuf },
}

impl Scorers {
    pub fn oracle() -> Self {
        Scorers::Oracle
    }

    pub fn model(path: &Path) -> Result<Self> {
        let net = GraspNet::load(path)?;
        Ok(Scorers::Cnn { net, path: path.to_path_buf() })
    }

    /// A scorer around a network already in memory (cross-validation).
    pub fn from_net(net: GraspNet, path: &Path) -> Self {
        Scorers::Cnn { net, path: path.to_path_buf() }
    }

    pub fn name(&self) -> String {
        match self {
            Scorers::Oracle => "oracle".into(),
            Scorers::Cnn { path, .. } => format!("model:{}", path.display()),
        }
    }

    pub fn set_precision(&mut self, p: grasp_model::Precision) {
        if let Scorers::Cnn { net, .. } = self {
            net.set_precision(p);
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
}

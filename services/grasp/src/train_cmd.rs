//! `grasp train` and `grasp crossval`: the training flags, and the commands that hand them to
//! [`grasp_eval::crossval`].

use crate::config::Overrides;
use anyhow::{Context, Result};
use grasp_data::Dataset;
use grasp_data::folds::SplitKind;
use grasp_eval::crossval::{Folds, fold_indices, train_model};
use grasp_model::train::TrainConfig;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Cornell-layout folder (default: ../shared/datasets/cornell-sample).
    #[arg(long, value_name = "DIR")]
    dataset: Option<PathBuf>,
    /// Checkpoint to write (crossval: a folder for the per-fold reports).
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Train on all folds but I of K (validating on fold I); without it, train on every image.
    /// (crossval: the number of folds, default 5.)
    #[arg(long, value_name = "K")]
    folds: Option<usize>,
    #[arg(long, value_name = "I")]
    fold: Option<usize>,
    /// Fold kind: object (held-out objects unseen), category (held-out categories unseen: the
    /// honest proxy for new objects) or image.
    #[arg(long, default_value = "object")]
    split: SplitKind,
    #[arg(long = "fold-seed", default_value_t = 0)]
    fold_seed: u64,
    /// Training config TOML (see configs/train.toml); built-in defaults without it.
    #[arg(long = "train-config", value_name = "FILE")]
    train_config: Option<PathBuf>,
    #[arg(long)]
    epochs: Option<usize>,
    /// Architecture: final-s2, final-block or alexnet.
    #[arg(long)]
    arch: Option<grasp_model::Architecture>,
    /// Channel multiplier (1.0 = the paper's filters, 0.5 = half of each).
    #[arg(long)]
    width: Option<f64>,
    /// Input channels: rgb, rgd (red, green and height above the table from each image's
    /// pcdNNNNd.tiff in place of blue), rgd-frame, or rgd-context (rgd, and beside it the same
    /// three channels of a view twice the rectangle's size).
    #[arg(long)]
    input: Option<grasp_core::InputChannels>,
    /// Turn the rectangle-size input off (the paper's plain patch classifier).
    #[arg(long = "no-size-features")]
    no_size_features: bool,
    /// Hard-negative mining rounds.
    #[arg(long = "hard-negative-rounds")]
    hard_negative_rounds: Option<usize>,
    /// Training seed.
    #[arg(long = "train-seed")]
    train_seed: Option<u64>,
    /// Detector settings (crop centre, PSO for hard-negative mining).
    #[command(flatten)]
    overrides: Overrides,
    /// Write the training report (epochs, losses, accuracies) here as JSON.
    #[arg(long, value_name = "FILE")]
    report: Option<PathBuf>,
    #[arg(long)]
    quiet: bool,
}

pub fn load_train_config(path: Option<&PathBuf>) -> Result<TrainConfig> {
    match path {
        None => Ok(TrainConfig::default()),
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("cannot read {}", p.display()))?;
            toml::from_str(&text).map_err(|e| anyhow::anyhow!("{}: {e}", p.display()))
        }
    }
}

impl TrainArgs {
    /// The training config: file (or defaults) with the flags on top.
    fn train_config(&self) -> Result<TrainConfig> {
        let mut cfg = load_train_config(self.train_config.as_ref())?;
        if let Some(e) = self.epochs {
            cfg.epochs = e;
        }
        if let Some(x) = self.arch {
            cfg.spec.arch = x;
        }
        if let Some(w) = self.width {
            cfg.spec.width = w;
        }
        if let Some(i) = self.input {
            cfg.spec.input = i;
        }
        if self.no_size_features {
            cfg.spec.size_features = false;
        }
        if let Some(r) = self.hard_negative_rounds {
            cfg.hard_negative_rounds = r;
        }
        if let Some(s) = self.train_seed {
            cfg.seed = s;
        }
        Ok(cfg)
    }
}

pub fn run(a: TrainArgs) -> Result<()> {
    let root = crate::defaults::dataset_or_default(a.dataset.clone())?;
    let ds = Dataset::open(&root)?;
    let det = a.overrides.resolve()?;
    let cfg = a.train_config()?;
    let (train_idx, val_idx, split) = match (a.folds, a.fold) {
        (Some(k), Some(i)) => {
            let (t, v) = fold_indices(&ds, k, i, a.split, a.fold_seed)?;
            (t, v, Some((k, i, a.split, a.fold_seed)))
        }
        (None, None) => ((0..ds.samples.len()).collect(), Vec::new(), None),
        _ => anyhow::bail!("--folds K and --fold I go together"),
    };
    let (net, report) = train_model(&ds, &train_idx, &val_idx, &cfg, &det, split, a.quiet)?;
    let last = report.epochs.last();
    net.save(&a.out)?;
    if let Some(p) = &a.report {
        std::fs::write(p, serde_json::to_string_pretty(&report)? + "\n").with_context(|| format!("cannot write {}", p.display()))?;
    }
    println!(
        "wrote {} ({} parameters) in {:.1} s: train patch accuracy {:.3}, validation {}",
        a.out.display(),
        net.parameter_count(),
        report.seconds,
        last.map_or(f64::NAN, |e| e.train_accuracy),
        last.and_then(|e| e.val_accuracy).map_or("-".into(), |v| format!("{v:.3}"))
    );
    Ok(())
}

/// `grasp crossval`: k-fold cross-validation of training + detection (see
/// [`grasp_eval::crossval::crossval`]); the pooled report goes to OUT/crossval.json.
pub fn crossval(a: TrainArgs) -> Result<()> {
    let root = crate::defaults::dataset_or_default(a.dataset.clone())?;
    let ds = Dataset::open(&root)?;
    let folds = Folds { k: a.folds.unwrap_or(5), split: a.split, fold_seed: a.fold_seed };
    let report = grasp_eval::crossval::crossval(&ds, folds, &a.train_config()?, &a.overrides.resolve()?, &a.out, a.quiet)?;
    print!("{}", report.table());
    grasp_eval::report::write_json(&report, &a.out.join("crossval.json"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_train_config_equals_built_in_defaults() {
        let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/train.toml");
        assert_eq!(load_train_config(Some(&p)).unwrap(), TrainConfig::default());
    }
}

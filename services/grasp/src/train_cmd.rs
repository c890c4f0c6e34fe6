//! `grasp train`: builds the training images (the detector's own preprocessing), trains, and
//! writes one checkpoint with its metadata.

use crate::config::{CenterMode, Overrides};
use crate::eval::labels_center;
use anyhow::{Context, Result};
use grasp_core::preprocess::CenterSource;
use grasp_data::Dataset;
use grasp_data::folds::{SplitKind, complement, k_folds};
use grasp_model::data::TrainImage;
use grasp_model::train::{TrainConfig, train};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Cornell-layout folder (default: ../shared/datasets/cornell-sample).
    #[arg(long, value_name = "DIR")]
    dataset: Option<PathBuf>,
    /// Checkpoint to write.
    #[arg(long, value_name = "FILE")]
    out: PathBuf,
    /// Train on all folds but I of K (validating on fold I); without it, train on every image.
    #[arg(long, value_name = "K", requires = "fold")]
    folds: Option<usize>,
    #[arg(long, value_name = "I", requires = "folds")]
    fold: Option<usize>,
    /// Fold kind: object-wise (held-out objects unseen) or image-wise.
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

/// (training indices, held-out indices) of fold `i` of `k`.
pub fn fold_indices(ds: &Dataset, k: usize, i: usize, split: SplitKind, seed: u64) -> Result<(Vec<usize>, Vec<usize>)> {
    let folds = k_folds(&ds.samples, k, seed, split).map_err(|e| anyhow::anyhow!("{e}"))?;
    anyhow::ensure!(i < k, "--fold {i} is out of range for --folds {k} (folds are 0..{})", k - 1);
    Ok((complement(&folds, i), folds[i].clone()))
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

pub fn run(a: TrainArgs) -> Result<()> {
    let root = crate::dataset_path::dataset_or_default(a.dataset.clone())?;
    let ds = Dataset::open(&root)?;
    let det = a.overrides.resolve()?;
    let mut cfg = load_train_config(a.train_config.as_ref())?;
    if let Some(e) = a.epochs {
        cfg.epochs = e;
    }
    if let Some(x) = a.arch {
        cfg.spec.arch = x;
    }
    if a.no_size_features {
        cfg.spec.size_features = false;
    }
    if let Some(r) = a.hard_negative_rounds {
        cfg.hard_negative_rounds = r;
    }
    if let Some(s) = a.train_seed {
        cfg.seed = s;
    }
    let (train_idx, val_idx) = match (a.folds, a.fold) {
        (Some(k), Some(i)) => fold_indices(&ds, k, i, a.split, a.fold_seed)?,
        _ => ((0..ds.samples.len()).collect(), Vec::new()),
    };
    let build = |idx: &[usize]| -> Vec<TrainImage> {
        idx.iter()
            .filter_map(|&i| match ds.samples[i].load() {
                Ok(s) => {
                    let center = match det.center {
                        CenterMode::Labels => labels_center(&s.positives).map_or(CenterSource::Image, CenterSource::Given),
                        CenterMode::Image => CenterSource::Image,
                    };
                    Some(TrainImage::new(&s, center, det.use_backgrounds))
                }
                Err(e) => {
                    eprintln!("warning: skipping {}: {e}", ds.samples[i].id);
                    None
                }
            })
            .collect()
    };
    let mut train_images = build(&train_idx);
    let val_images = build(&val_idx);
    anyhow::ensure!(!train_images.is_empty(), "no training images could be loaded from {}", root.display());
    if !a.quiet {
        eprintln!("training {} on {} images (validation: {}), {} epochs", cfg.spec.arch, train_images.len(), val_images.len(), cfg.epochs);
    }
    let (mut net, report) = train(&mut train_images, &val_images, &cfg, &det.pso, a.quiet);
    let last = report.epochs.last();
    net.meta.training = serde_json::json!({
        "config": cfg,
        "dataset": root.display().to_string(),
        "folds": a.folds, "fold": a.fold, "split": format!("{:?}", a.split), "fold_seed": a.fold_seed,
        "train_images": train_idx.iter().map(|&i| ds.samples[i].id.clone()).collect::<Vec<_>>(),
        "center": det.center,
        "seconds": report.seconds,
    });
    net.meta.dataset_fingerprint = ds.fingerprint();
    net.meta.validation = serde_json::json!({
        "images": val_idx.iter().map(|&i| ds.samples[i].id.clone()).collect::<Vec<_>>(),
        "patch_accuracy": last.and_then(|e| e.val_accuracy),
        "train_patch_accuracy": last.map(|e| e.train_accuracy),
        "mined_negatives": report.mined_negatives,
    });
    net.meta.created_unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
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

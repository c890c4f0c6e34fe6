//! `grasp train`: builds the training images (the detector's own preprocessing), trains, and
//! writes one checkpoint with its metadata.

use crate::config::{CenterMode, DetectorConfig, Overrides};
use anyhow::{Context, Result};
use grasp_core::config::labels_center;
use grasp_core::preprocess::CenterSource;
use grasp_data::Dataset;
use grasp_data::folds::{SplitKind, complement, k_folds};
use grasp_model::GraspNet;
use grasp_model::data::TrainImage;
use grasp_model::train::{TrainConfig, TrainReport, train};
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
    /// Input channels: rgb, or rgd (red, green and height above the table from each image's
    /// pcdNNNNd.tiff in place of blue).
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

/// The images `idx` of `ds` as training sees them (the detector's preprocessing, `input`'s
/// channels); an image that cannot be read is skipped with a warning.
pub(crate) fn load_train_images(ds: &Dataset, idx: &[usize], det: &DetectorConfig, input: grasp_core::InputChannels) -> Result<Vec<TrainImage>> {
    let backgrounds = grasp_data::BackgroundCache::default();
    idx.iter()
        .filter_map(|&i| match ds.samples[i].load_rgbd(&backgrounds, input.needs_depth()) {
            Ok(s) => {
                let center = match det.center {
                    CenterMode::Labels => labels_center(&s.positives).map_or(CenterSource::Image, CenterSource::Given),
                    CenterMode::Image => CenterSource::Image,
                };
                Some(TrainImage::new(&s, center, det.use_backgrounds, input).map_err(anyhow::Error::msg))
            }
            Err(e) => {
                eprintln!("warning: skipping {}: {e}", ds.samples[i].id);
                None
            }
        })
        .collect()
}

/// Trains on `train_idx`, validating on `val_idx`, and fills the checkpoint metadata.
pub fn train_model(
    ds: &Dataset,
    train_idx: &[usize],
    val_idx: &[usize],
    cfg: &TrainConfig,
    det: &DetectorConfig,
    split: Option<(usize, usize, SplitKind, u64)>,
    quiet: bool,
) -> Result<(GraspNet, TrainReport)> {
    let input = cfg.spec.input;
    if input.needs_depth()
        && let Some(s) = train_idx.iter().chain(val_idx).map(|&i| &ds.samples[i]).find(|s| s.depth.is_none())
    {
        anyhow::bail!("{}: the model reads depth (input rgd) but {} has no {}d.tiff beside it", s.image.display(), s.id, s.id);
    }
    let mut train_images = load_train_images(ds, train_idx, det, input)?;
    let val_images = load_train_images(ds, val_idx, det, input)?;
    anyhow::ensure!(!train_images.is_empty(), "no training images could be loaded from {}", ds.root.display());
    if !quiet {
        eprintln!(
            "training {} (width {}) on {} images (validation: {}), {} epochs",
            cfg.spec.arch,
            cfg.spec.width,
            train_images.len(),
            val_images.len(),
            cfg.epochs
        );
    }
    let (mut net, report) = train(&mut train_images, &val_images, cfg, &det.pso, quiet);
    // int8 scales measured on the images it was trained on (none for alexnet, which has no
    // int8 form).
    net.meta.int8 = match grasp_model::arch::conv_plan(&cfg.spec).is_empty() {
        true => None,
        false => Some(
            grasp_model::calibrate::calibrate_on(&net, &train_images, &det.pso, cfg.seed).map_err(|e| anyhow::anyhow!("int8 calibration: {e}"))?,
        ),
    };
    let last = report.epochs.last();
    net.meta.training = serde_json::json!({
        "config": cfg,
        "dataset": ds.root.display().to_string(),
        "split": split.map(|(k, i, kind, seed)| serde_json::json!({"folds": k, "fold": i, "kind": format!("{kind:?}"), "seed": seed})),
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
    Ok((net, report))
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

/// Pooled cross-validated evaluation: fold i's held-out images scored by `dir/fold{i}.gnet`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_folds(
    ds: &Dataset,
    k: usize,
    split: SplitKind,
    seed: u64,
    dir: &std::path::Path,
    det: &DetectorConfig,
    (precision, tta): (grasp_model::PrecisionChoice, bool),
    engine: crate::eval::EngineOpts,
    annotate: Option<&std::path::Path>,
    quiet: bool,
) -> Result<crate::report::EvalReport> {
    let mut parts = Vec::new();
    for i in 0..k {
        let (_, held_out) = fold_indices(ds, k, i, split, seed)?;
        let path = dir.join(format!("fold{i}.gnet"));
        let mut scorers = crate::scorers::Scorers::model(&path)?;
        scorers.set_precision(precision)?;
        scorers.set_flip_tta(tta);
        parts.push(crate::eval::evaluate_detector_with(ds, Some(&held_out), det, &scorers, engine, annotate, quiet)?);
    }
    let mut config = serde_json::to_value(det)?;
    config["crossval"] = serde_json::json!({"folds": k, "split": format!("{split:?}"), "fold_seed": seed, "models": dir.display().to_string()});
    Ok(crate::report::EvalReport::pooled(parts, format!("crossval:{}", dir.display()), Some(config)))
}

/// `grasp crossval`: k-fold cross-validation of training + detection. Each fold's model is
/// trained on the other folds and the detector is evaluated on the held-out fold; the report
/// pools every held-out image (so all images are judged once, by a model that never saw them).
pub fn crossval(a: TrainArgs) -> Result<()> {
    let root = crate::defaults::dataset_or_default(a.dataset.clone())?;
    let ds = Dataset::open(&root)?;
    let det = a.overrides.resolve()?;
    let cfg = a.train_config()?;
    let k = a.folds.unwrap_or(5);
    std::fs::create_dir_all(&a.out).with_context(|| format!("cannot create {}", a.out.display()))?;
    let mut parts = Vec::new();
    let mut fold_figures = Vec::new();
    for i in 0..k {
        let (t, v) = fold_indices(&ds, k, i, a.split, a.fold_seed)?;
        let (net, report) = train_model(&ds, &t, &v, &cfg, &det, Some((k, i, a.split, a.fold_seed)), a.quiet)?;
        let path = a.out.join(format!("fold{i}.gnet"));
        net.save(&path)?;
        let mut scorers = crate::scorers::Scorers::from_net(net, &path);
        // Detect as the default detector does (bf16 where the CPU has bf16 units, int8 on
        // other x86 CPUs).
        scorers.set_precision(grasp_model::PrecisionChoice::Auto)?;
        let r = crate::eval::evaluate_detector(&ds, Some(&v), &det, &scorers, None, a.quiet)?;
        eprintln!(
            "fold {i}/{k}: {} images, top-1 {:.3}, top-{} {:.3}, {:.1} ms/image, patch val acc {:.3}",
            r.images,
            r.accuracy_top1,
            r.top_k,
            r.accuracy_topk,
            r.ms_per_image_mean.unwrap_or(f64::NAN),
            report.epochs.last().and_then(|e| e.val_accuracy).unwrap_or(f64::NAN)
        );
        // Which objects (and categories) the fold held out, so a reader can check the split.
        let mut held: Vec<String> = v.iter().filter_map(|&j| ds.samples[j].object.as_ref().map(|o| o.name.clone())).collect();
        held.sort();
        held.dedup();
        fold_figures.push(serde_json::json!({"fold": i, "images": r.images, "held_out": held, "accuracy_top1": r.accuracy_top1, "accuracy_topk": r.accuracy_topk, "train_seconds": report.seconds}));
        parts.push(r);
    }
    let mut config = serde_json::to_value(&det)?;
    config["training"] = serde_json::to_value(&cfg)?;
    config["crossval"] = serde_json::json!({"folds": k, "split": format!("{:?}", a.split), "fold_seed": a.fold_seed, "per_fold": fold_figures});
    let report = crate::report::EvalReport::pooled(parts, format!("crossval:{}", a.out.display()), Some(config));
    print!("{}", report.table());
    crate::report::write_json(&report, &a.out.join("crossval.json"))?;
    Ok(())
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

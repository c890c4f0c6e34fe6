//! Training on a dataset and cross-validating it: the images as the detector prepares them,
//! a model trained on some folds with its metadata and int8 scales, and the detector judged on
//! the folds each model never saw. `grasp train`, `grasp crossval` and `grasp eval
//! --fold-models` run these.

use crate::engine::{EngineOpts, evaluate_detector, evaluate_detector_with};
use crate::report::EvalReport;
use crate::scorers::Scorers;
use anyhow::{Context, Result};
use grasp_core::config::{CenterMode, DetectorConfig, labels_center};
use grasp_core::preprocess::CenterSource;
use grasp_data::Dataset;
use grasp_data::folds::{SplitKind, complement, k_folds};
use grasp_model::GraspNet;
use grasp_model::data::TrainImage;
use grasp_model::train::{TrainConfig, TrainReport, train};
use std::path::Path;

/// (training indices, held-out indices) of fold `i` of `k`.
pub fn fold_indices(ds: &Dataset, k: usize, i: usize, split: SplitKind, seed: u64) -> Result<(Vec<usize>, Vec<usize>)> {
    let folds = k_folds(&ds.samples, k, seed, split).map_err(|e| anyhow::anyhow!("{e}"))?;
    anyhow::ensure!(i < k, "--fold {i} is out of range for --folds {k} (folds are 0..{})", k - 1);
    Ok((complement(&folds, i), folds[i].clone()))
}

/// The images `idx` of `ds` as training sees them (the detector's preprocessing, `input`'s
/// channels); an image that cannot be read is skipped with a warning.
pub fn load_train_images(ds: &Dataset, idx: &[usize], det: &DetectorConfig, input: grasp_core::InputChannels) -> Result<Vec<TrainImage>> {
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
    if cfg.spec.refine && grasp_model::arch::refine_tap(&cfg.spec).is_none() {
        anyhow::bail!("spec.refine: {} has no refinement head (use final-s2 or final-block)", cfg.spec.arch);
    }
    let input = cfg.spec.input;
    if input.needs_depth()
        && let Some(s) = train_idx.iter().chain(val_idx).map(|&i| &ds.samples[i]).find(|s| s.depth.is_none())
    {
        anyhow::bail!("{}: the model reads depth (input rgd) but {} has no {}d.tiff beside it", s.image.display(), s.id, s.id);
    }
    let mut train_images = load_train_images(ds, train_idx, det, input)?;
    let val_images = load_train_images(ds, val_idx, det, input)?;
    anyhow::ensure!(!train_images.is_empty(), "no training images could be loaded from {}", ds.root.display());
    let photographed = train_images.len();
    let composites = grasp_model::copy_paste::add_composites(&mut train_images, cfg.sampling.copy_paste, cfg.seed);
    if !quiet {
        eprintln!(
            "training {} (width {}) on {} images{} (validation: {}), {} epochs",
            cfg.spec.arch,
            cfg.spec.width,
            photographed,
            if composites > 0 { format!(" and {composites} copy-paste composites") } else { String::new() },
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
            grasp_model::calibrate::calibrate_on(&net, &train_images[..photographed], &det.pso, cfg.seed)
                .map_err(|e| anyhow::anyhow!("int8 calibration: {e}"))?,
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
        "refinement": report.refine,
    });
    net.meta.created_unix = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_secs());
    Ok((net, report))
}

/// Pooled cross-validated evaluation: fold i's held-out images scored by `dir/fold{i}.gnet`
/// (by the mean of every `dirs[j]/fold{i}.gnet` for several folders: an ensemble), its grasps
/// refined by `refiners/fold{i}.gnet` when given.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_folds(
    ds: &Dataset,
    k: usize,
    split: SplitKind,
    seed: u64,
    (dirs, refiners): (&[std::path::PathBuf], Option<&Path>),
    det: &DetectorConfig,
    (precision, tta): (grasp_model::PrecisionChoice, bool),
    engine: EngineOpts,
    annotate: Option<&std::path::Path>,
    quiet: bool,
) -> Result<EvalReport> {
    let mut parts = Vec::new();
    for i in 0..k {
        let (_, held_out) = fold_indices(ds, k, i, split, seed)?;
        let paths: Vec<_> = dirs.iter().map(|d| d.join(format!("fold{i}.gnet"))).collect();
        let mut scorers = Scorers::ensemble(&paths)?;
        scorers.set_precision(precision)?;
        scorers.set_flip_tta(tta);
        if let Some(r) = refiners {
            scorers.set_refiner(&r.join(format!("fold{i}.gnet")))?;
        }
        parts.push(evaluate_detector_with(ds, Some(&held_out), det, &scorers, engine, annotate, quiet)?);
    }
    let mut config = serde_json::to_value(det)?;
    let models = dirs.iter().map(|d| d.display().to_string()).collect::<Vec<_>>().join("+");
    config["crossval"] = serde_json::json!({"folds": k, "split": format!("{split:?}"), "fold_seed": seed, "models": models, "refiners": refiners});
    Ok(EvalReport::pooled(parts, format!("crossval:{models}"), Some(config)))
}

/// What `grasp crossval` asks for: `k` folds of `split` kind drawn with `fold_seed`.
#[derive(Debug, Clone, Copy)]
pub struct Folds {
    pub k: usize,
    pub split: SplitKind,
    pub fold_seed: u64,
}

/// k-fold cross-validation of training and detection: each fold's model is trained on the
/// other folds and written to `out/fold{i}.gnet`, and the detector is evaluated on the held-out
/// fold; the report pools every held-out image (so every image is judged once, by a model that
/// never saw it).
pub fn crossval(ds: &Dataset, folds: Folds, cfg: &TrainConfig, det: &DetectorConfig, out: &Path, quiet: bool) -> Result<EvalReport> {
    let Folds { k, split, fold_seed } = folds;
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let mut parts = Vec::new();
    let mut fold_figures = Vec::new();
    for i in 0..k {
        let (t, v) = fold_indices(ds, k, i, split, fold_seed)?;
        let (net, report) = train_model(ds, &t, &v, cfg, det, Some((k, i, split, fold_seed)), quiet)?;
        let path = out.join(format!("fold{i}.gnet"));
        net.save(&path)?;
        let mut scorers = Scorers::from_net(net, &path);
        // Detect as the default detector does (bf16 where the CPU has bf16 units, int8 on
        // other x86 CPUs).
        scorers.set_precision(grasp_model::PrecisionChoice::Auto)?;
        let r = evaluate_detector(ds, Some(&v), det, &scorers, None, quiet)?;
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
    let mut config = serde_json::to_value(det)?;
    config["training"] = serde_json::to_value(cfg)?;
    config["crossval"] = serde_json::json!({"folds": k, "split": format!("{split:?}"), "fold_seed": fold_seed, "per_fold": fold_figures});
    Ok(EvalReport::pooled(parts, format!("crossval:{}", out.display()), Some(config)))
}

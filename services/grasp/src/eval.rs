//! `grasp eval`: the detector over every image of a dataset, or external predictions, judged by
//! the rectangle metric.

use crate::config::DetectorConfig;
use crate::draw;
use crate::progress::bar;
use crate::report::{EvalReport, PerImage, Skipped};
use crate::scorers::Scorers;
use anyhow::{Context, Result};
use grasp_core::detect::{Detected, detect};
use grasp_core::metric::{ImageVerdict, Labels, judge};
use grasp_core::preprocess::prepare;
use grasp_core::rng::frame_seed;
use grasp_data::{Dataset, LoadedSample};
use std::path::Path;
use std::time::Instant;

fn per_image(id: &str, v: ImageVerdict, grasps: Vec<Detected>, ms: Option<f64>, evaluations: Option<usize>, iterations: Option<usize>) -> PerImage {
    PerImage { image: id.to_string(), verdict: v.into(), ms, evaluations, iterations, grasps }
}

/// What one image gave: the grasps (original px), the search's counters and its time.
pub struct ImageRun {
    pub grasps: Vec<Detected>,
    pub iterations: usize,
    pub evaluations: usize,
    pub ms: f64,
}

/// Preprocesses and searches one loaded sample.
pub fn run_image(s: &LoadedSample, cfg: &DetectorConfig, scorers: &Scorers) -> Result<ImageRun> {
    let t0 = Instant::now();
    let center = cfg.center_source(&s.positives).map_err(|e| anyhow::anyhow!("{}: {e}", s.id))?;
    let bg = if cfg.use_backgrounds { s.background.as_ref() } else { None };
    let frame = prepare(&s.image, bg, center);
    let labels_in_frame = if scorers.needs_labels() { s.positives.iter().map(|r| frame.transform.rect_to_frame(r)).collect() } else { Vec::new() };
    let mut scorer = scorers.for_frame(&frame, labels_in_frame);
    let det = detect(&frame, &cfg.pso, frame_seed(cfg.seed, &s.id), scorer.as_mut(), |_| {})?;
    Ok(ImageRun { grasps: det.grasps, iterations: det.iterations, evaluations: det.evaluations, ms: t0.elapsed().as_secs_f64() * 1e3 })
}

/// Draws labels (green) and predictions (top-1 red, others orange) onto the image.
pub fn annotate(s: &LoadedSample, grasps: &[Detected], path: &Path) -> Result<()> {
    let mut img = s.image.clone();
    for r in &s.positives {
        draw::rectangle(&mut img, r, draw::LABEL, 1);
    }
    for (i, g) in grasps.iter().enumerate().rev() {
        let (colour, thick) = if i == 0 { (draw::PREDICTED, 2) } else { (draw::PREDICTED_OTHER, 1) };
        draw::rectangle(&mut img, &g.grasp().rectangle(), colour, thick);
    }
    grasp_data::image_io::save_png(&img, path)?;
    Ok(())
}

/// Runs the detector over `indices` of the dataset (all when `None`).
pub fn evaluate_detector(ds: &Dataset, indices: Option<&[usize]>, cfg: &DetectorConfig, scorers: &Scorers, annotate_dir: Option<&Path>, quiet: bool) -> Result<EvalReport> {
    if let Some(d) = annotate_dir {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let all: Vec<usize> = (0..ds.samples.len()).collect();
    let indices = indices.unwrap_or(&all);
    let pb = bar(indices.len() as u64, "detect", quiet);
    let (mut rows, mut skipped) = (Vec::new(), Vec::new());
    let t0 = Instant::now();
    for &i in indices {
        let sample = &ds.samples[i];
        pb.set_message(sample.id.clone());
        let outcome = sample.load().map_err(anyhow::Error::from).and_then(|s| run_image(&s, cfg, scorers).map(|r| (s, r)));
        match outcome {
            Ok((s, r)) => {
                let v = judge(&r.grasps.iter().map(Detected::grasp).collect::<Vec<_>>(), &Labels::new(&s.positives), cfg.pso.top_k);
                if let Some(d) = annotate_dir {
                    annotate(&s, &r.grasps, &d.join(format!("{}.png", s.id)))?;
                }
                rows.push(per_image(&s.id, v, r.grasps, Some(r.ms), Some(r.evaluations), Some(r.iterations)));
            }
            Err(e) => {
                // Through the bar so the line survives redraws; eprintln also when the bar is hidden.
                pb.suspend(|| eprintln!("warning: skipping {}: {e:#}", sample.id));
                skipped.push(Skipped { image: sample.id.clone(), error: format!("{e:#}") });
            }
        }
        pb.inc(1);
    }
    let wall = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    Ok(EvalReport::new(ds.root.display().to_string(), scorers.name(), cfg.pso.top_k, rows, skipped, Some(wall), Some(serde_json::to_value(cfg)?)))
}

#[derive(serde::Deserialize)]
struct PredictionLine {
    image: String,
    grasps: Vec<PredictedGrasp>,
}

#[derive(serde::Deserialize)]
struct PredictedGrasp {
    x: f64,
    y: f64,
    theta: f64,
    w: f64,
    h: f64,
    #[serde(default)]
    score: Option<f32>,
}

/// Judges external predictions (JSON lines, original pixels, best first).
pub fn evaluate_predictions(ds: &Dataset, path: &Path, top_k: usize) -> Result<EvalReport> {
    let text = std::fs::read_to_string(path).with_context(|| format!("cannot read predictions {}", path.display()))?;
    let (mut rows, mut skipped) = (Vec::new(), Vec::new());
    for (n, line) in text.lines().enumerate() {
        if line.trim().is_empty() {
            continue;
        }
        let at = format!("{}:{}", path.display(), n + 1);
        let p: PredictionLine = serde_json::from_str(line).with_context(|| format!("{at}: not a prediction line {{\"image\", \"grasps\": [{{x, y, theta, w, h}}]}}"))?;
        let sample = ds.get(&p.image).with_context(|| format!("{at}: image {:?} is not in dataset {}", p.image, ds.root.display()))?;
        let positives = match grasp_data::rect_file::read_rectangles(&sample.positives) {
            Ok(r) => r,
            Err(e) => {
                skipped.push(Skipped { image: p.image.clone(), error: e.to_string() });
                continue;
            }
        };
        let grasps: Vec<Detected> = p.grasps.iter().map(|g| Detected { x: g.x, y: g.y, theta: g.theta, w: g.w, h: g.h, score: g.score.unwrap_or(f32::NAN) }).collect();
        let v = judge(&grasps.iter().map(Detected::grasp).collect::<Vec<_>>(), &Labels::new(&positives), top_k);
        rows.push(per_image(&p.image, v, grasps, None, None, None));
    }
    Ok(EvalReport::new(ds.root.display().to_string(), format!("predictions:{}", path.display()), top_k, rows, skipped, None, None))
}

/// One image's answer from `grasp detect`.
#[derive(Debug, serde::Serialize)]
pub struct ImageDetection {
    pub image: String,
    pub width: usize,
    pub height: usize,
    /// Best first, original pixels.
    pub grasps: Vec<Detected>,
    pub iterations: usize,
    pub evaluations: usize,
    pub ms: f64,
    pub annotated: String,
}

/// `grasp detect`: images from anywhere; Cornell labels next to an image are used by the
/// oracle and drawn, nothing else needs them.
pub fn detect_images(paths: &[std::path::PathBuf], cfg: &DetectorConfig, scorers: &Scorers, out: &Path, quiet: bool) -> Result<Vec<ImageDetection>> {
    std::fs::create_dir_all(out).with_context(|| format!("cannot create {}", out.display()))?;
    let pb = bar(paths.len() as u64, "detect", quiet);
    let mut docs = Vec::new();
    for path in paths {
        let image = grasp_data::image_io::load_rgb(path)?;
        let stem = path.file_stem().map_or_else(|| "image".to_string(), |s| s.to_string_lossy().to_string());
        let id = stem.strip_suffix('r').filter(|s| s.starts_with("pcd")).unwrap_or(&stem).to_string();
        let labels_file = path.with_file_name(format!("{id}cpos.txt"));
        let positives = if labels_file.is_file() { grasp_data::rect_file::read_rectangles(&labels_file)? } else { Vec::new() };
        if scorers.needs_labels() && positives.is_empty() {
            anyhow::bail!("{}: the oracle scorer needs labels ({} not found or empty)", path.display(), labels_file.display());
        }
        let sample = LoadedSample { id: id.clone(), image, positives, negatives: Vec::new(), background: None };
        let r = run_image(&sample, cfg, scorers).with_context(|| format!("{}", path.display()))?;
        let annotated = out.join(format!("{stem}_grasps.png"));
        annotate(&sample, &r.grasps, &annotated)?;
        docs.push(ImageDetection {
            image: path.display().to_string(),
            width: sample.image.width,
            height: sample.image.height,
            grasps: r.grasps,
            iterations: r.iterations,
            evaluations: r.evaluations,
            ms: r.ms,
            annotated: annotated.display().to_string(),
        });
        pb.inc(1);
    }
    pb.finish_and_clear();
    Ok(docs)
}

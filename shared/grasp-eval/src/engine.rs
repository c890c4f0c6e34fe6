//! `grasp eval`: the detector over every image of a dataset, or external predictions, judged by
//! the rectangle metric.

use crate::progress::bar;
use crate::report::{EngineReport, EvalReport, PerImage, Skipped};
use crate::scorers::{Scorers, WorkerScorer};
use anyhow::{Context, Result};
use grasp_core::config::DetectorConfig;
use grasp_core::detect::{Detected, Detection, detect};
use grasp_core::metric::{ImageVerdict, Labels, judge};
use grasp_core::preprocess::{Threads, prepare_input};
use grasp_core::pso::Swarm;
use grasp_core::rng::frame_seed;
use grasp_core::search::{InFlight, MergedScorer, StageTimes};
use grasp_data::{Dataset, LoadedSample};
use grasp_model::Cutting;
use std::path::Path;
use std::sync::Mutex;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};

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
    let bg = if cfg.use_backgrounds { s.background.as_deref() } else { None };
    // One image at a time (detect, a live frame): its preprocessing may use every core.
    let frame =
        prepare_input(&s.image, s.depth.as_ref(), scorers.input(), bg, center, Threads::Pool).map_err(|e| anyhow::anyhow!("{}: {e}", s.id))?;
    let labels_in_frame = if scorers.needs_labels() { s.positives.iter().map(|r| frame.transform.rect_to_frame(r)).collect() } else { Vec::new() };
    let mut scorer = scorers.for_frame(&frame, labels_in_frame);
    let det = detect(&frame, cfg, frame_seed(cfg.seed, &s.id), scorer.as_mut(), |_| {})?;
    Ok(ImageRun { grasps: det.grasps, iterations: det.iterations, evaluations: det.evaluations, ms: t0.elapsed().as_secs_f64() * 1e3 })
}

/// The image zoomed to the object, labels (green) and predictions (top-1 red, others orange)
/// drawn on it, a caption and the colour key.
pub fn annotate(s: &LoadedSample, grasps: &[Detected], path: &Path) -> Result<()> {
    let preds: Vec<grasp_core::Rectangle> = grasps.iter().map(|g| g.grasp().rectangle()).collect();
    let caption = match grasps.first() {
        Some(g) => format!("{}: {} grasp(s), best score {:.3}", s.id, grasps.len(), g.score),
        None => format!("{}: no grasp", s.id),
    };
    let img =
        grasp_report::annotate::annotated(&s.image, &s.positives, &preds, &caption, 420).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    grasp_data::image_io::save_png(&img, path)?;
    Ok(())
}

/// How the in-process detector uses the machine: worker threads, each with its own network
/// and its own set of swarms in flight, all of whose batches share one forward pass.
#[derive(Debug, Clone, Copy)]
#[cfg_attr(feature = "cli", derive(clap::Args))]
pub struct EngineOpts {
    /// Detector worker threads (0: one per core). Each owns a copy of the network and
    /// `cores / workers` torch threads.
    #[cfg_attr(feature = "cli", arg(long, default_value_t = 0, value_name = "N"))]
    pub workers: usize,
    /// Images each worker searches at once; their batches go through one forward pass.
    #[cfg_attr(feature = "cli", arg(long = "in-flight", default_value_t = 8, value_name = "K"))]
    pub in_flight: usize,
}

impl Default for EngineOpts {
    fn default() -> Self {
        EngineOpts { workers: 0, in_flight: 8 }
    }
}

impl EngineOpts {
    /// (workers, torch threads per worker) on this machine, for `images` images.
    pub fn resolve(&self, images: usize) -> (usize, usize) {
        let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
        let workers = if self.workers == 0 { cores } else { self.workers };
        let workers = workers.clamp(1, images.max(1));
        (workers, (cores / workers).max(1))
    }
}

/// An image in a worker's set: its place in the report, the loaded sample (for the verdict and
/// the drawing) and the crop transform back to original pixels.
struct Job {
    slot: usize,
    sample: LoadedSample,
    transform: grasp_core::preprocess::CropTransform,
    /// Decode and preprocessing time of this image (its latency starts before the swarm).
    prep: Duration,
}

/// What a worker hands back for one image.
enum Outcome {
    Done(LoadedSample, Vec<Detected>, SwarmCounts),
    Failed(String),
}

struct SwarmCounts {
    iterations: usize,
    evaluations: usize,
    ms: f64,
}

/// Runs the detector over `indices` of the dataset (all when `None`): `workers` threads pull
/// images, each keeps `in_flight` swarms going and scores all their batches in one pass.
pub fn evaluate_detector(
    ds: &Dataset,
    indices: Option<&[usize]>,
    cfg: &DetectorConfig,
    scorers: &Scorers,
    annotate_dir: Option<&Path>,
    quiet: bool,
) -> Result<EvalReport> {
    evaluate_detector_with(ds, indices, cfg, scorers, EngineOpts::default(), annotate_dir, quiet)
}

/// [`evaluate_detector`] with explicit engine options.
pub fn evaluate_detector_with(
    ds: &Dataset,
    indices: Option<&[usize]>,
    cfg: &DetectorConfig,
    scorers: &Scorers,
    engine: EngineOpts,
    annotate_dir: Option<&Path>,
    quiet: bool,
) -> Result<EvalReport> {
    if let Some(d) = annotate_dir {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    let all: Vec<usize> = (0..ds.samples.len()).collect();
    let indices = indices.unwrap_or(&all);
    let (workers, threads) = engine.resolve(indices.len());
    // A lone worker owns every core, so its patch cutting and preprocessing may use them all
    // (the single-image latency); several keep to their own thread.
    let (cutting, prep_threads) = if workers > 1 { (Cutting::Serial, Threads::One) } else { (Cutting::Parallel, Threads::Pool) };
    let worker_scorers = scorers.for_workers(workers, cutting)?;
    let needs_labels = scorers.needs_labels();
    let input = scorers.input();
    let pb = bar(indices.len() as u64, "detect", quiet);
    let next = AtomicUsize::new(0);
    let backgrounds = grasp_data::BackgroundCache::default();
    // Each image is judged (and drawn) as it finishes, so only its row is kept, not the
    // decoded image: a sweep over the full Cornell set would otherwise hold every image.
    let rows_by_slot: Mutex<Vec<Option<Result<PerImage, Skipped>>>> = Mutex::new((0..indices.len()).map(|_| None).collect());
    let annotate_error: Mutex<Option<anyhow::Error>> = Mutex::new(None);
    let t0 = Instant::now();
    let times: Vec<StageTimes> = std::thread::scope(|scope| {
        let handles: Vec<_> = worker_scorers
            .into_iter()
            .map(|mut scorer| {
                let (next, rows_by_slot, annotate_error, pb, backgrounds) = (&next, &rows_by_slot, &annotate_error, &pb, &backgrounds);
                scope.spawn(move || {
                    // Per thread: a worker's forward passes use only its share of the cores.
                    tch::set_num_threads(threads as i32);
                    let take = || {
                        let slot = next.fetch_add(1, Ordering::Relaxed);
                        (slot < indices.len()).then(|| (slot, ds.samples[indices[slot]].load_rgbd(backgrounds, input.needs_depth())))
                    };
                    let report = |slot: usize, o: Outcome| {
                        let id = ds.samples[indices[slot]].id.clone();
                        let row = match o {
                            Outcome::Done(s, grasps, c) => {
                                let v = judge(&grasps.iter().map(Detected::grasp).collect::<Vec<_>>(), &Labels::new(&s.positives), cfg.pso.top_k);
                                if let Some(d) = annotate_dir
                                    && let Err(e) = annotate(&s, &grasps, &d.join(format!("{}.png", s.id)))
                                {
                                    annotate_error.lock().expect("no worker panics holding the lock").get_or_insert(e);
                                }
                                Ok(per_image(&id, v, grasps, Some(c.ms), Some(c.evaluations), Some(c.iterations)))
                            }
                            Outcome::Failed(error) => {
                                pb.suspend(|| eprintln!("warning: skipping {id}: {error}"));
                                Err(Skipped { image: id, error })
                            }
                        };
                        rows_by_slot.lock().expect("no worker panics holding the lock")[slot] = Some(row);
                        pb.inc(1);
                    };
                    search_worker(cfg, needs_labels, input, prep_threads, engine.in_flight.max(1), &mut scorer, take, report)
                })
            })
            .collect();
        handles.into_iter().map(|h| h.join().expect("detector worker panicked")).collect()
    });
    let wall = t0.elapsed().as_secs_f64();
    pb.finish_and_clear();
    if let Some(e) = annotate_error.into_inner().expect("workers are done") {
        return Err(e);
    }
    let (mut rows, mut skipped) = (Vec::new(), Vec::new());
    for row in rows_by_slot.into_inner().expect("workers are done") {
        match row.expect("every image has an outcome") {
            Ok(r) => rows.push(r),
            Err(s) => skipped.push(s),
        }
    }
    let mut timing = StageTimes::default();
    for t in &times {
        timing.add(t);
    }
    let mut report =
        EvalReport::new(ds.root.display().to_string(), scorers.name(), cfg.pso.top_k, rows, skipped, Some(wall), Some(serde_json::to_value(cfg)?));
    report.engine = Some(EngineReport::new(scorers.precision(), workers, threads, engine.in_flight, timing, scorers.flop_per_patch()));
    Ok(report)
}

/// One worker: keeps up to `in_flight` swarms searching, loading the next image whenever one
/// finishes, and hands each image's outcome to `report`. Returns where its time went.
/// `take` hands out the next image (its slot and the sample, loaded when it is called: the
/// decode is timed here).
#[allow(clippy::too_many_arguments)]
fn search_worker(
    cfg: &DetectorConfig,
    needs_labels: bool,
    input: grasp_core::InputChannels,
    prep_threads: Threads,
    in_flight: usize,
    scorer: &mut WorkerScorer,
    mut take: impl FnMut() -> Option<(usize, Result<LoadedSample, grasp_data::DataError>)>,
    mut report: impl FnMut(usize, Outcome),
) -> StageTimes {
    let mut set: InFlight<Job> = InFlight::new();
    let mut t = StageTimes::default();
    loop {
        while set.len() < in_flight {
            let t0 = Instant::now();
            let Some((slot, loaded)) = take() else { break };
            let t1 = Instant::now();
            t.decode_s += (t1 - t0).as_secs_f64();
            let s = match loaded {
                Ok(s) => s,
                Err(e) => {
                    report(slot, Outcome::Failed(e.to_string()));
                    continue;
                }
            };
            let center = match cfg.center_source(&s.positives) {
                Ok(c) => c,
                Err(e) => {
                    report(slot, Outcome::Failed(format!("{}: {e}", s.id)));
                    continue;
                }
            };
            let bg = if cfg.use_backgrounds { s.background.as_deref() } else { None };
            let frame = match prepare_input(&s.image, s.depth.as_ref(), input, bg, center, prep_threads) {
                Ok(f) => f,
                Err(e) => {
                    report(slot, Outcome::Failed(format!("{}: {e}", s.id)));
                    continue;
                }
            };
            let labels = if needs_labels { s.positives.iter().map(|r| frame.transform.rect_to_frame(r)).collect() } else { Vec::new() };
            let swarm = Swarm::new(cfg.pso.clone(), frame.prior, frame_seed(cfg.seed, &s.id));
            let prep = t1.elapsed();
            t.preprocess_s += prep.as_secs_f64();
            set.push(Job { slot, sample: s, transform: frame.transform, prep: t1 - t0 + prep }, frame.image, labels, swarm);
        }
        if set.is_empty() {
            break;
        }
        match set.step(scorer) {
            Ok(done) => {
                for mut f in done {
                    if cfg.refine_steps > 0 {
                        f.result.refine_with(|g| scorer.refine(&f.image, g, cfg.refine_steps));
                    }
                    let t0 = Instant::now();
                    let det = Detection::from_swarm(&f.result, &f.job.transform);
                    t.pso_s += t0.elapsed().as_secs_f64();
                    let c =
                        SwarmCounts { iterations: det.iterations, evaluations: det.evaluations, ms: (f.job.prep + f.latency).as_secs_f64() * 1e3 };
                    // Judging and drawing are not the detector's time.
                    report(f.job.slot, Outcome::Done(f.job.sample, det.grasps, c));
                }
            }
            Err((e, jobs)) => {
                for j in jobs {
                    report(j.slot, Outcome::Failed(format!("{}: {e}", j.sample.id)));
                }
            }
        }
    }
    let s = scorer.stage_times();
    t.cut_s = s.cut_s;
    t.forward_s = s.forward_s;
    t.pso_s += set.pso_time().as_secs_f64();
    t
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
        let p: PredictionLine =
            serde_json::from_str(line).with_context(|| format!("{at}: not a prediction line {{\"image\", \"grasps\": [{{x, y, theta, w, h}}]}}"))?;
        let sample = ds.get(&p.image).with_context(|| format!("{at}: image {:?} is not in dataset {}", p.image, ds.root.display()))?;
        let positives = match grasp_data::rect_file::read_rectangles(&sample.positives) {
            Ok(r) => r,
            Err(e) => {
                skipped.push(Skipped { image: p.image.clone(), error: e.to_string() });
                continue;
            }
        };
        let grasps: Vec<Detected> =
            p.grasps.iter().map(|g| Detected { x: g.x, y: g.y, theta: g.theta, w: g.w, h: g.h, score: g.score.unwrap_or(f32::NAN) }).collect();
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

/// An image's id from its file name (extension optional): the name of its Cornell sample
/// (`pcd0100r.png` -> `pcd0100`), else the stem. The swarm's seed comes from it, so every
/// front end that names a frame after its file (`detect`, a live cell) gives the same grasps.
pub fn image_id(name: &str) -> String {
    let stem = std::path::Path::new(name).file_stem().map_or_else(|| name.to_string(), |s| s.to_string_lossy().to_string());
    stem.strip_suffix('r').filter(|s| s.starts_with("pcd")).unwrap_or(&stem).to_string()
}

/// One image held in memory (and its depth, for models that read it), searched as
/// `grasp detect` searches a file whose id is `id` (no labels, no background).
pub fn detect_one(
    id: &str,
    image: grasp_core::RgbImage,
    depth: Option<grasp_core::DepthMap>,
    cfg: &DetectorConfig,
    scorers: &Scorers,
) -> Result<ImageRun> {
    let sample = LoadedSample { id: id.to_string(), image, positives: Vec::new(), negatives: Vec::new(), background: None, depth };
    run_image(&sample, cfg, scorers)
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
        let id = image_id(&path.to_string_lossy());
        let labels_file = path.with_file_name(format!("{id}cpos.txt"));
        let positives = if labels_file.is_file() { grasp_data::rect_file::read_rectangles(&labels_file)? } else { Vec::new() };
        if scorers.needs_labels() && positives.is_empty() {
            anyhow::bail!("{}: the oracle scorer needs labels ({} not found or empty)", path.display(), labels_file.display());
        }
        let depth = if scorers.input().needs_depth() {
            let p = path.with_file_name(format!("{id}d.tiff"));
            Some(grasp_data::depth::read_depth(&p).with_context(|| format!("{}: the model reads depth, expected {}", path.display(), p.display()))?)
        } else {
            None
        };
        let sample = LoadedSample { id: id.clone(), image, positives, negatives: Vec::new(), background: None, depth };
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

//! `grasp up` (start and supervise a local cell) and `grasp run` (one batch job through a
//! cell, starting one for the job when none is up).

use crate::cell::{Cell, cell_config};
use crate::config::DetectorFlags;
use crate::defaults;
use crate::progress::bar;
use crate::report::{EvalReport, PerImage, Skipped};
use anyhow::{Context, Result, bail};
use grasp_core::outcome::{FrameOutcome, RunSummary};
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{JobHeader, ResultHeader, result_kind};
use grasp_wire::{Iceoryx, Receiver, Sender, Transport, topics};
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

#[derive(Debug, clap::Args)]
pub struct UpArgs {
    /// Cell config (see configs/local.toml); built-in defaults without it.
    #[arg(long, value_name = "FILE")]
    pub config: Option<PathBuf>,
    /// Scorer processes (overrides the config's `scorers`).
    #[arg(long, value_name = "N")]
    pub scorers: Option<usize>,
    /// Cell name (overrides the config's `cell`).
    #[arg(long)]
    pub cell: Option<String>,
    /// Checkpoint for the scorers (overrides the config's `model`; default: the shipped model).
    #[arg(long, value_name = "FILE")]
    pub model: Option<PathBuf>,
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub cell: UpArgs,
    /// Cornell-layout folder or plain folder of PNGs (default: ../shared/datasets/cornell-sample).
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// Run directory for candidates.parquet, results.parquet and run.json (default: runs/<run name>).
    #[arg(long, value_name = "RUN_DIR")]
    pub out: Option<PathBuf>,
    /// Write the report (the keys of `grasp eval --json`, plus run_dir) here.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Detector TOML (see configs/grasp.toml); built-in defaults without it.
    #[arg(long = "detector-config", value_name = "FILE")]
    pub detector_config: Option<PathBuf>,
    #[command(flatten)]
    pub flags: DetectorFlags,
    /// Replay at this many frames per second (default: as fast as the pipeline accepts).
    #[arg(long, value_name = "HZ", default_value_t = 0.0)]
    pub rate: f64,
    /// Skip candidates.parquet (results only).
    #[arg(long = "no-candidates")]
    pub no_candidates: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

fn model_path(a: &UpArgs, cfg_model: &Path) -> Result<PathBuf> {
    let m = match &a.model {
        Some(m) => m.clone(),
        None if !cfg_model.as_os_str().is_empty() => cfg_model.to_path_buf(),
        None => defaults::default_model().with_context(|| format!("no model configured and the shipped {} is missing", defaults::DEFAULT_MODEL))?,
    };
    if !m.is_file() {
        bail!("model {} not found", m.display());
    }
    Ok(m)
}

fn model_fingerprint(path: &Path) -> Result<String> {
    let bytes = std::fs::read(path).with_context(|| format!("cannot read model {}", path.display()))?;
    Ok(format!("{:016x}", grasp_core::rng::fnv1a64(&bytes)))
}

/// `grasp up`: runs until SIGINT/SIGTERM, or until a process dies that the policy does not
/// restart.
pub fn up(a: UpArgs) -> Result<()> {
    let cfg = cell_config(a.config.as_deref(), a.cell.as_deref(), a.scorers)?;
    let model = std::fs::canonicalize(model_path(&a, &cfg.model)?)?;
    let name = cfg.cell.clone();
    let mut cell = Cell::start(cfg, a.config.clone(), model.clone(), None)?;
    // The launcher's own node (joined after the start-up clean-up, which needs the cell empty):
    // it is how SIGINT/SIGTERM reach this loop.
    let t = Iceoryx::join(&name, &format!("grasp-up/{}", std::process::id()))?;
    cell.wait_ready(Duration::from_secs(120))?;
    let pids: Vec<String> = cell.scorer_pids().iter().map(|(id, pid)| format!("{id}={pid}")).collect();
    eprintln!("cell {name} up: {} scorer(s) [{}], model {}; Ctrl-C stops it", cell.cfg.scorers, pids.join(" "), model.display());
    loop {
        cell.supervise()?;
        if t.wait(Duration::from_millis(50)).is_err() {
            eprintln!("cell {name}: stopping");
            // Our node goes first, so the stop's clean-up finds the cell empty.
            drop(t);
            cell.stop();
            eprintln!("cell {name}: stopped");
            return Ok(());
        }
    }
}

fn revision() -> String {
    option_env!("GRASP_REVISION").unwrap_or("unknown").to_string()
}

/// `grasp run`.
pub fn run(a: RunArgs) -> Result<()> {
    let cfg = cell_config(a.cell.config.as_deref(), a.cell.cell.as_deref(), a.cell.scorers)?;
    let detector = a.flags.resolve(a.detector_config.as_deref())?;
    let model = model_path(&a.cell, &cfg.model)?;
    let source = defaults::dataset_or_default(a.dataset.clone())?;
    let source = std::fs::canonicalize(&source).with_context(|| format!("dataset {} not found", source.display()))?;
    let unix = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH)?;
    let run_id = (unix.as_nanos() as u64) ^ (u64::from(std::process::id()) << 40);
    let name = format!("run-{}-{:04x}", unix.as_secs(), run_id & 0xffff);
    let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(&name));
    std::fs::create_dir_all(&out).with_context(|| format!("cannot create run directory {}", out.display()))?;
    let out = std::fs::canonicalize(&out)?;
    // A stale summary must never be mistaken for this run's.
    let _ = std::fs::remove_file(out.join(grasp_store::SUMMARY_FILE));

    let up = Iceoryx::live_nodes(&cfg.cell)?.iter().any(|p| p.name == topics::ORCHESTRATOR_NODE);
    let mut cell = if up {
        eprintln!("using the running cell {:?} (its scorers and model)", cfg.cell);
        None
    } else {
        let mut c = Cell::start(cfg.clone(), a.cell.config.clone(), std::fs::canonicalize(&model)?, Some(out.join("cell.log")))?;
        c.wait_ready(Duration::from_secs(120))?;
        Some(c)
    };
    // Joined after a cell we start has cleaned up (that needs the cell empty).
    let t = Iceoryx::join(&cfg.cell, &format!("grasp-run/{}", std::process::id()))?;
    let mut results = t.receiver::<ResultHeader>(topics::RESULTS, topics::RESULTS_QOS)?;
    let mut jobs = t.sender::<JobHeader>(topics::JOBS, topics::JOBS_QOS)?;
    let job = JobSpec {
        run: run_id,
        name: name.clone(),
        source: source.display().to_string(),
        rate_hz: a.rate,
        camera: 0,
        out_dir: out.display().to_string(),
        detector: detector.clone(),
        model: model.display().to_string(),
        model_fingerprint: model_fingerprint(&model)?,
        revision: revision(),
        log_candidates: !a.no_candidates,
    };
    // Ingest, preprocess and the orchestrator must all hold the job before frames flow.
    let start = Instant::now();
    while jobs.receivers() < 3 {
        if let Some(c) = cell.as_mut() {
            c.supervise()?;
        }
        if start.elapsed() > Duration::from_secs(60) {
            bail!("cell {:?}: ingest, preprocess and orchestrator did not all connect within 60 s", cfg.cell);
        }
        if t.wait(Duration::from_millis(5)).is_err() {
            bail!("interrupted");
        }
    }
    let payload = serde_json::to_vec(&job)?;
    if jobs.send_bytes(&JobHeader { run: run_id }, &payload)? < 3 {
        bail!("cell {:?}: the job did not reach every stage", cfg.cell);
    }
    let total = grasp_data::frame_source::frames_in(&source).map(|f| f.len() as u64).unwrap_or(0);
    let pb = bar(total, "run", a.quiet);
    let mut outcomes: Vec<FrameOutcome> = Vec::new();
    let summary_path = out.join(grasp_store::SUMMARY_FILE);
    // Once run.json exists every frame result has been delivered here; drain, then stop.
    let mut ending = false;
    let summary: RunSummary = loop {
        let msg = results.recv(|h, p| (h.kind, h.run, p.to_vec()))?;
        match msg {
            Some((kind, run, p)) if run == run_id => match kind {
                result_kind::FRAME => {
                    let o: FrameOutcome = serde_json::from_slice(&p)?;
                    pb.set_message(o.image.clone());
                    if let Some(e) = &o.error {
                        pb.suspend(|| eprintln!("warning: {} ({}): {e}", o.image, o.path));
                    }
                    outcomes.push(o);
                    pb.inc(1);
                }
                _ => break serde_json::from_slice(&p)?,
            },
            Some(_) => {}
            None => {
                if let Some(c) = cell.as_mut() {
                    c.supervise()?;
                }
                // The DONE message is best effort; the summary on disk is the word that the run
                // ended (the orchestrator writes it after sending every frame result).
                if ending {
                    break serde_json::from_str(&std::fs::read_to_string(&summary_path)?)?;
                }
                if summary_path.is_file() {
                    ending = true;
                    continue;
                }
                if t.wait(Duration::from_millis(2)).is_err() {
                    bail!("interrupted; the run's files so far are in {}", out.display());
                }
            }
        }
    };
    pb.finish_and_clear();
    drop((results, jobs, t));
    if let Some(mut c) = cell.take() {
        c.stop();
    }
    if let Some(e) = &summary.error {
        bail!("run {} failed: {e}", summary.name);
    }
    // Outcomes that were not received (results are best effort) come from results.parquet.
    if (outcomes.len() as u64) < summary.frames {
        bail!("received {} of {} frame results; read {} for all of them", outcomes.len(), summary.frames, out.join(grasp_store::RESULTS_FILE).display());
    }
    let report = report_of(&source, &model, &summary, outcomes, &detector)?;
    print!("{}", report.table());
    eprintln!(
        "run {}: {} frames, {} scorer(s) seen, {} lost, {} batches resent; ms per image is ingest-to-result latency; files in {}",
        summary.name,
        summary.frames,
        summary.scorers_seen.len(),
        summary.scorers_lost.len(),
        summary.batches_resent,
        out.display()
    );
    if let Some(p) = &a.json {
        let doc = RunReport { report, run_dir: out.display().to_string() };
        if let Some(d) = p.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(d)?;
        }
        std::fs::write(p, serde_json::to_string_pretty(&doc)? + "\n").with_context(|| format!("cannot write {}", p.display()))?;
    }
    Ok(())
}

/// `grasp eval`'s report, plus where the run's files are.
#[derive(serde::Serialize)]
struct RunReport {
    #[serde(flatten)]
    report: EvalReport,
    run_dir: String,
}

/// The same report `grasp eval` makes, from the run's frame outcomes (in frame order).
fn report_of(source: &Path, model: &Path, s: &RunSummary, mut outcomes: Vec<FrameOutcome>, det: &grasp_core::config::DetectorConfig) -> Result<EvalReport> {
    outcomes.sort_by_key(|o| o.seq);
    let mut rows = Vec::new();
    let mut skipped = Vec::new();
    for o in outcomes {
        match (o.error, o.verdict) {
            (Some(e), _) => skipped.push(Skipped { image: o.image, error: e }),
            (None, Some(v)) => rows.push(PerImage::new(o.image, v, o.grasps, Some(o.latency_ms), Some(o.evaluations), Some(o.iterations))),
            // No labels (a plain image folder): nothing to judge; it still counts as done.
            (None, None) => {}
        }
    }
    Ok(EvalReport::new(source.display().to_string(), format!("model:{}", model.display()), det.pso.top_k, rows, skipped, Some(s.wall_s), Some(serde_json::to_value(det)?)))
}

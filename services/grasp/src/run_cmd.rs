//! `grasp up` (start and supervise a local cell) and `grasp run` (one batch job through a
//! cell, starting one for the job when none is up).

use crate::config::DetectorFlags;
use crate::defaults;
use crate::progress::RunBar;
use crate::report::EvalReport;
use anyhow::{Context, Result, bail};
use grasp_cell::{CameraArgs, Cell, JobOptions, JobSetup, Role, cell_config, new_run_name, resume};
use grasp_wire::job::JobSpec;
use std::path::{Path, PathBuf};
use std::time::Duration;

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

/// `grasp up`'s flags.
#[derive(Debug, clap::Args)]
pub struct UpCmd {
    #[command(flatten)]
    pub cell: UpArgs,
    /// The part of the cell this host runs: all (one host), head (router, ingest, preprocess,
    /// orchestrator, and --scorers N, 0 allowed), scorers (N scorers joining the head) or
    /// camera (a camera-ingest joining the head).
    #[arg(long, value_enum, default_value = "all")]
    pub role: Role,
    /// The camera id of this host's camera-ingest (0, the head's, by default); jobs name the
    /// cameras they want (`grasp run --cameras 1,2`).
    #[arg(long, value_name = "ID")]
    pub camera: Option<u32>,
    /// Folder this host's camera replays, instead of each job's dataset.
    #[arg(long, value_name = "DIR")]
    pub source: Option<PathBuf>,
}

/// Flags of every command that submits jobs to a cell (run, sweep).
#[derive(Debug, clap::Args)]
pub struct JobArgs {
    #[command(flatten)]
    pub cell: UpArgs,
    /// Cornell-layout folder or plain folder of PNGs (default: ../shared/datasets/cornell-sample).
    #[arg(long, value_name = "DIR")]
    pub dataset: Option<PathBuf>,
    /// Detector TOML (see configs/grasp.toml); built-in defaults without it.
    #[arg(long = "detector-config", value_name = "FILE")]
    pub detector_config: Option<PathBuf>,
    /// Skip the candidates table (results only).
    #[arg(long = "no-candidates")]
    pub no_candidates: bool,
    /// Give up when the cell has had no scorer for this many seconds (its frames would wait
    /// forever otherwise).
    #[arg(long = "no-scorer-timeout", value_name = "SECS", default_value_t = 30.0)]
    pub no_scorer_timeout: f64,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Cameras whose frames make up the run (camera hosts started with `grasp up --role camera
    /// --camera ID`, each replaying its own folder or the dataset); default: camera 0, the head's.
    #[arg(long, value_name = "IDS", value_delimiter = ',')]
    pub cameras: Vec<u32>,
}

#[derive(Debug, clap::Args)]
pub struct RunArgs {
    #[command(flatten)]
    pub job: JobArgs,
    #[command(flatten)]
    pub flags: DetectorFlags,
    /// Run directory for the candidates*.parquet and results*.parquet parts, job.json and
    /// run.json (default: runs/<run name>).
    #[arg(long, value_name = "RUN_DIR", conflicts_with = "resume")]
    pub out: Option<PathBuf>,
    /// Continue the run in RUN_DIR whose orchestrator or cell died: same dataset, model,
    /// detector config and seed (from RUN_DIR/job.json); frames already in its results are not
    /// searched again.
    #[arg(long, value_name = "RUN_DIR")]
    pub resume: Option<PathBuf>,
    /// Write the report (the keys of `grasp eval --json`, plus run_dir) here.
    #[arg(long, value_name = "OUT")]
    pub json: Option<PathBuf>,
    /// Replay at this many frames per second (default: as fast as the pipeline accepts).
    #[arg(long, value_name = "HZ", default_value_t = 0.0)]
    pub rate: f64,
    /// Live mode: the cameras run at --rate whatever the cell's pace, keeping only the newest
    /// waiting frame; frames replaced while waiting are dropped and counted (run.json
    /// `frames_dropped`). Without it every frame is searched (batch mode).
    #[arg(long, requires = "rate")]
    pub live: bool,
}

impl JobArgs {
    /// The jobs' setup, with the detector from --detector-config (or the defaults) and `flags`.
    pub fn resolve(&self, flags: &DetectorFlags) -> Result<JobSetup> {
        self.resolve_with(flags, None)
    }

    /// As [`JobArgs::resolve`], but dataset, model, detector and candidate logging from `earlier`
    /// (the job of a run being resumed) instead of the flags.
    pub fn resolve_with(&self, flags: &DetectorFlags, earlier: Option<&JobSpec>) -> Result<JobSetup> {
        let cfg = cell_config(self.cell.config.as_deref(), self.cell.cell.as_deref(), self.cell.scorers)?;
        let (detector, model, source) = match earlier {
            Some(j) => (j.detector.clone(), PathBuf::from(&j.model), PathBuf::from(&j.source)),
            None => (
                flags.resolve(self.detector_config.as_deref())?,
                model_path(&self.cell, &cfg.model)?,
                defaults::dataset_or_default(self.dataset.clone())?,
            ),
        };
        let options = JobOptions {
            log_candidates: earlier.map_or(!self.no_candidates, |j| j.log_candidates),
            no_scorer_timeout: Duration::from_secs_f64(self.no_scorer_timeout.max(0.1)),
            quiet: self.quiet,
            cameras: self.cameras.clone(),
            revision: crate::defaults::REVISION.to_string(),
        };
        JobSetup::new(cfg, self.cell.config.clone(), detector, model, &source, options)
    }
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

/// `grasp up`: runs until SIGINT/SIGTERM, or until a process dies that the policy does not
/// restart.
pub fn up(cmd: UpCmd) -> Result<()> {
    let a = &cmd.cell;
    let cfg = cell_config(a.config.as_deref(), a.cell.as_deref(), a.scorers)?;
    let model = std::fs::canonicalize(model_path(a, &cfg.model)?)?;
    let name = cfg.cell.clone();
    if let Some(dir) = &cmd.source
        && !dir.is_dir()
    {
        bail!("--source {}: not a folder", dir.display());
    }
    let source = cmd.source.as_deref().map(std::fs::canonicalize).transpose()?;
    let camera = CameraArgs { id: cmd.camera, source };
    let mut cell = Cell::start_role(cfg, cmd.role, camera, a.config.clone(), model.clone(), None)?;
    cell.wait_ready(Duration::from_secs(120))?;
    let pids: Vec<String> = cell.scorer_pids().iter().map(|(id, pid)| format!("{id}={pid}")).collect();
    eprintln!("cell {name} up ({:?} role): {} scorer(s) [{}], model {}; Ctrl-C stops it", cmd.role, pids.len(), pids.join(" "), model.display());
    cell.supervise_until_interrupted()?;
    eprintln!("cell {name}: stopped");
    Ok(())
}

/// `grasp run`.
pub fn run(a: RunArgs) -> Result<()> {
    let (setup, job, out) = match &a.resume {
        Some(dir) => {
            let (dir, earlier) = resume::earlier_job(dir)?;
            let setup = a.job.resolve_with(&a.flags, Some(&earlier))?;
            let job = resume::resumed_job(&dir, earlier, &setup.model_fingerprint)?;
            if !setup.options.quiet {
                eprintln!("resuming {}: {} frame(s) already done", dir.display(), job.skip_frames.len());
            }
            (setup, job, dir)
        }
        None => {
            let setup = a.job.resolve(&a.flags)?;
            let (run_id, name) = new_run_name("run")?;
            let out = a.out.clone().unwrap_or_else(|| PathBuf::from("runs").join(&name));
            std::fs::create_dir_all(&out).with_context(|| format!("cannot create run directory {}", out.display()))?;
            let out = std::fs::canonicalize(&out)?;
            if a.live && a.rate <= 0.0 {
                bail!("--live needs --rate HZ > 0: the cameras' frame rate");
            }
            let mut job = setup.job(run_id, name, &out, setup.detector.clone(), a.rate);
            job.live = a.live;
            (setup, job, out)
        }
    };
    let mut session = setup.open_session(&out.join("cell.log"))?;
    let outcome = session.run_job(&job, &RunBar::new(setup.frames.saturating_sub(job.skip_frames.len() as u64), setup.options.quiet));
    session.close();
    // Every frame's outcome, the earlier attempts' ones (a resumed run) read from its files.
    let (summary, outcomes) = outcome?;
    let report = setup.report(&summary, outcomes, &setup.detector)?;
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
            std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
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

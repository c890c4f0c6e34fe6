//! What the jobs of one client command share (`grasp run`'s one job, `grasp sweep`'s waves):
//! the cell, dataset, model and detector, resolved and the model fingerprinted once.

use crate::session::Session;
use anyhow::{Context, Result};
use grasp_cell_config::CellConfig;
use grasp_core::config::DetectorConfig;
use grasp_core::outcome::{FrameOutcome, RunSummary};
use grasp_eval::report::EvalReport;
use grasp_wire::job::JobSpec;
use std::path::{Path, PathBuf};
use std::time::Duration;

/// How the jobs are followed and what they log, as the client's flags give them.
#[derive(Debug, Clone)]
pub struct JobOptions {
    /// Write the candidates table (not only the results).
    pub log_candidates: bool,
    /// A run gives up when the cell has had no scorer this long.
    pub no_scorer_timeout: Duration,
    pub quiet: bool,
    /// The cameras whose frames make up each run (empty: camera 0, the head's).
    pub cameras: Vec<u32>,
    /// The client build's git revision, recorded in every run's job and Parquet footers.
    pub revision: String,
}

pub struct JobSetup {
    pub cfg: CellConfig,
    /// The config file the cell is started from when none is up (its processes read it).
    pub config_path: Option<PathBuf>,
    pub detector: DetectorConfig,
    pub model: PathBuf,
    pub source: PathBuf,
    /// FNV-1a of the model file: a resumed run must find the same model.
    pub model_fingerprint: String,
    input: grasp_core::InputChannels,
    pub options: JobOptions,
    /// Frames in the source (listed once), for the progress bars.
    pub frames: u64,
}

impl JobSetup {
    /// The setup for jobs of `detector` and `model` over the dataset `source`; reads the model
    /// once, for its fingerprint and the input channels it reads.
    pub fn new(
        cfg: CellConfig,
        config_path: Option<PathBuf>,
        detector: DetectorConfig,
        model: PathBuf,
        source: &Path,
        options: JobOptions,
    ) -> Result<JobSetup> {
        let source = std::fs::canonicalize(source).with_context(|| format!("dataset {} not found", source.display()))?;
        let bytes = std::fs::read(&model).with_context(|| format!("cannot read model {}", model.display()))?;
        let model_fingerprint = format!("{:016x}", grasp_core::rng::fnv1a64(&bytes));
        let input = grasp_model::checkpoint::meta_of(&bytes, &model)?.spec.input;
        let frames = grasp_data::frame_source::frames_in(&source).map_or(0, |f| f.len() as u64);
        Ok(JobSetup { cfg, config_path, detector, model, source, model_fingerprint, input, options, frames })
    }

    /// A session with the cell (started for it when none is up, logging into `log`).
    pub fn open_session(&self, log: &Path) -> Result<Session> {
        let mut s = Session::open(&self.cfg, self.config_path.clone(), &self.model, log)?;
        s.no_scorer_timeout = self.options.no_scorer_timeout;
        Ok(s)
    }

    /// The job for one run of `detector` into `out`.
    pub fn job(&self, run: u64, name: String, out: &Path, detector: DetectorConfig, rate_hz: f64) -> JobSpec {
        let cameras = &self.options.cameras;
        JobSpec {
            run,
            name,
            source: self.source.display().to_string(),
            rate_hz,
            camera: cameras.first().copied().unwrap_or(0),
            cameras: cameras.clone(),
            out_dir: out.display().to_string(),
            detector,
            model: self.model.display().to_string(),
            model_fingerprint: self.model_fingerprint.clone(),
            input: self.input,
            revision: self.options.revision.clone(),
            log_candidates: self.options.log_candidates,
            live: false,
            resume: false,
            skip_frames: Vec::new(),
            trials: Vec::new(),
            share_scores: false,
        }
    }

    /// The same report `grasp eval` makes, from a run's frame outcomes (in frame order).
    pub fn report(&self, s: &RunSummary, outcomes: Vec<FrameOutcome>, det: &DetectorConfig) -> Result<EvalReport> {
        EvalReport::of_run(self.source.display().to_string(), &self.model, s, outcomes, det)
    }
}

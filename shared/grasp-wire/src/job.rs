//! The job a run submits (JSON payload of the jobs topic, once per run). Frame outcomes and run
//! summaries travel as JSON of `grasp_core::outcome` types.

use grasp_core::config::DetectorConfig;
use serde::{Deserialize, Serialize};

/// One batch job through a cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct JobSpec {
    pub run: u64,
    /// Human-readable run name (the run directory's name).
    pub name: String,
    /// Cornell-layout dataset folder, or a plain folder of images.
    pub source: String,
    /// Frames per second to replay at; 0 replays as fast as downstream accepts.
    pub rate_hz: f64,
    /// The camera of a one-camera run (the camera-ingest that replays `source`).
    pub camera: u32,
    /// Cameras whose frames make up the run; empty: just `camera`. Each camera-ingest with one
    /// of these ids replays its own source (or `source`), and the run ends when all have.
    #[serde(default)]
    pub cameras: Vec<u32>,
    /// Where the run's Parquet files go (created by the orchestrator).
    pub out_dir: String,
    pub detector: DetectorConfig,
    /// Checkpoint the cell's scorers must be running (hex fingerprint); batches scored by
    /// another model fail the run.
    pub model: String,
    pub model_fingerprint: String,
    /// What the model reads: RG-D models need camera-ingest to send depth and preprocess to
    /// put it in place of blue.
    #[serde(default)]
    pub input: grasp_core::InputChannels,
    pub revision: String,
    /// Write every scored particle to the candidates table.
    pub log_candidates: bool,
    /// Live mode: cameras run at `rate_hz` whatever the cell's pace, keeping only the newest
    /// frame that waits for room and counting the ones it replaced as dropped. Off: batch
    /// mode, every frame goes through, paced by back-pressure.
    #[serde(default)]
    pub live: bool,
    /// Continue the run in `out_dir` (`grasp run --resume`): its parts stay, new ones follow.
    #[serde(default)]
    pub resume: bool,
    /// Frames (keys, see [`frame_key`]) whose results are already on disk: camera-ingest
    /// does not send them.
    #[serde(default)]
    pub skip_frames: Vec<u64>,
    /// Several runs over the job's frames at once (a sweep's trials in flight together), each
    /// with its own id, name, directory and PSO settings. The frames are read, prepared and sent
    /// to each scorer once for all of them. Empty: the job is the one run `run`, `out_dir`,
    /// `detector`.
    #[serde(default)]
    pub trials: Vec<TrialRun>,
    /// A batch identical to one already scored for the same frame (trials with the same seed
    /// and swarm size start from the same swarm) takes its scores instead of being scored again.
    #[serde(default)]
    pub share_scores: bool,
}

/// One run of a job with several (see [`JobSpec::trials`]).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrialRun {
    pub run: u64,
    pub name: String,
    pub out_dir: String,
    /// Its detector: the job's, with other PSO settings (the frames are prepared once, so
    /// everything but `pso` must equal the job's).
    pub detector: DetectorConfig,
}

impl JobSpec {
    /// The runs this job makes, each as a one-run job (what its job.json records): the job
    /// itself, or one per trial.
    pub fn runs(&self) -> Vec<JobSpec> {
        if self.trials.is_empty() {
            return vec![self.clone()];
        }
        self.trials
            .iter()
            .map(|t| JobSpec {
                run: t.run,
                name: t.name.clone(),
                out_dir: t.out_dir.clone(),
                detector: t.detector.clone(),
                trials: Vec::new(),
                ..self.clone()
            })
            .collect()
    }

    /// The cameras whose frames make up the run.
    pub fn cameras(&self) -> Vec<u32> {
        if self.cameras.is_empty() { vec![self.camera] } else { self.cameras.clone() }
    }
}

/// A frame's key in its run (the `seq` of its messages and results): camera in the high bits,
/// the frame's position in that camera's replay in the low 40. Camera 0's keys are plain
/// positions, so a one-camera run is numbered as it always was.
pub fn frame_key(camera: u32, position: u64) -> u64 {
    (u64::from(camera) << 40) | (position & ((1 << 40) - 1))
}

/// The camera of a frame key.
pub fn key_camera(key: u64) -> u32 {
    (key >> 40) as u32
}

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
    pub camera: u32,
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
    /// Continue the run in `out_dir` (`grasp run --resume`): its parts stay, new ones follow.
    #[serde(default)]
    pub resume: bool,
    /// Frames (seq) whose results are already on disk: camera-ingest does not send them.
    #[serde(default)]
    pub skip_frames: Vec<u64>,
}

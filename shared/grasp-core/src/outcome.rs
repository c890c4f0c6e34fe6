//! What a run reports: each frame's outcome and the run's summary. Plain data shared by the
//! orchestrator (which produces it), the run store (which writes it) and `grasp run`.

use crate::config::DetectorConfig;
use crate::detect::Detected;
use crate::metric::ImageVerdict;
use serde::{Deserialize, Serialize};

/// The rectangle metric's verdict, with NaN written as null.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    pub top1: bool,
    pub topk: bool,
    pub top1_iou20: bool,
    pub topk_iou20: bool,
    pub best_iou: f64,
    pub best_angle_err_deg: Option<f64>,
    pub ious: Vec<f64>,
}

impl From<ImageVerdict> for Verdict {
    fn from(v: ImageVerdict) -> Self {
        Verdict {
            top1: v.top1,
            topk: v.topk,
            top1_iou20: v.top1_iou20,
            topk_iou20: v.topk_iou20,
            best_iou: v.best_iou,
            best_angle_err_deg: Some(v.best_angle_err_deg).filter(|a| a.is_finite()),
            ious: v.ious,
        }
    }
}

/// What happened to one frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FrameOutcome {
    pub seq: u64,
    pub image: String,
    pub path: String,
    pub camera: u32,
    /// Best first, original pixels; empty when the frame failed.
    pub grasps: Vec<Detected>,
    pub iterations: usize,
    pub evaluations: usize,
    pub converged: bool,
    /// Ingest to result.
    pub latency_ms: f64,
    /// Preprocessing plus the scorers' time on this frame's batches: what the frame cost
    /// without queueing.
    pub compute_ms: f64,
    /// Present when the frame had labels.
    pub verdict: Option<Verdict>,
    /// Why the frame produced no grasps (unreadable image, preprocessing failure).
    pub error: Option<String>,
}

/// The run's summary: written as run.json beside the Parquet files and sent to `grasp run`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RunSummary {
    pub run: u64,
    pub name: String,
    pub out_dir: String,
    pub source: String,
    pub frames: u64,
    /// Frames whose results were already on disk when this attempt started (`--resume`).
    #[serde(default)]
    pub frames_resumed: u64,
    pub frames_ok: u64,
    pub frames_failed: Vec<FailedFrame>,
    /// Frames whose rows (results and every candidate) are on disk, earlier attempts' too.
    /// Less than `frames` only when writing failed (`error` says why): `grasp run --resume`
    /// searches the rest again.
    #[serde(default)]
    pub frames_written: u64,
    /// `frames` less `frames_written`.
    #[serde(default)]
    pub frames_unwritten: u64,
    /// Frames the cameras dropped in live mode (never searched, not in `frames`).
    #[serde(default)]
    pub frames_dropped: u64,
    /// First frame in to last result out.
    pub wall_s: f64,
    pub candidate_rows: u64,
    pub candidates_bytes: u64,
    pub bytes_per_candidate: Option<f64>,
    /// Scorer processes that took part, and those lost mid-run.
    pub scorers_seen: Vec<String>,
    pub scorers_lost: Vec<String>,
    /// Batches sent again because their scorer died or had lost the frame.
    pub batches_resent: u64,
    /// Batches each scorer scored.
    pub batches_by_scorer: std::collections::BTreeMap<String, u64>,
    /// Particles whose scores this run took from an identical batch of another run of its job
    /// (a sweep's trials sharing their initial swarm) instead of a scorer.
    #[serde(default)]
    pub evaluations_shared: u64,
    pub model: String,
    pub model_fingerprint: String,
    pub revision: String,
    pub detector: DetectorConfig,
    /// Set when the run could not finish.
    pub error: Option<String>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FailedFrame {
    pub seq: u64,
    pub image: String,
    pub path: String,
    pub error: String,
}

//! Every topic of a cell, with the one [`Qos`] both of its ends ask for.

use crate::transport::Qos;

/// The prepared frame is 224 x 224 RGB8.
const PREPARED_FRAME_BYTES: usize = 224 * 224 * 3;

/// Jobs from `grasp run` to the cell (three receivers: ingest, preprocess, orchestrator).
pub const JOBS: &str = "grasp/jobs";
pub const JOBS_QOS: Qos = Qos { buffer: 8, max_senders: 4, max_receivers: 4, initial_bytes: 4096 };

/// Decoded camera frames (with background and labels when the source has them).
pub const FRAMES: &str = "grasp/frames";
pub const FRAMES_QOS: Qos = Qos { buffer: 1, max_senders: 2, max_receivers: 2, initial_bytes: 2 * 640 * 480 * 3 + 4096 };

/// Prepared frames, preprocess -> orchestrator. The one-frame buffers here and on FRAMES are
/// the pipeline's back-pressure (a full orchestrator stops preprocessing, which stops ingest)
/// and keep the queue short: buffers of 2 gave the same throughput and 0.3-0.5 s more latency
/// (`grasp bench pipeline`, see BENCHMARKS.md "The distributed pipeline").
pub const PREPARED: &str = "grasp/prepared";
pub const PREPARED_QOS: Qos = Qos { buffer: 1, max_senders: 2, max_receivers: 2, initial_bytes: PREPARED_FRAME_BYTES + 4096 };

/// Per-frame results and the end-of-run summary, orchestrator -> followers of the run.
pub const RESULTS: &str = "grasp/results";
pub const RESULTS_QOS: Qos = Qos { buffer: 256, max_senders: 2, max_receivers: 4, initial_bytes: 8192 };

/// The orchestrator's view of the cell's work, once a second, for `grasp status`. Best effort:
/// a reader with no room left misses one. Several operators may look at once.
pub const STATUS: &str = "grasp/status";
/// `grasp status` joins as `grasp-status/<pid>` while it reads; the orchestrator does not
/// count it as a member coming and going.
pub const STATUS_CLIENT_PREFIX: &str = "grasp-status/";
pub const STATUS_QOS: Qos = Qos { buffer: 2, max_senders: 2, max_receivers: 16, initial_bytes: 16384 };

/// One camera's frame results (the FRAME messages of [`RESULTS`] whose frame came from
/// `camera`), for whoever follows a single camera. Best effort: the run's files and RESULTS
/// carry everything.
pub fn camera_results(camera: u32) -> String {
    format!("grasp/results/camera/{camera}")
}

/// Work for one scorer: frames to cache, batches to score, frames to forget. The orchestrator
/// bounds what it has outstanding per scorer below `buffer`.
pub fn work(scorer: &str) -> String {
    format!("grasp/scorer/{scorer}/work")
}
pub const WORK_QOS: Qos = Qos { buffer: 256, max_senders: 1, max_receivers: 1, initial_bytes: PREPARED_FRAME_BYTES };

/// Scores back from one scorer.
pub fn scores(scorer: &str) -> String {
    format!("grasp/scorer/{scorer}/scores")
}
pub const SCORES_QOS: Qos = Qos { buffer: 256, max_senders: 1, max_receivers: 1, initial_bytes: 4096 };

/// Node names: `<role>/<id>`; scorers are found by this prefix.
pub const SCORER_NODE_PREFIX: &str = "cnn-scorer/";
pub const ORCHESTRATOR_NODE: &str = "swarm-orchestrator";
pub const PREPROCESS_NODE: &str = "preprocess";
/// Camera-ingests by camera id: a cell has one per camera.
pub const INGEST_NODE_PREFIX: &str = "camera-ingest/";

pub fn ingest_node(camera: u32) -> String {
    format!("{INGEST_NODE_PREFIX}{camera}")
}

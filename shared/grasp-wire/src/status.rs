//! What the orchestrator tells `grasp status` about the cell's work, once a second on
//! [`crate::topics::STATUS`] as JSON. The members themselves (host, pid, incarnation, when they
//! joined) come from the transport's peers, so a member that is not the orchestrator needs to
//! publish nothing.

use serde::{Deserialize, Serialize};

/// The cell's work as the orchestrator sees it.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CellStatus {
    /// When this was published, ms since the Unix epoch (the orchestrator's host's clock).
    pub at_ms: u64,
    /// When the orchestrator started.
    pub orchestrator_since_ms: u64,
    /// The job being run; `None` when the cell is idle.
    pub job: Option<JobStatus>,
    /// Jobs waiting for the running one to finish.
    pub jobs_queued: usize,
    /// Frames whose swarms are searching now.
    pub frames_in_flight: usize,
    /// Batches sent to scorers and not yet answered.
    pub batches_out: usize,
    /// Batches sent, and sent again elsewhere (their scorer died, hung or lost the frame),
    /// since the orchestrator started.
    pub batches: u64,
    pub batches_resent: u64,
    pub scorers: Vec<ScorerStatus>,
    pub cameras: Vec<CameraStatus>,
    pub membership: Membership,
}

/// The running job.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct JobStatus {
    pub job: u64,
    pub name: String,
    /// Its runs (one, or a sweep's trials).
    pub runs: usize,
    /// Frame results written, over every run of the job.
    pub frames_done: u64,
    /// Frames the job holds, over every run; `None` until every camera's last frame arrived.
    pub frames_total: Option<u64>,
}

/// One scorer that took work since the orchestrator started.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct ScorerStatus {
    pub id: String,
    /// Whether it is a member now (a scorer that left stays listed with its counts).
    pub present: bool,
    /// Batches sent to it, and its share of all batches sent.
    pub batches: u64,
    pub share: f64,
    /// Seconds it spent cutting patches and scoring them, and that time per second of the last
    /// status interval: about the cores it keeps busy.
    pub busy_s: f64,
    pub busy_cores: f64,
}

/// One camera's frames since the orchestrator started.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct CameraStatus {
    pub camera: u32,
    /// Frames that reached the swarms, and per second over the last few seconds.
    pub frames_in: u64,
    pub rate_hz: f64,
    /// Frame results, failed ones included.
    pub frames_done: u64,
    pub frames_failed: u64,
    /// Frames a live camera replaced before the cell took them.
    pub frames_dropped: u64,
}

/// Members that came and went since the orchestrator started.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Membership {
    pub joined: u64,
    pub left: u64,
    /// Joins under a name that had left before: a member restarted in place.
    pub restarts: u64,
    /// The latest changes, oldest first.
    pub recent: Vec<MemberChange>,
}

#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct MemberChange {
    pub at_ms: u64,
    pub name: String,
    pub incarnation: u64,
    pub joined: bool,
}

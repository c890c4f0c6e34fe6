//! What a run's writer is given: the run's metadata, when to write parts, and the scored
//! batches of its swarms.

use grasp_core::Grasp;
use std::time::Duration;

/// What every row of a run shares, and the run's configuration as key-value metadata.
#[derive(Debug, Clone)]
pub struct RunMeta {
    pub run: u64,
    pub w: f64,
    pub c1: f64,
    pub c2: f64,
    pub swarm_size: u32,
    /// Written into both files' footers (e.g. "grasp.config" -> the detector config as JSON).
    pub kv: Vec<(String, String)>,
}

/// One scored batch of one frame's swarm.
pub struct CandidateBatch<'a> {
    pub frame: u64,
    pub image: &'a str,
    pub camera: u32,
    pub iteration: u32,
    pub phase: &'static str,
    pub particles: &'a [Grasp],
    pub scores: &'a [f32],
    /// The particle that became the swarm's best in this batch, if one did.
    pub new_best: Option<usize>,
}

/// When buffered rows are written as parts.
#[derive(Debug, Clone, Copy)]
pub struct Flush {
    /// Candidate rows per row group; a full group is written at once.
    pub candidate_group: usize,
    /// Result rows per row group; a full group is written at once.
    pub result_group: usize,
    /// Finished frames wait at most this long before they are written.
    pub every: Duration,
}

//! What searches a live cell's frames: this process on every core ([`InProcess`]), or a batch
//! cell's scorers ([`crate::through_cell`]). The service loop hands either a decoded frame when
//! it has room and collects what finished, so both serve cameras the same way.

use crate::inbox::Arrived;
use anyhow::Result;
use grasp_core::config::DetectorConfig;
use grasp_core::detect::Detected;
use grasp_core::{DepthMap, RgbImage};
use grasp_eval::scorers::Scorers;
use std::time::{Duration, Instant};

/// What the service needs back with a frame's result.
pub struct Meta {
    /// The camera's id; empty for a detect query.
    pub camera: String,
    /// The frame as it arrived (its arrival time, its bytes for a recording).
    pub frame: Arrived,
    /// The frame's id: the swarm's seed comes from it.
    pub id: String,
    /// Frames of the camera replaced before they were served, so far.
    pub dropped: u64,
    /// The query to answer, for a detect query.
    pub reply: Option<zenoh::query::Query>,
    /// When the search was handed over.
    pub submitted: Instant,
}

/// One decoded frame to search.
pub struct Job {
    pub meta: Meta,
    pub colour: RgbImage,
    pub depth: Option<DepthMap>,
}

/// A search's result.
pub struct Found {
    pub grasps: Vec<Detected>,
    pub iterations: usize,
    pub evaluations: usize,
}

pub struct Done {
    pub meta: Meta,
    pub found: Result<Found, String>,
}

pub trait Detector {
    /// Whether it takes another frame now (a live cell holds frames back rather than queue
    /// them, so that a newer frame can replace a waiting one).
    fn has_room(&self) -> bool;
    /// Whether frames handed over are still being searched.
    fn busy(&self) -> bool;
    fn submit(&mut self, job: Job) -> Result<()>;
    /// The frames that finished; when none has and some are being searched, waits up to
    /// `wait` for one.
    fn poll(&mut self, wait: Duration) -> Result<Vec<Done>>;
    /// Ends the session's searches (a cell's run then writes its summary).
    fn finish(self: Box<Self>) -> Result<()>;
}

/// The single-image mode of `grasp detect` in this process: one frame at a time on every core,
/// its grasps bit for bit `detect`'s.
pub struct InProcess<'a> {
    cfg: &'a DetectorConfig,
    scorers: &'a Scorers,
    done: Vec<Done>,
}

impl<'a> InProcess<'a> {
    pub fn new(cfg: &'a DetectorConfig, scorers: &'a Scorers) -> Self {
        InProcess { cfg, scorers, done: Vec::new() }
    }
}

impl Detector for InProcess<'_> {
    fn has_room(&self) -> bool {
        self.done.is_empty()
    }

    fn busy(&self) -> bool {
        false
    }

    fn submit(&mut self, job: Job) -> Result<()> {
        let found = grasp_eval::engine::detect_one(&job.meta.id, job.colour, job.depth, self.cfg, self.scorers)
            .map(|r| Found { grasps: r.grasps, iterations: r.iterations, evaluations: r.evaluations })
            .map_err(|e| format!("{e:#}"));
        self.done.push(Done { meta: job.meta, found });
        Ok(())
    }

    fn poll(&mut self, _wait: Duration) -> Result<Vec<Done>> {
        Ok(std::mem::take(&mut self.done))
    }

    fn finish(self: Box<Self>) -> Result<()> {
        Ok(())
    }
}

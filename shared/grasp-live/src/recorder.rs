//! A live session's results as a run (results only, a `camera` column): offline analytics
//! read live sessions as they read batch runs.

use crate::keys::CameraNumbers;
use crate::message::GraspsMessage;
use anyhow::{Context, Result};
use grasp_core::config::DetectorConfig;
use grasp_core::outcome::FrameOutcome;
use grasp_store::{Flush, RunMeta, RunWriter};
use std::time::Duration;

/// The live session's results as a run (results only), one frame after another.
pub struct Recorder {
    writer: RunWriter,
    next: u64,
    cameras: CameraNumbers,
}

impl Recorder {
    pub fn create(dir: &std::path::Path, cfg: &DetectorConfig) -> Result<Self> {
        let p = &cfg.pso;
        let kv = vec![("grasp.detector".to_string(), serde_json::to_string(cfg)?), ("grasp.source".to_string(), "live".to_string())];
        let meta = RunMeta { run: 0, w: p.w, c1: p.c1, c2: p.c2, swarm_size: p.swarm_size as u32, kv };
        let flush = Flush { candidate_group: 65_536, result_group: 1024, every: Duration::from_secs(2) };
        let writer = RunWriter::create(dir, meta, flush, false).with_context(|| format!("cannot record the live session in {}", dir.display()))?;
        Ok(Recorder { writer, next: 0, cameras: CameraNumbers::default() })
    }

    pub fn record(&mut self, m: &GraspsMessage) {
        let camera = self.cameras.number(&m.camera);
        let o = FrameOutcome {
            seq: self.next,
            image: m.image.clone(),
            path: format!("zenoh:camera/{}", m.camera),
            camera,
            grasps: m.grasps.clone(),
            iterations: m.iterations,
            evaluations: m.evaluations,
            converged: false,
            latency_ms: m.latency_ms,
            compute_ms: m.compute_ms,
            verdict: None,
            error: m.error.clone(),
        };
        self.next += 1;
        // A failed write keeps its rows for the next one (the store's guarantee); the session
        // goes on serving and says so.
        if let Err(e) = self.writer.add_result(&o) {
            tracing::error!("recording the live session: {e}");
        }
    }

    pub fn finish(self) -> Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}

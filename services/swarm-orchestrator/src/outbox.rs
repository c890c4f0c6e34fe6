//! Results out: frame outcomes and run summaries queue here and go out on the results topic,
//! and each frame result also, best effort, on its camera's topic. Nobody listening drops them
//! (they are in the Parquet files).

use crate::metrics::Metrics;
use grasp_core::outcome::{FrameOutcome, RunSummary};
use grasp_wire::messages::{ResultHeader, result_kind};
use grasp_wire::{Sender, Transport, WireError, topics};
use std::collections::{BTreeMap, VecDeque};

pub struct Outbox<T: Transport> {
    results: T::Sender<ResultHeader>,
    /// Per-camera result topics, opened as cameras show up.
    camera_results: BTreeMap<u32, T::Sender<ResultHeader>>,
    queue: VecDeque<(ResultHeader, Vec<u8>)>,
    metrics: Metrics,
}

impl<T: Transport> Outbox<T> {
    /// Every frame result passes here, so the frame counters are counted here.
    pub fn new(t: &T, metrics: Metrics) -> Result<Self, WireError> {
        Ok(Outbox { results: t.sender(topics::RESULTS, topics::RESULTS_QOS)?, camera_results: BTreeMap::new(), queue: VecDeque::new(), metrics })
    }

    pub fn is_empty(&self) -> bool {
        self.queue.is_empty()
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// Queues one frame's outcome.
    pub fn push_frame(&mut self, run: u64, o: &FrameOutcome) {
        self.metrics.frame_result(o.camera, o.error.is_some(), o.latency_ms);
        let h = ResultHeader { kind: result_kind::FRAME, camera: o.camera, run, seq: o.seq };
        self.queue.push_back((h, serde_json::to_vec(o).unwrap_or_default()));
    }

    /// Queues a run's summary (the word that it ended).
    pub fn push_done(&mut self, s: &RunSummary) {
        let h = ResultHeader { kind: result_kind::DONE, run: s.run, seq: s.frames, ..Default::default() };
        self.queue.push_back((h, serde_json::to_vec(s).unwrap_or_default()));
    }

    /// Sends what is queued, oldest first, until the results topic is full.
    pub fn flush(&mut self, t: &T) -> Result<bool, WireError> {
        let mut sent = false;
        while let Some((h, p)) = self.queue.front() {
            if self.results.receivers() == 0 {
                self.queue.clear();
                break;
            }
            if self.results.send_bytes(h, p)? == 0 {
                break;
            }
            if h.kind == result_kind::FRAME {
                let camera = match self.camera_results.entry(h.camera) {
                    std::collections::btree_map::Entry::Occupied(e) => e.into_mut(),
                    std::collections::btree_map::Entry::Vacant(e) => e.insert(t.sender(&topics::camera_results(h.camera), topics::RESULTS_QOS)?),
                };
                if camera.receivers() > 0 && camera.send_bytes(h, p)? == 0 {
                    tracing::debug!(camera = h.camera, "a camera follower is full; its copy of a result was dropped");
                }
            }
            self.queue.pop_front();
            sent = true;
        }
        Ok(sent)
    }
}

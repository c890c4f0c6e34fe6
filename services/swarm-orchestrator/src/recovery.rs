//! Scorers that fail: a batch whose scorer died or hung is sent again elsewhere, one a scorer
//! refused is retried a bounded number of times, and a job no scorer may score fails its
//! frames instead of waiting forever.

use crate::orchestrator::{BatchOut, Orchestrator};
use grasp_wire::Transport;

/// Refused or malformed answers a frame's batches may get before the frame fails.
const MAX_REJECTIONS: u32 = 3;

impl<T: Transport> Orchestrator<T> {
    /// A job none of whose scorers may score it (all run another model) cannot finish: its
    /// frames fail with the reason instead of waiting forever.
    pub(crate) fn fail_if_unscorable(&mut self) {
        let all_excluded = !self.scorers.links.is_empty() && self.scorers.links.values().all(|l| l.excluded);
        if !all_excluded {
            return;
        }
        let Some(a) = self.active.as_mut() else { return };
        let mut finished = Vec::new();
        for r in a.runs.values_mut() {
            let msg = format!(
                "no scorer in the cell runs the job's model {} ({}); start the cell with that model or pass the cell's model to grasp run",
                r.job.model_fingerprint, r.job.model
            );
            if r.error.is_none() {
                tracing::error!(run = r.job.run, "{msg}");
                r.error = Some(msg.clone());
            }
            r.unscorable = Some(msg.clone());
            let seqs: Vec<u64> = r.slots.keys().copied().collect();
            for seq in seqs {
                let slot = r.slots.remove(&seq).expect("listed above");
                let age = slot.age_now();
                let o = r.fail_frame(seq, slot.image, slot.path, slot.camera, age, msg.clone());
                self.outbox.push_frame(r.job.run, &o);
                finished.push(seq);
            }
        }
        for seq in finished {
            self.frame_done(seq);
        }
        self.ready.clear();
    }

    /// A batch refused by a scorer, or answered with the wrong number of scores: sent again up
    /// to [`MAX_REJECTIONS`] times per frame, then the frame fails with the reason. Requeueing
    /// forever was a livelock: a scorer that always refuses kept the run from ever ending.
    pub(crate) fn reject(&mut self, f: BatchOut, reason: String) {
        let (run, seq) = (f.run, f.seq);
        let Some(r) = self.active.as_mut().and_then(|a| a.runs.get_mut(&run)) else { return };
        let Some(slot) = r.slots.get_mut(&seq) else { return };
        slot.rejected += 1;
        if slot.rejected < MAX_REJECTIONS {
            self.requeue_batch(f);
            return;
        }
        let slot = r.slots.remove(&seq).expect("looked up above");
        let age = slot.age_now();
        let o = r.fail_frame(seq, slot.image, slot.path, slot.camera, age, format!("{reason}; given up after {MAX_REJECTIONS} tries"));
        self.outbox.push_frame(run, &o);
        self.release_waiters(&f);
        self.frame_done(seq);
    }

    /// The runs waiting for `f`'s scores try again themselves.
    pub(crate) fn release_waiters(&mut self, f: &BatchOut) {
        let Some(key) = f.key else { return };
        let Some(a) = self.active.as_mut() else { return };
        let waiting = a.frames.get_mut(&f.seq).map(|fr| fr.abandon(key)).unwrap_or_default();
        for run in waiting {
            if let Some(slot) = a.runs.get_mut(&run).and_then(|r| r.slots.get_mut(&f.seq)) {
                slot.batch = None;
                self.ready.push_back((run, f.seq));
            }
        }
    }

    /// A batch that must be sent again (its scorer died, timed out or lost the frame).
    pub(crate) fn requeue_batch(&mut self, f: BatchOut) {
        self.release_waiters(&f);
        if let Some(r) = self.active.as_mut().and_then(|a| a.runs.get_mut(&f.run))
            && let Some(slot) = r.slots.get_mut(&f.seq)
        {
            slot.batch = None;
            r.resent += 1;
            self.metrics.batches_resent.inc();
            self.ready.push_back((f.run, f.seq));
        }
    }
}

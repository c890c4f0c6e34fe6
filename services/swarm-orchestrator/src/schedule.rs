//! Batches out and scores in: every ready swarm's pending batch goes to a scorer (its frame
//! first, if that scorer lacks it), scores come back and step the swarm, and a batch another
//! run of the job already scored takes those scores.

use crate::orchestrator::{BatchOut, Orchestrator, WAITING};
use crate::shared::{Lookup, batch_key};
use grasp_wire::codec::{GRASP_BYTES, get_f32s, put_grasps};
use grasp_wire::messages::{ScoresHeader, WorkHeader, score_status, work_kind};
use grasp_wire::{Receiver, Transport, WireError};
use std::collections::VecDeque;
use std::time::Instant;

impl<T: Transport> Orchestrator<T> {
    /// Sends every ready swarm's pending batch to a scorer (its frame first, if that scorer
    /// does not have it). A batch another run already scored takes those scores; one another
    /// run has out for scoring waits for it.
    pub(crate) fn dispatch(&mut self) -> Result<bool, WireError> {
        let Some(a) = self.active.as_mut() else { return Ok(false) };
        let stream = a.stream;
        let mut sent = false;
        let mut retry = VecDeque::new();
        let mut reuse = Vec::new();
        while let Some((run, seq)) = self.ready.pop_front() {
            let Some(slot) = a.runs.get_mut(&run).and_then(|r| r.slots.get_mut(&seq)) else { continue };
            if slot.batch.is_some() {
                continue;
            }
            let Some(frame) = a.frames.get_mut(&seq) else { continue };
            let particles = slot.swarm.pending().expect("frames in flight have a pending batch");
            let key = if a.share {
                let k = batch_key(particles);
                match frame.lookup(k, particles, run) {
                    Lookup::Scored(scores, busy_ns) => {
                        // Held like a batch out for scoring until the scores are delivered
                        // below, so a second entry of this swarm in the queue cannot take them
                        // again for its next batch.
                        slot.batch = Some(WAITING);
                        reuse.push((run, seq, scores, busy_ns));
                        continue;
                    }
                    Lookup::Wait => {
                        slot.batch = Some(WAITING);
                        continue;
                    }
                    Lookup::Score => Some(k),
                }
            } else {
                None
            };
            let Some(id) = self.scorers.pick((stream, seq)) else {
                retry.push_back((run, seq));
                break;
            };
            let link = self.scorers.links.get_mut(&id).expect("picked from links");
            if !link.cached.contains(&(stream, seq)) {
                let h = WorkHeader { kind: work_kind::FRAME, n: 0, run: stream, frame: seq, batch: 0, width: frame.width, height: frame.height };
                if !link.send(&h, frame.frame.len(), |b| b.copy_from_slice(&frame.frame))? {
                    retry.push_back((run, seq));
                    continue;
                }
                link.cached.insert((stream, seq));
            }
            let batch = self.next_batch;
            let h = WorkHeader { kind: work_kind::BATCH, n: particles.len() as u32, run: stream, frame: seq, batch, width: 0, height: 0 };
            if !link.send_batch(&h, particles.len() * GRASP_BYTES, |b| put_grasps(b, particles))? {
                retry.push_back((run, seq));
                continue;
            }
            self.next_batch += 1;
            self.metrics.batch_sent(&id);
            link.owed.insert(batch);
            slot.batch = Some(batch);
            self.inflight.insert(batch, BatchOut { run, seq, scorer: id, sent: Instant::now(), key });
            sent = true;
        }
        // The batches of this pass leave now, one bundle per scorer over a network.
        self.scorers.flush()?;
        retry.extend(self.ready.drain(..));
        self.ready = retry;
        for (run, seq, scores, busy_ns) in reuse {
            self.deliver(run, seq, &scores, busy_ns, true);
            sent = true;
        }
        Ok(sent)
    }

    pub(crate) fn receive_scores(&mut self) -> Result<bool, WireError> {
        let mut got = false;
        let ids: Vec<String> = self.scorers.links.keys().cloned().collect();
        for id in ids {
            loop {
                let link = self.scorers.links.get_mut(&id).expect("ids from links");
                let scores = &mut self.scores;
                let msg = link.scores.recv(|h: &ScoresHeader, p| {
                    get_f32s(p, scores);
                    *h
                })?;
                let Some(h) = msg else { break };
                got = true;
                self.on_scores(&id, &h)?;
            }
        }
        Ok(got)
    }

    pub(crate) fn on_scores(&mut self, id: &str, h: &ScoresHeader) -> Result<(), WireError> {
        if let Some(l) = self.scorers.links.get_mut(id) {
            // A late answer: the scorer is not hung after all.
            l.late.remove(&h.batch);
        }
        let Some(f) = self.inflight.remove(&h.batch) else {
            // Answer to a batch already resent elsewhere (its scorer was thought lost or hung).
            return Ok(());
        };
        self.metrics.batch_round_trip.observe(f.sent.elapsed().as_secs_f64());
        let Some(a) = self.active.as_mut() else { return Ok(()) };
        let stream = a.stream;
        let link = self.scorers.links.get_mut(id).expect("scores come from links");
        link.owed.remove(&h.batch);
        match h.status {
            score_status::OK => {}
            score_status::UNKNOWN_FRAME => {
                link.cached.remove(&(stream, f.seq));
                self.requeue_batch(f);
                return Ok(());
            }
            s => {
                tracing::error!(scorer = id, batch = h.batch, status = s, "scorer rejected a batch");
                self.reject(f, format!("scorer {id} rejected its batch (status {s})"));
                return Ok(());
            }
        }
        let Some(r) = a.runs.get_mut(&f.run) else { return Ok(()) };
        let fp = format!("{:016x}", h.model);
        if fp != r.job.model_fingerprint {
            tracing::error!(scorer = id, model = fp, expected = r.job.model_fingerprint, "scorer runs another model; excluded");
            link.excluded = true;
            self.requeue_batch(f);
            self.fail_if_unscorable();
            return Ok(());
        }
        *r.batches_by_scorer.entry(id.to_string()).or_default() += 1;
        self.metrics.scored(id, h.busy_ns);
        let scores = std::mem::take(&mut self.scores);
        // The runs that waited for this batch get the same scores.
        let mut waiting = Vec::new();
        let fits = r.slots.get(&f.seq).and_then(|s| s.swarm.pending()).is_some_and(|p| p.len() == scores.len());
        let first = r.slots.get(&f.seq).is_some_and(|s| s.swarm.evaluations() == 0);
        if let Some(key) = f.key
            && fits
            && let Some(particles) = r.slots.get(&f.seq).and_then(|s| s.swarm.pending())
            && let Some(frame) = a.frames.get_mut(&f.seq)
        {
            waiting = frame.scored(key, particles, &scores, h.busy_ns, first);
        } else if !fits {
            // Scores that do not fit fail this batch (below); the runs waiting for it must not
            // wait forever.
            self.release_waiters(&f);
        }
        self.deliver(f.run, f.seq, &scores, h.busy_ns, false);
        for run in waiting {
            if let Some(slot) = self.active.as_mut().and_then(|a| a.runs.get_mut(&run)).and_then(|r| r.slots.get_mut(&f.seq)) {
                slot.batch = None;
                self.deliver(run, f.seq, &scores, h.busy_ns, true);
            }
        }
        self.scores = scores;
        Ok(())
    }

    /// Feeds scores to one run's swarm for `seq`: its next batch is made ready, or the frame
    /// finishes. `shared`: the scores were computed for another run.
    pub(crate) fn deliver(&mut self, run: u64, seq: u64, scores: &[f32], busy_ns: u64, shared: bool) {
        let Some(r) = self.active.as_mut().and_then(|a| a.runs.get_mut(&run)) else { return };
        if shared {
            r.evaluations_shared += scores.len() as u64;
        }
        match r.submit(seq, scores, busy_ns) {
            Ok(true) => {
                if let Some(o) = r.finish_frame(seq) {
                    self.outbox.push_frame(run, &o);
                    self.frame_done(seq);
                }
            }
            Ok(false) => self.ready.push_back((run, seq)),
            Err(e) => {
                tracing::error!(seq, "bad scores: {e}; batch resent");
                let f = BatchOut { run, seq, scorer: String::new(), sent: Instant::now(), key: None };
                self.reject(f, format!("a scorer answered with bad scores: {e}"));
            }
        }
    }
}

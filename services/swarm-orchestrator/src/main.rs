//! swarm-orchestrator: one particle swarm per prepared frame, many frames in flight. Each
//! swarm iteration goes to one scorer as one batch; the PSO update runs when its scores come
//! back. Every scored particle and every result goes to the run's Parquet files; results also
//! go out on the results topic.
//!
//! Fault tolerance: scorers are found (and lost) through the transport's peer list. A batch
//! whose scorer died, or that a scorer could not score because it lacked the frame, is sent
//! again; since each swarm is seeded by (run seed, image id) and a patch's score does not
//! depend on which scorer computed it, the run's results are the same either way.

mod run;
mod scorers;

use clap::Parser;
use grasp_service::{Idle, ServiceArgs, ServiceError};
use grasp_wire::codec::{GRASP_BYTES, bytes_to_rects, get_f32s, put_grasps};
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{JobHeader, PreparedHeader, ResultHeader, ScoresHeader, WorkHeader, frame_status, result_kind, score_status, work_kind};
use grasp_wire::{Receiver, Sender, Transport, WireError, sections, topics};
use run::Run;
use scorers::Scorers;
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::{Duration, Instant};

/// Refused or malformed answers a frame's batches may get before the frame fails.
const MAX_REJECTIONS: u32 = 3;

#[derive(Parser)]
#[command(name = "swarm-orchestrator", about = "Runs the particle swarms of a grasp cell (started by `grasp up`)")]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() {
    grasp_service::main("swarm-orchestrator", run)
}

struct Orchestrator<T: Transport> {
    scorers: Scorers<T>,
    /// batch id -> (run, frame seq, scorer id, when sent)
    inflight: HashMap<u64, (u64, u64, String, Instant)>,
    /// A batch unanswered this long is sent again elsewhere (a scorer that hangs).
    batch_timeout: Duration,
    /// Frames whose next batch waits for a scorer.
    ready: VecDeque<u64>,
    next_batch: u64,
    jobs: VecDeque<JobSpec>,
    run: Option<Run>,
    results: T::Sender<ResultHeader>,
    /// Per-camera result topics, opened as cameras show up.
    camera_results: BTreeMap<u32, T::Sender<ResultHeader>>,
    outbox: VecDeque<(ResultHeader, Vec<u8>)>,
    scores: Vec<f32>,
}

fn run(args: &Args) -> Result<(), ServiceError> {
    let cfg = args.service.cell_config().map_err(ServiceError::Config)?;
    let t = grasp_transport::join(&cfg, topics::ORCHESTRATOR_NODE)?;
    let mut jobs = t.receiver::<JobHeader>(topics::JOBS, topics::JOBS_QOS)?;
    let mut prepared = t.receiver::<PreparedHeader>(topics::PREPARED, topics::PREPARED_QOS)?;
    let results = t.sender::<ResultHeader>(topics::RESULTS, topics::RESULTS_QOS)?;
    let mut o: Orchestrator<grasp_transport::AnyTransport> = Orchestrator {
        scorers: Scorers::new(),
        inflight: HashMap::new(),
        batch_timeout: Duration::from_millis(cfg.orchestrator.batch_timeout_ms),
        ready: VecDeque::new(),
        next_batch: 1,
        jobs: VecDeque::new(),
        run: None,
        results,
        camera_results: BTreeMap::new(),
        outbox: VecDeque::new(),
        scores: Vec::new(),
    };
    let mut idle = Idle::new(
        Duration::from_micros(100),
        Duration::from_micros(cfg.orchestrator.idle_sleep_us),
        Duration::from_micros(cfg.orchestrator.idle_sleep_max_us),
    );
    let mut last_refresh = Instant::now() - Duration::from_secs(1);
    tracing::info!(cell = cfg.cell, "swarm-orchestrator ready");
    loop {
        let mut worked = false;
        while let Some(job) = jobs.recv(|_, p| serde_json::from_slice::<JobSpec>(p))? {
            match job {
                Ok(j) => o.jobs.push_back(j),
                Err(e) => tracing::error!("ignoring a malformed job: {e}"),
            }
            worked = true;
        }
        if o.run.is_none()
            && let Some(j) = o.jobs.pop_front()
        {
            let present = o.scorers.links.keys().cloned().collect();
            let flush = grasp_store::Flush {
                candidate_group: cfg.orchestrator.candidate_row_group,
                result_group: cfg.orchestrator.result_row_group,
                every: Duration::from_millis(cfg.orchestrator.flush_ms),
            };
            o.run = Some(Run::start(j, flush, present));
            worked = true;
        }
        if last_refresh.elapsed() > Duration::from_millis(20) {
            o.refresh(&t)?;
            last_refresh = Instant::now();
        }
        worked |= o.receive_scores()?;
        // Take new frames while there is room; none once the run's END arrived (the next
        // run's frames wait until this run is closed).
        let room = cfg.frames_in_flight(o.scorers.usable());
        while let Some(r) = o.run.as_ref() {
            if r.total.is_some() || r.slots.len() >= room {
                break;
            }
            match prepared.recv(|h, p| o.take_prepared(h, p))? {
                Some(()) => worked = true,
                None => break,
            }
        }
        worked |= o.dispatch()?;
        // Close only once every frame result went out: run.json on disk tells `grasp run` the
        // run is over, so nothing of it may still be waiting here.
        if o.outbox.is_empty() && o.run.as_ref().is_some_and(Run::is_complete) {
            let summary = o.run.take().expect("checked").close();
            let h = ResultHeader { kind: result_kind::DONE, run: summary.run, seq: summary.frames, ..Default::default() };
            o.outbox.push_back((h, serde_json::to_vec(&summary).unwrap_or_default()));
            worked = true;
        }
        worked |= o.flush_results(&t)?;
        if worked {
            idle.worked();
        } else if idle.pause(&t).is_err() {
            return Ok(());
        }
    }
}

impl<T: Transport> Orchestrator<T> {
    fn refresh(&mut self, t: &T) -> Result<(), WireError> {
        let peers = t.peers()?;
        let change = self.scorers.refresh(t, &peers)?;
        for id in change.joined {
            tracing::info!(scorer = id, "scorer joined");
            if let Some(r) = self.run.as_mut()
                && !r.scorers_seen.contains(&id)
            {
                r.scorers_seen.push(id);
            }
        }
        for (id, owed) in change.lost {
            tracing::warn!(scorer = id, owed = owed.len(), "scorer lost; its batches go to the others");
            for b in owed {
                if let Some((run, seq, _, _)) = self.inflight.remove(&b) {
                    self.requeue(run, seq);
                }
            }
            if let Some(r) = self.run.as_mut() {
                r.scorers_lost.push(id);
            }
        }
        let overdue: Vec<u64> = self.inflight.iter().filter(|(_, v)| v.3.elapsed() > self.batch_timeout).map(|(&b, _)| b).collect();
        for b in overdue {
            let (run, seq, id, _) = self.inflight.remove(&b).expect("listed above");
            tracing::warn!(scorer = id, batch = b, "no answer within {:?}; batch sent again", self.batch_timeout);
            if let Some(l) = self.scorers.links.get_mut(&id) {
                l.owed.remove(&b);
            }
            self.requeue(run, seq);
        }
        self.fail_if_unscorable();
        Ok(())
    }

    /// A run none of whose scorers may score it (all run another model) cannot finish: its
    /// frames fail with the reason instead of waiting forever.
    fn fail_if_unscorable(&mut self) {
        let Some(r) = self.run.as_mut() else { return };
        let all_excluded = !self.scorers.links.is_empty() && self.scorers.links.values().all(|l| l.excluded);
        if !all_excluded {
            return;
        }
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
            queue_result(&mut self.outbox, r.job.run, &o);
        }
        self.ready.clear();
    }

    /// A batch refused by a scorer, or answered with the wrong number of scores: sent again up
    /// to [`MAX_REJECTIONS`] times per frame, then the frame fails with the reason. Requeueing
    /// forever was a livelock: a scorer that always refuses kept the run from ever ending.
    fn reject(&mut self, run: u64, seq: u64, reason: String) {
        let Some(r) = self.run.as_mut().filter(|r| r.job.run == run) else { return };
        let Some(slot) = r.slots.get_mut(&seq) else { return };
        slot.rejected += 1;
        if slot.rejected < MAX_REJECTIONS {
            self.requeue(run, seq);
            return;
        }
        let slot = r.slots.remove(&seq).expect("looked up above");
        let age = slot.age_now();
        let o = r.fail_frame(seq, slot.image, slot.path, slot.camera, age, format!("{reason}; given up after {MAX_REJECTIONS} tries"));
        for l in self.scorers.links.values_mut() {
            l.forget(run, seq);
        }
        queue_result(&mut self.outbox, run, &o);
    }

    fn requeue(&mut self, run: u64, seq: u64) {
        if let Some(r) = self.run.as_mut().filter(|r| r.job.run == run)
            && let Some(slot) = r.slots.get_mut(&seq)
        {
            slot.batch = None;
            r.resent += 1;
            self.ready.push_back(seq);
        }
    }

    fn take_prepared(&mut self, h: &PreparedHeader, p: &[u8]) {
        let Some(r) = self.run.as_mut() else { return };
        if h.run != r.job.run {
            tracing::warn!(run = h.run, "dropping a frame of a run this orchestrator is not running");
            return;
        }
        let text = |i| sections::get(p, &h.sections, i).map(|b| String::from_utf8_lossy(b).to_string()).unwrap_or_default();
        if h.status == frame_status::END {
            // Each camera's END carries its frame count; the run's total is known once every
            // camera of the job has ended. Camera-ingest skipped the frames already on disk
            // (the job's skip list).
            r.ends.insert(h.camera, h.seq);
            r.dropped += u64::from(h.dropped);
            if r.job.cameras().iter().all(|c| r.ends.contains_key(c)) {
                r.total = Some(r.ends.values().sum::<u64>().saturating_sub(r.resumed));
            }
            return;
        }
        r.mark_first_frame();
        let (id, path) = (text(PreparedHeader::SOURCE_ID), text(PreparedHeader::SOURCE_PATH));
        let image = sections::get(p, &h.sections, PreparedHeader::IMAGE)
            .ok()
            .filter(|b| grasp_core::RgbImage::byte_len(h.width as usize, h.height as usize) == Some(b.len()));
        let failure = match (h.status, image, &r.unscorable) {
            (frame_status::OK, _, Some(msg)) => Some(msg.clone()),
            (frame_status::OK, None, None) => Some(format!("frame {} ({id}): the prepared image is not {}x{} RGB", h.seq, h.width, h.height)),
            (frame_status::OK, Some(_), None) => None,
            _ => Some(text(PreparedHeader::ERROR)),
        };
        let run = r.job.run;
        match (failure, image) {
            (None, Some(frame)) => {
                let labels = sections::get(p, &h.sections, PreparedHeader::LABELS).map(bytes_to_rects).unwrap_or_default();
                r.add_frame(h.seq, id, path, h.camera, h.age_ns, h.prep_ns, h.width, h.height, frame.to_vec(), h.origin, h.scale, h.prior, labels);
                self.ready.push_back(h.seq);
            }
            (failure, _) => {
                let o = r.fail_frame(h.seq, id, path, h.camera, h.age_ns, failure.unwrap_or_default());
                queue_result(&mut self.outbox, run, &o);
            }
        }
    }

    /// Sends every ready frame's pending batch to a scorer (its frame first, if that scorer
    /// does not have it).
    fn dispatch(&mut self) -> Result<bool, WireError> {
        let Some(r) = self.run.as_mut() else { return Ok(false) };
        let run = r.job.run;
        let mut sent = false;
        let mut retry = VecDeque::new();
        while let Some(seq) = self.ready.pop_front() {
            let Some(slot) = r.slots.get_mut(&seq) else { continue };
            if slot.batch.is_some() {
                continue;
            }
            let Some(id) = self.scorers.pick((run, seq)) else {
                retry.push_back(seq);
                break;
            };
            let link = self.scorers.links.get_mut(&id).expect("picked from links");
            if !link.cached.contains(&(run, seq)) {
                let h = WorkHeader { kind: work_kind::FRAME, n: 0, run, frame: seq, batch: 0, width: slot.width, height: slot.height };
                if !link.send(&h, slot.frame.len(), |b| b.copy_from_slice(&slot.frame))? {
                    retry.push_back(seq);
                    continue;
                }
                link.cached.insert((run, seq));
            }
            let particles = slot.swarm.pending().expect("frames in flight have a pending batch");
            let batch = self.next_batch;
            let h = WorkHeader { kind: work_kind::BATCH, n: particles.len() as u32, run, frame: seq, batch, width: 0, height: 0 };
            if !link.send(&h, particles.len() * GRASP_BYTES, |b| put_grasps(b, particles))? {
                retry.push_back(seq);
                continue;
            }
            self.next_batch += 1;
            link.owed.insert(batch);
            slot.batch = Some(batch);
            self.inflight.insert(batch, (run, seq, id, Instant::now()));
            sent = true;
        }
        retry.extend(self.ready.drain(..));
        self.ready = retry;
        Ok(sent)
    }

    fn receive_scores(&mut self) -> Result<bool, WireError> {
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

    fn on_scores(&mut self, id: &str, h: &ScoresHeader) -> Result<(), WireError> {
        let Some((run, seq, _, _)) = self.inflight.remove(&h.batch) else {
            // Answer to a batch already resent elsewhere (its scorer was thought lost).
            return Ok(());
        };
        let link = self.scorers.links.get_mut(id).expect("scores come from links");
        link.owed.remove(&h.batch);
        match h.status {
            score_status::OK => {}
            score_status::UNKNOWN_FRAME => {
                link.cached.remove(&(run, seq));
                self.requeue(run, seq);
                return Ok(());
            }
            s => {
                tracing::error!(scorer = id, batch = h.batch, status = s, "scorer rejected a batch");
                self.reject(run, seq, format!("scorer {id} rejected its batch (status {s})"));
                return Ok(());
            }
        }
        let Some(r) = self.run.as_mut().filter(|r| r.job.run == run) else { return Ok(()) };
        let fp = format!("{:016x}", h.model);
        if fp != r.job.model_fingerprint {
            tracing::error!(scorer = id, model = fp, expected = r.job.model_fingerprint, "scorer runs another model; excluded");
            link.excluded = true;
            self.requeue(run, seq);
            self.fail_if_unscorable();
            return Ok(());
        }
        *r.batches_by_scorer.entry(id.to_string()).or_default() += 1;
        match r.submit(seq, &self.scores, h.busy_ns) {
            Ok(true) => {
                if let Some(o) = r.finish_frame(seq) {
                    for l in self.scorers.links.values_mut() {
                        l.forget(run, seq);
                    }
                    queue_result(&mut self.outbox, run, &o);
                }
            }
            Ok(false) => self.ready.push_back(seq),
            Err(e) => {
                tracing::error!(seq, "bad scores: {e}; batch resent");
                self.reject(run, seq, format!("scorer {id} answered with bad scores: {e}"));
            }
        }
        Ok(())
    }

    /// Sends queued results; nobody listening drops them (they are in the Parquet files).
    /// Each frame result also goes, best effort, to its camera's topic.
    fn flush_results(&mut self, t: &T) -> Result<bool, WireError> {
        let mut sent = false;
        while let Some((h, p)) = self.outbox.front() {
            if self.results.receivers() == 0 {
                self.outbox.clear();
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
            self.outbox.pop_front();
            sent = true;
        }
        Ok(sent)
    }
}

/// Queues one frame's outcome for the results topic.
fn queue_result(outbox: &mut VecDeque<(ResultHeader, Vec<u8>)>, run: u64, o: &grasp_core::outcome::FrameOutcome) {
    let h = ResultHeader { kind: result_kind::FRAME, camera: o.camera, run, seq: o.seq };
    outbox.push_back((h, serde_json::to_vec(o).unwrap_or_default()));
}

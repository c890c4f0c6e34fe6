//! swarm-orchestrator: one particle swarm per prepared frame and run, many frames in flight.
//! Each swarm iteration goes to one scorer as one batch; the PSO update runs when its scores
//! come back. Every scored particle and every result goes to the run's Parquet files; results
//! also go out on the results topic.
//!
//! A job may hold several runs over the same frames (a sweep's trials): each frame is taken
//! once and sent to each scorer once, every run searches it with its own swarm, and their
//! batches share the scorers; with `share_scores`, identical batches are scored once
//! (`shared`).
//!
//! Fault tolerance: scorers are found (and lost) through the transport's peer list. A batch
//! whose scorer died, or that a scorer could not score because it lacked the frame, is sent
//! again; since each swarm is seeded by (run seed, image id) and a patch's score does not
//! depend on which scorer computed it, the run's results are the same either way.

mod restart;
mod run;
mod scorers;
mod shared;
mod store_retry;

use clap::Parser;
use grasp_service::{Idle, ServiceArgs, ServiceError};
use grasp_store::Flush;
use grasp_wire::codec::{GRASP_BYTES, bytes_to_rects, get_f32s, put_grasps};
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{JobHeader, PreparedHeader, ResultHeader, ScoresHeader, WorkHeader, frame_status, result_kind, score_status, work_kind};
use grasp_wire::{Receiver, Sender, Transport, WireError, sections, topics};
use run::Run;
use scorers::Scorers;
use shared::{Carried, Lookup, SharedFrame, batch_key};
use std::collections::{BTreeMap, HashMap, VecDeque};
use std::time::{Duration, Instant};

/// Frames whose first batches are carried to later jobs (about 2 KB each per swarm size).
const CARRIED_FRAMES: usize = 4096;

/// Refused or malformed answers a frame's batches may get before the frame fails.
const MAX_REJECTIONS: u32 = 3;

#[derive(Parser)]
#[command(name = "swarm-orchestrator", about = "Runs the particle swarms of a grasp cell (started by `grasp up`)")]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Continue the job a previous orchestrator of this cell was running when it died (the
    /// launcher passes this when it restarts the orchestrator).
    #[arg(long = "resume-active-job", hide = true)]
    resume_active_job: bool,
}

fn main() {
    grasp_service::main("swarm-orchestrator", run)
}

/// A batch out for scoring.
struct InFlight {
    run: u64,
    seq: u64,
    scorer: String,
    sent: Instant,
    /// Its key in the frame's shared batches, when other runs may wait for its scores.
    key: Option<u64>,
}

/// `Slot::batch` of a swarm whose pending batch waits for another run's identical one.
const WAITING: u64 = 0;

/// The job being run: its frames and its runs (one, or a sweep's trials).
struct Active {
    /// The job's id: its frames carry it, and scorers cache them under it for every run.
    stream: u64,
    share: bool,
    runs: BTreeMap<u64, Run>,
    frames: BTreeMap<u64, SharedFrame>,
    /// Every camera's END arrived: no more frames of this job.
    ended: bool,
}

struct Orchestrator<T: Transport> {
    scorers: Scorers<T>,
    inflight: HashMap<u64, InFlight>,
    /// A batch unanswered this long is sent again elsewhere (a scorer that hangs).
    batch_timeout: Duration,
    /// (run, frame) swarms whose next batch waits for a scorer.
    ready: VecDeque<(u64, u64)>,
    /// Batch ids start at 1 (0 is [`WAITING`]).
    next_batch: u64,
    jobs: VecDeque<JobSpec>,
    active: Option<Active>,
    flush: Flush,
    /// How long a run's failing writes are retried before it gives up.
    store_retry: Duration,
    results: T::Sender<ResultHeader>,
    /// Per-camera result topics, opened as cameras show up.
    camera_results: BTreeMap<u32, T::Sender<ResultHeader>>,
    outbox: VecDeque<(ResultHeader, Vec<u8>)>,
    scores: Vec<f32>,
    cell: String,
    /// First batches of recent frames (by content), carried from one job to the next: a
    /// sweep's later waves start where the earlier ones did. Bounded by [`CARRIED_FRAMES`].
    carried: HashMap<u64, Vec<Carried>>,
    carried_order: VecDeque<u64>,
    /// Jobs already taken (a resumed job this orchestrator announced comes back to it).
    taken: std::collections::HashSet<u64>,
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
        active: None,
        flush: Flush {
            candidate_group: cfg.orchestrator.candidate_row_group,
            result_group: cfg.orchestrator.result_row_group,
            every: Duration::from_millis(cfg.orchestrator.flush_ms),
        },
        store_retry: Duration::from_millis(cfg.orchestrator.store_retry_ms),
        results,
        camera_results: BTreeMap::new(),
        outbox: VecDeque::new(),
        scores: Vec::new(),
        cell: cfg.cell.clone(),
        carried: HashMap::new(),
        carried_order: VecDeque::new(),
        taken: Default::default(),
    };
    // Kept for the process's life: a shared-memory message is gone with its sender.
    let mut announce = None;
    if args.resume_active_job {
        match restart::resumed(&cfg.cell) {
            Ok(Some(job)) => {
                tracing::warn!(
                    job = job.run,
                    runs = job.trials.len(),
                    skipped = job.skip_frames.len(),
                    "restarted: resuming the job that was running"
                );
                // The cameras replay what no run has finished (they get the job like any other).
                // A failure here is logged, not fatal: the runs still resume with the frames
                // that reach this orchestrator.
                match t.sender::<JobHeader>(topics::JOBS, topics::JOBS_QOS) {
                    Ok(s) => {
                        let s = announce.insert(s);
                        let start = Instant::now();
                        while s.receivers() < 3 && start.elapsed() < Duration::from_secs(30) {
                            if t.wait(Duration::from_millis(5)).is_err() {
                                return Ok(());
                            }
                        }
                        match s.send_bytes(&JobHeader { run: job.run }, &serde_json::to_vec(&job).unwrap_or_default()) {
                            Ok(n) if n >= 2 => {}
                            Ok(n) => tracing::error!(receivers = n, "the resumed job did not reach camera-ingest and preprocess"),
                            Err(e) => tracing::error!("cannot announce the resumed job: {e}"),
                        }
                    }
                    Err(e) => tracing::error!("cannot announce the resumed job: {e}"),
                }
                o.start(job);
            }
            Ok(None) => tracing::info!("restarted with no job to resume"),
            Err(e) => tracing::error!("cannot resume the job that was running: {e}"),
        }
    } else {
        restart::clear(&cfg.cell);
    }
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
                Ok(j) if o.taken.contains(&j.run) => {}
                Ok(j) => o.jobs.push_back(j),
                Err(e) => tracing::error!("ignoring a malformed job: {e}"),
            }
            worked = true;
        }
        if o.active.is_none()
            && let Some(j) = o.jobs.pop_front()
        {
            o.start(j);
            worked = true;
        }
        if last_refresh.elapsed() > Duration::from_millis(20) {
            o.refresh(&t)?;
            last_refresh = Instant::now();
        }
        worked |= o.receive_scores()?;
        worked |= o.tick_stores();
        // Take new frames while there is room; none once the job's END arrived (the next
        // job's frames wait until this one is closed), and none while a run's writes fail or lag a part behind.
        let room = cfg.frames_in_flight(o.scorers.usable());
        while let Some(a) = o.active.as_ref() {
            if a.ended || a.frames.len() >= room || a.runs.values().any(Run::holds_frames) {
                break;
            }
            match prepared.recv(|h, p| o.take_prepared(h, p))? {
                Some(()) => worked = true,
                None => break,
            }
        }
        worked |= o.dispatch()?;
        worked |= o.close_finished();
        worked |= o.flush_results(&t)?;
        if worked {
            idle.worked();
        } else if idle.pause(&t).is_err() {
            return Ok(());
        }
    }
}

impl<T: Transport> Orchestrator<T> {
    fn start(&mut self, job: JobSpec) {
        restart::record(&self.cell, &job);
        self.taken.insert(job.run);
        let present: Vec<String> = self.scorers.links.keys().cloned().collect();
        let runs: BTreeMap<u64, Run> = job.runs().into_iter().map(|j| (j.run, Run::start(j, self.flush, present.clone()))).collect();
        if runs.len() > 1 {
            tracing::info!(job = job.run, runs = runs.len(), share = job.share_scores, "job with several runs over its frames");
        }
        self.active = Some(Active { stream: job.run, share: job.share_scores, runs, frames: BTreeMap::new(), ended: false });
    }

    /// Closes the runs that are complete, once every frame result went out: run.json on disk
    /// tells `grasp run` the run is over, so nothing of it may still be waiting here.
    fn close_finished(&mut self) -> bool {
        if !self.outbox.is_empty() {
            return false;
        }
        let Some(a) = self.active.as_mut() else { return false };
        let done: Vec<u64> = a.runs.iter_mut().filter_map(|(&id, r)| r.ready_to_close().then_some(id)).collect();
        for id in &done {
            let summary = a.runs.remove(id).expect("listed above").close();
            let h = ResultHeader { kind: result_kind::DONE, run: summary.run, seq: summary.frames, ..Default::default() };
            self.outbox.push_back((h, serde_json::to_vec(&summary).unwrap_or_default()));
        }
        if a.runs.is_empty() {
            self.active = None;
            self.ready.clear();
            restart::clear(&self.cell);
        }
        !done.is_empty()
    }

    /// Collects the runs' background writes and retries those that failed (see
    /// `store_retry`); a run that gave up releases the frames it had in flight.
    fn tick_stores(&mut self) -> bool {
        let Some(a) = self.active.as_mut() else { return false };
        let mut released = Vec::new();
        let mut changed = false;
        for r in a.runs.values_mut() {
            match r.tick_store(self.store_retry) {
                store_retry::Retry::Healthy | store_retry::Retry::Waiting => {}
                store_retry::Retry::Recovered => changed = true,
                store_retry::Retry::GaveUp(seqs) => {
                    released.extend(seqs);
                    changed = true;
                }
            }
        }
        for seq in released {
            self.frame_done(seq);
        }
        changed
    }

    fn refresh(&mut self, t: &T) -> Result<(), WireError> {
        let peers = t.peers()?;
        let change = self.scorers.refresh(t, &peers)?;
        let runs = self.active.as_mut().map(|a| &mut a.runs);
        let mut runs = runs.into_iter().flat_map(|r| r.values_mut()).collect::<Vec<_>>();
        for id in &change.joined {
            tracing::info!(scorer = id, "scorer joined");
            for r in runs.iter_mut().filter(|r| !r.scorers_seen.contains(id)) {
                r.scorers_seen.push(id.clone());
            }
        }
        for (id, _) in &change.lost {
            for r in runs.iter_mut() {
                r.scorers_lost.push(id.clone());
            }
        }
        for (id, owed) in change.lost {
            tracing::warn!(scorer = id, owed = owed.len(), "scorer lost; its batches go to the others");
            for b in owed {
                if let Some(f) = self.inflight.remove(&b) {
                    self.requeue_batch(f);
                }
            }
        }
        let overdue: Vec<u64> = self.inflight.iter().filter(|(_, f)| f.sent.elapsed() > self.batch_timeout).map(|(&b, _)| b).collect();
        for b in overdue {
            let f = self.inflight.remove(&b).expect("listed above");
            tracing::warn!(scorer = f.scorer, batch = b, "no answer within {:?}; batch sent again", self.batch_timeout);
            if let Some(l) = self.scorers.links.get_mut(&f.scorer) {
                l.owed.remove(&b);
            }
            self.requeue_batch(f);
        }
        self.fail_if_unscorable();
        Ok(())
    }

    /// A job none of whose scorers may score it (all run another model) cannot finish: its
    /// frames fail with the reason instead of waiting forever.
    fn fail_if_unscorable(&mut self) {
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
                queue_result(&mut self.outbox, r.job.run, &o);
                finished.push(seq);
            }
        }
        for seq in finished {
            self.frame_done(seq);
        }
        self.ready.clear();
    }

    /// One run is done with frame `seq`; once every run is, scorers forget it.
    fn frame_done(&mut self, seq: u64) {
        let Some(a) = self.active.as_mut() else { return };
        let Some(f) = a.frames.get_mut(&seq) else { return };
        f.searching = f.searching.saturating_sub(1);
        if f.searching == 0 {
            let f = a.frames.remove(&seq).expect("looked up above");
            if let Some(content) = f.content {
                let first = f.first_batches();
                if !first.is_empty() {
                    if self.carried.insert(content, first).is_none() {
                        self.carried_order.push_back(content);
                    }
                    while self.carried_order.len() > CARRIED_FRAMES {
                        let old = self.carried_order.pop_front().expect("longer than the bound");
                        self.carried.remove(&old);
                    }
                }
            }
            for l in self.scorers.links.values_mut() {
                l.forget(a.stream, seq);
            }
        }
    }

    /// A batch refused by a scorer, or answered with the wrong number of scores: sent again up
    /// to [`MAX_REJECTIONS`] times per frame, then the frame fails with the reason. Requeueing
    /// forever was a livelock: a scorer that always refuses kept the run from ever ending.
    fn reject(&mut self, f: InFlight, reason: String) {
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
        queue_result(&mut self.outbox, run, &o);
        self.release_waiters(&f);
        self.frame_done(seq);
    }

    /// The runs waiting for `f`'s scores try again themselves.
    fn release_waiters(&mut self, f: &InFlight) {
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
    fn requeue_batch(&mut self, f: InFlight) {
        self.release_waiters(&f);
        if let Some(r) = self.active.as_mut().and_then(|a| a.runs.get_mut(&f.run))
            && let Some(slot) = r.slots.get_mut(&f.seq)
        {
            slot.batch = None;
            r.resent += 1;
            self.ready.push_back((f.run, f.seq));
        }
    }

    fn take_prepared(&mut self, h: &PreparedHeader, p: &[u8]) {
        let Some(a) = self.active.as_mut() else { return };
        if h.run != a.stream {
            tracing::warn!(run = h.run, "dropping a frame of a job this orchestrator is not running");
            return;
        }
        let text = |i| sections::get(p, &h.sections, i).map(|b| String::from_utf8_lossy(b).to_string()).unwrap_or_default();
        if h.status == frame_status::END {
            // Each camera's END carries its frame count; the job's total is known once every
            // camera of the job has ended. Camera-ingest skipped the frames already on disk
            // (the job's skip list).
            for r in a.runs.values_mut() {
                r.ends.insert(h.camera, h.seq);
                r.dropped += u64::from(h.dropped);
                if r.job.cameras().iter().all(|c| r.ends.contains_key(c)) {
                    r.total = Some(r.ends.values().sum::<u64>().saturating_sub(r.resumed));
                    a.ended = true;
                }
            }
            return;
        }
        let (id, path) = (text(PreparedHeader::SOURCE_ID), text(PreparedHeader::SOURCE_PATH));
        let image = sections::get(p, &h.sections, PreparedHeader::IMAGE)
            .ok()
            .filter(|b| grasp_core::RgbImage::byte_len(h.width as usize, h.height as usize) == Some(b.len()));
        let unscorable = a.runs.values().find_map(|r| r.unscorable.clone());
        let failure = match (h.status, image, unscorable) {
            (frame_status::OK, _, Some(msg)) => Some(msg),
            (frame_status::OK, None, None) => Some(format!("frame {} ({id}): the prepared image is not {}x{} RGB", h.seq, h.width, h.height)),
            (frame_status::OK, Some(_), None) => None,
            _ => Some(text(PreparedHeader::ERROR)),
        };
        match (failure, image) {
            (None, Some(frame)) => {
                let labels = sections::get(p, &h.sections, PreparedHeader::LABELS).map(bytes_to_rects).unwrap_or_default();
                // A resumed job's runs each skip what they already finished (the cameras skip
                // only what every run has).
                let wanted = a.runs.values().filter(|r| r.wants(h.seq)).count();
                if wanted == 0 {
                    return;
                }
                // Hashing the frame costs a pass over it: only jobs that share scores need it.
                let content = a.share.then(|| {
                    let model = a.runs.values().next().map_or("", |r| r.job.model_fingerprint.as_str());
                    shared::content_key(frame, model)
                });
                let mut shared = SharedFrame::new(h.width, h.height, frame.to_vec(), wanted, content);
                if let Some(c) = content.and_then(|c| self.carried.get(&c)) {
                    shared.remember(c);
                }
                a.frames.insert(h.seq, shared);
                for (&run, r) in a.runs.iter_mut().filter(|(_, r)| r.wants(h.seq)) {
                    r.mark_first_frame();
                    r.add_frame(h.seq, id.clone(), path.clone(), h.camera, h.age_ns, h.prep_ns, h.origin, h.scale, h.prior, labels.clone());
                    self.ready.push_back((run, h.seq));
                }
            }
            (failure, _) => {
                for (&run, r) in a.runs.iter_mut().filter(|(_, r)| r.wants(h.seq)) {
                    r.mark_first_frame();
                    let o = r.fail_frame(h.seq, id.clone(), path.clone(), h.camera, h.age_ns, failure.clone().unwrap_or_default());
                    queue_result(&mut self.outbox, run, &o);
                }
            }
        }
    }

    /// Sends every ready swarm's pending batch to a scorer (its frame first, if that scorer
    /// does not have it). A batch another run already scored takes those scores; one another
    /// run has out for scoring waits for it.
    fn dispatch(&mut self) -> Result<bool, WireError> {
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
            link.owed.insert(batch);
            slot.batch = Some(batch);
            self.inflight.insert(batch, InFlight { run, seq, scorer: id, sent: Instant::now(), key });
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
        let Some(f) = self.inflight.remove(&h.batch) else {
            // Answer to a batch already resent elsewhere (its scorer was thought lost).
            return Ok(());
        };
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
    fn deliver(&mut self, run: u64, seq: u64, scores: &[f32], busy_ns: u64, shared: bool) {
        let Some(r) = self.active.as_mut().and_then(|a| a.runs.get_mut(&run)) else { return };
        if shared {
            r.evaluations_shared += scores.len() as u64;
        }
        match r.submit(seq, scores, busy_ns) {
            Ok(true) => {
                if let Some(o) = r.finish_frame(seq) {
                    queue_result(&mut self.outbox, run, &o);
                    self.frame_done(seq);
                }
            }
            Ok(false) => self.ready.push_back((run, seq)),
            Err(e) => {
                tracing::error!(seq, "bad scores: {e}; batch resent");
                let f = InFlight { run, seq, scorer: String::new(), sent: Instant::now(), key: None };
                self.reject(f, format!("a scorer answered with bad scores: {e}"));
            }
        }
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

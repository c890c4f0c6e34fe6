//! The orchestrator's state, and one step of its event loop: jobs in, scorers refreshed, scores
//! in, writes ticked, frames in while there is room, batches out, finished runs closed, results
//! out. Each part lives in its own module; this one holds what they share.

use crate::carried::CarriedCache;
use crate::metrics::Metrics;
use crate::outbox::Outbox;
use crate::run::Run;
use crate::scorer_pool::ScorerPool;
use crate::shared::SharedFrame;
use crate::status::StatusBoard;
use crate::{restart, store_retry};
use grasp_cell_config::CellConfig;
use grasp_store::Flush;
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{JobHeader, PreparedHeader};
use grasp_wire::status::{CellStatus, JobStatus};
use grasp_wire::{Receiver, Transport, WireError};
use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::time::{Duration, Instant};

/// Frames whose first batches are carried to later jobs (about 2 KB each per swarm size).
const CARRIED_FRAMES: usize = 4096;

/// How often the scorer set is matched against the transport's peers. Over iceoryx2 each look
/// is a directory scan with a TOML parse per node: at 20 ms that was 15-20% of this process's
/// CPU in a busy job, on the cores the scorers need. 100 ms still sees a scorer join or die
/// within a fraction of one frame's time through the cell.
const REFRESH: Duration = Duration::from_millis(100);

/// A batch out for scoring.
pub(crate) struct BatchOut {
    pub run: u64,
    pub seq: u64,
    pub scorer: String,
    pub sent: Instant,
    /// Its key in the frame's shared batches, when other runs may wait for its scores.
    pub key: Option<u64>,
}

/// `Slot::batch` of a swarm whose pending batch waits for another run's identical one.
pub(crate) const WAITING: u64 = 0;

/// The job being run: its frames and its runs (one, or a sweep's trials).
pub(crate) struct Active {
    /// The job's id: its frames carry it, and scorers cache them under it for every run.
    pub stream: u64,
    pub share: bool,
    pub runs: BTreeMap<u64, Run>,
    pub frames: BTreeMap<u64, SharedFrame>,
    /// Every camera's END arrived: no more frames of this job.
    pub ended: bool,
}

pub struct Orchestrator<T: Transport> {
    pub(crate) cfg: CellConfig,
    pub(crate) scorers: ScorerPool<T>,
    pub(crate) inflight: HashMap<u64, BatchOut>,
    /// A batch unanswered this long is sent again elsewhere (a scorer that hangs).
    pub(crate) batch_timeout: Duration,
    /// (run, frame) swarms whose next batch waits for a scorer.
    pub(crate) ready: VecDeque<(u64, u64)>,
    /// Batch ids start at 1 (0 is [`WAITING`]).
    pub(crate) next_batch: u64,
    pub(crate) jobs: VecDeque<JobSpec>,
    pub(crate) active: Option<Active>,
    pub(crate) flush: Flush,
    /// How long a run's failing writes are retried before it gives up.
    pub(crate) store_retry: Duration,
    pub(crate) outbox: Outbox<T>,
    pub(crate) scores: Vec<f32>,
    pub(crate) carried: CarriedCache,
    /// Jobs already taken (a resumed job this orchestrator announced comes back to it).
    pub(crate) taken: HashSet<u64>,
    pub(crate) metrics: Metrics,
    /// The metrics' registry, until `main` takes it to serve them.
    pub(crate) registry: Option<prometheus_client::registry::Registry>,
    pub(crate) status: StatusBoard<T>,
    last_refresh: Option<Instant>,
}

impl<T: Transport> Orchestrator<T> {
    pub fn new(t: &T, cfg: &CellConfig) -> Result<Self, WireError> {
        let (metrics, registry) = Metrics::new();
        Ok(Orchestrator {
            cfg: cfg.clone(),
            scorers: ScorerPool::new(),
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
            outbox: Outbox::new(t, metrics.clone())?,
            scores: Vec::new(),
            carried: CarriedCache::new(CARRIED_FRAMES),
            taken: Default::default(),
            metrics,
            registry: Some(registry),
            status: StatusBoard::new(t)?,
            last_refresh: None,
        })
    }

    /// The gauges, as this pass left things.
    fn update_gauges(&self) {
        let m = &self.metrics;
        m.scorers.set(self.scorers.usable() as i64);
        m.frames_in_flight.set(self.active.as_ref().map_or(0, |a| a.frames.len()) as i64);
        m.batches_out.set(self.inflight.len() as i64);
        m.results_queued.set(self.outbox.len() as i64);
    }

    /// One pass of the event loop; whether it did anything (else the caller may sleep).
    pub fn step(&mut self, t: &T, jobs: &mut T::Receiver<JobHeader>, prepared: &mut T::Receiver<PreparedHeader>) -> Result<bool, WireError> {
        let mut worked = false;
        while let Some(job) = jobs.recv(|_, p| serde_json::from_slice::<JobSpec>(p))? {
            match job {
                Ok(j) if self.taken.contains(&j.run) => {}
                Ok(j) => self.jobs.push_back(j),
                Err(e) => tracing::error!("ignoring a malformed job: {e}"),
            }
            worked = true;
        }
        if self.active.is_none()
            && let Some(j) = self.jobs.pop_front()
        {
            self.start(j);
            worked = true;
        }
        if self.last_refresh.is_none_or(|r| r.elapsed() > REFRESH) {
            self.refresh(t)?;
            self.last_refresh = Some(Instant::now());
        }
        worked |= self.receive_scores()?;
        worked |= self.tick_stores();
        // Take new frames while there is room; none once the job's END arrived (the next
        // job's frames wait until this one is closed), and none while a run's writes fail or
        // lag a part behind.
        let room = self.cfg.frames_in_flight(self.scorers.usable());
        while let Some(a) = self.active.as_ref() {
            if a.ended || a.frames.len() >= room || a.runs.values().any(Run::holds_frames) {
                break;
            }
            match prepared.recv(|h, p| self.take_prepared(h, p))? {
                Some(()) => worked = true,
                None => break,
            }
        }
        worked |= self.dispatch()?;
        worked |= self.close_finished();
        worked |= self.outbox.flush(t)?;
        self.update_gauges();
        self.publish_status()?;
        Ok(worked)
    }

    /// Publishes the status once a second (see [`StatusBoard`]).
    pub(crate) fn publish_status(&mut self) -> Result<(), WireError> {
        if !self.status.due() {
            return Ok(());
        }
        let job = self.active.as_ref().map(|a| {
            let runs = a.runs.values();
            JobStatus {
                job: a.stream,
                name: a.runs.values().next().map(|r| r.job.name.clone()).unwrap_or_default(),
                runs: a.runs.len(),
                frames_done: runs.clone().map(|r| r.finished).sum(),
                frames_total: runs.map(|r| r.total).sum(),
            }
        });
        let status = CellStatus {
            job,
            jobs_queued: self.jobs.len(),
            frames_in_flight: self.active.as_ref().map_or(0, |a| a.frames.len()),
            batches_out: self.inflight.len(),
            batches: self.metrics.batches.get(),
            batches_resent: self.metrics.batches_resent.get(),
            ..Default::default()
        };
        let links = &self.scorers.links;
        self.status.publish(status, &self.metrics, |id| links.contains_key(id))
    }

    pub(crate) fn start(&mut self, job: JobSpec) {
        restart::record(&self.cfg.cell, &job);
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
    pub(crate) fn close_finished(&mut self) -> bool {
        if !self.outbox.is_empty() {
            return false;
        }
        let Some(a) = self.active.as_mut() else { return false };
        let done: Vec<u64> = a.runs.iter_mut().filter_map(|(&id, r)| r.ready_to_close().then_some(id)).collect();
        for id in &done {
            let summary = a.runs.remove(id).expect("listed above").close();
            self.outbox.push_done(&summary);
        }
        if a.runs.is_empty() {
            self.active = None;
            self.ready.clear();
            restart::clear(&self.cfg.cell);
        }
        !done.is_empty()
    }

    /// Collects the runs' background writes and retries those that failed (see
    /// `store_retry`); a run that gave up releases the frames it had in flight.
    pub(crate) fn tick_stores(&mut self) -> bool {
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

    pub(crate) fn refresh(&mut self, t: &T) -> Result<(), WireError> {
        let peers = t.peers()?;
        self.status.members(&peers);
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
                l.late.insert(b);
            }
            self.requeue_batch(f);
        }
        self.fail_if_unscorable();
        Ok(())
    }

    /// One run is done with frame `seq`; once every run is, scorers forget it.
    pub(crate) fn frame_done(&mut self, seq: u64) {
        let Some(a) = self.active.as_mut() else { return };
        let Some(f) = a.frames.get_mut(&seq) else { return };
        f.searching = f.searching.saturating_sub(1);
        if f.searching == 0 {
            let f = a.frames.remove(&seq).expect("looked up above");
            if let Some(content) = f.content {
                let first = f.first_batches();
                if !first.is_empty() {
                    self.carried.keep(content, first);
                }
            }
            for l in self.scorers.links.values_mut() {
                l.forget(a.stream, seq);
            }
        }
    }
}

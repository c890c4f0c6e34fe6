//! One run in the orchestrator: its job, its Parquet writer, the swarms in flight and the
//! counters its summary reports.

use crate::store_retry::{Retry, StoreStall};
use grasp_core::detect::{Detected, Detection};
use grasp_core::metric::{Labels, judge};
use grasp_core::outcome::{FailedFrame, FrameOutcome, RunSummary};
use grasp_core::preprocess::CropTransform;
use grasp_core::pso::{Phase, Swarm, SwarmPrior};
use grasp_core::rng::frame_seed;
use grasp_core::{Grasp, Point, Rectangle};
use grasp_store::{CandidateBatch, Flush, RunMeta, RunWriter};
use grasp_wire::job::JobSpec;
use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// One frame's swarm.
pub struct Slot {
    pub image: String,
    pub path: String,
    pub camera: u32,
    /// The frame's age when it arrived here (time spent upstream, by the stages' own clocks),
    /// and when that was on this process's clock: its latency needs no other host's clock.
    pub age_ns: u64,
    pub arrived: Instant,
    /// Preprocessing plus scorer time spent on this frame, ns.
    pub compute_ns: u64,
    pub transform: CropTransform,
    pub labels: Vec<Rectangle>,
    pub swarm: Swarm,
    /// The batch out for scoring, if one is.
    pub batch: Option<u64>,
    /// Batches of this frame a scorer refused or answered with the wrong number of scores.
    pub rejected: u32,
}

impl Slot {
    /// Ingest-to-now latency: the age it arrived with plus the time since, on this clock.
    pub fn age_now(&self) -> u64 {
        self.age_ns + self.arrived.elapsed().as_nanos() as u64
    }
}

pub struct Run {
    pub job: JobSpec,
    writer: Option<RunWriter>,
    pub slots: BTreeMap<u64, Slot>,
    /// Frames this attempt searches (the run's frames less those already on disk when it was
    /// resumed), known once its END marker arrived.
    pub total: Option<u64>,
    /// Frames each camera sent, from its END marker.
    pub ends: BTreeMap<u32, u64>,
    /// Frames the cameras dropped (live mode), from their END markers.
    pub dropped: u64,
    /// Frames whose results were on disk when this attempt started (a resumed run).
    pub resumed: u64,
    pub finished: u64,
    pub failed: Vec<FailedFrame>,
    pub first_frame: Option<Instant>,
    pub error: Option<String>,
    pub scorers_seen: Vec<String>,
    pub scorers_lost: Vec<String>,
    pub resent: u64,
    pub batches_by_scorer: std::collections::BTreeMap<String, u64>,
    /// Set when no scorer may score this run: later frames fail at once with this reason.
    pub unscorable: Option<String>,
    /// Particles scored for another run of the job and handed to this one.
    pub evaluations_shared: u64,
    /// Set while the run's writes fail: it takes no new frames meanwhile.
    store: Option<StoreStall>,
    /// Set when the writes failed past the retry window and the run ended: the frames it had
    /// in flight then, never finished.
    abandoned: Option<u64>,
}

impl Run {
    /// Starts a run: its directory and Parquet files. A run whose directory cannot be written
    /// still runs (and reports the error) so `grasp run` gets an answer.
    pub fn start(job: JobSpec, flush: Flush, scorers: Vec<String>) -> Self {
        let p = &job.detector.pso;
        let kv = vec![
            ("grasp.run_id".to_string(), job.run.to_string()),
            ("grasp.run_name".to_string(), job.name.clone()),
            ("grasp.source".to_string(), job.source.clone()),
            ("grasp.detector".to_string(), serde_json::to_string(&job.detector).unwrap_or_default()),
            ("grasp.pso.w".to_string(), p.w.to_string()),
            ("grasp.pso.c1".to_string(), p.c1.to_string()),
            ("grasp.pso.c2".to_string(), p.c2.to_string()),
            ("grasp.pso.swarm_size".to_string(), p.swarm_size.to_string()),
            ("grasp.pso.max_iter".to_string(), p.max_iter.to_string()),
            ("grasp.pso.prob_threshold".to_string(), p.prob_threshold.to_string()),
            ("grasp.pso.init_threshold".to_string(), p.init_threshold.to_string()),
            ("grasp.seed".to_string(), job.detector.seed.to_string()),
            ("grasp.model".to_string(), job.model.clone()),
            ("grasp.model_fingerprint".to_string(), job.model_fingerprint.clone()),
            ("grasp.revision".to_string(), job.revision.clone()),
        ];
        let meta = RunMeta { run: job.run, w: p.w, c1: p.c1, c2: p.c2, swarm_size: p.swarm_size as u32, kv };
        let dir = std::path::Path::new(&job.out_dir);
        let opened = if job.resume {
            RunWriter::resume(dir, meta, flush, job.log_candidates)
        } else {
            RunWriter::create(dir, meta, flush, job.log_candidates).and_then(|w| write_job(dir, &job).map(|()| w))
        };
        let mut failed = Vec::new();
        let (writer, error) = match opened {
            Ok(w) => {
                if job.resume {
                    failed = earlier_failures(dir);
                }
                (Some(w), None)
            }
            Err(e) => {
                tracing::error!(run = job.run, "{e}");
                (None, Some(e.to_string()))
            }
        };
        let resumed = writer.as_ref().map_or(0, |w| w.on_disk().len() as u64);
        if let Some(w) = writer.as_ref().filter(|w| !w.repaired().is_empty()) {
            tracing::warn!(run = job.run, frames = w.repaired().len(), "frames with incomplete rows on disk were removed and are searched again");
        }
        tracing::info!(run = job.run, name = job.name, out = job.out_dir, resumed, "run started");
        Run {
            job,
            writer,
            slots: BTreeMap::new(),
            total: None,
            ends: BTreeMap::new(),
            dropped: 0,
            resumed,
            finished: 0,
            failed,
            first_frame: None,
            error,
            scorers_seen: scorers,
            scorers_lost: Vec::new(),
            resent: 0,
            batches_by_scorer: Default::default(),
            unscorable: None,
            evaluations_shared: 0,
            store: None,
            abandoned: None,
        }
    }

    /// Whether frame `seq` is still to be searched: not in flight, not finished (in this
    /// attempt or, for a resumed run, an earlier one).
    pub fn wants(&self, seq: u64) -> bool {
        self.abandoned.is_none() && !self.slots.contains_key(&seq) && !self.writer.as_ref().is_some_and(|w| w.is_finished(seq))
    }

    pub fn is_complete(&self) -> bool {
        self.abandoned.is_some() || (self.total == Some(self.finished) && self.slots.is_empty())
    }

    /// Whether the run should take no new frames: its writes are failing, or a slow disk has
    /// a whole part waiting behind the one being written.
    pub fn holds_frames(&self) -> bool {
        self.store.is_some() || self.writer.as_ref().is_some_and(RunWriter::is_backlogged)
    }

    /// A complete run may close once every row is on disk: the last rows are written here (in
    /// the background; later calls see them land), and a failure stalls the run, retried by
    /// [`Run::tick_store`], instead of closing it.
    pub fn ready_to_close(&mut self) -> bool {
        if self.abandoned.is_some() {
            return true;
        }
        if !self.is_complete() || self.store.is_some() {
            return false;
        }
        let Some(w) = self.writer.as_mut() else { return true };
        match w.tick(true) {
            Ok(()) => w.is_idle(),
            Err(e) => {
                self.store_failed(e.to_string());
                false
            }
        }
    }

    /// A write failed: the rows stay with the writer, and the run stalls (or stays stalled).
    fn store_failed(&mut self, error: String) {
        let held = w_unwritten(self.writer.as_ref());
        match self.store.as_mut() {
            Some(s) => s.failed_again(error),
            None => {
                tracing::error!(run = self.job.run, held, "{error}: taking no new frames and retrying the write");
                self.store = Some(StoreStall::new(error));
            }
        }
    }

    /// Collects the run's background writes and starts those that are due; a stalled run's
    /// retry when its back-off has passed. Past `window` of failures it gives up: the frames
    /// still in flight are dropped (returned, for the orchestrator to release) and the run
    /// ends with the error.
    pub fn tick_store(&mut self, window: Duration) -> Retry {
        let retry_due = self.store.as_ref().is_some_and(StoreStall::due);
        let Some(w) = self.writer.as_mut() else { return Retry::Healthy };
        match w.tick(retry_due) {
            Ok(()) => match &self.store {
                Some(s) if !w.is_failing() && !w.is_writing() => {
                    tracing::warn!(
                        run = self.job.run,
                        tries = s.tries,
                        after_s = s.stalled_for().as_secs_f64(),
                        "writes succeed again; taking frames"
                    );
                    self.store = None;
                    Retry::Recovered
                }
                Some(_) => Retry::Waiting,
                None => Retry::Healthy,
            },
            Err(e) => {
                self.store_failed(e.to_string());
                let s = self.store.as_ref().expect("stalled above");
                if s.stalled_for() < window {
                    return Retry::Waiting;
                }
                let dropped: Vec<u64> = std::mem::take(&mut self.slots).into_keys().collect();
                let unwritten = w_unwritten(self.writer.as_ref()) + dropped.len() as u64;
                let msg = format!(
                    "{}; writes failed for {:.0} s ({} tries), so the run stopped with {unwritten} frame(s) searched but not on disk; once the disk has room, `grasp run --resume {}` searches every frame whose rows are not on disk",
                    s.error,
                    s.stalled_for().as_secs_f64(),
                    s.tries,
                    self.job.out_dir
                );
                tracing::error!(run = self.job.run, "{msg}");
                self.error = Some(msg);
                self.abandoned = Some(dropped.len() as u64);
                Retry::GaveUp(dropped)
            }
        }
    }

    pub fn mark_first_frame(&mut self) {
        self.first_frame.get_or_insert_with(Instant::now);
    }

    /// A swarm for a prepared frame, seeded from (run seed, image id) alone.
    #[allow(clippy::too_many_arguments)]
    pub fn add_frame(
        &mut self,
        seq: u64,
        image: String,
        path: String,
        camera: u32,
        age_ns: u64,
        prep_ns: u64,
        origin: [f64; 2],
        scale: f64,
        prior: [f64; 6],
        labels: Vec<Rectangle>,
    ) {
        let prior =
            SwarmPrior { center: Point::new(prior[0], prior[1]), radius: prior[2], size: prior[3], frame_width: prior[4], frame_height: prior[5] };
        let swarm = Swarm::new(self.job.detector.pso.clone(), prior, frame_seed(self.job.detector.seed, &image));
        let transform = CropTransform { origin: Point::new(origin[0], origin[1]), scale };
        self.slots.insert(
            seq,
            Slot { image, path, camera, age_ns, arrived: Instant::now(), compute_ns: prep_ns, transform, labels, swarm, batch: None, rejected: 0 },
        );
    }

    /// Feeds one batch's scores to its swarm and logs the candidates. Returns whether the swarm
    /// is done.
    pub fn submit(&mut self, seq: u64, scores: &[f32], busy_ns: u64) -> Result<bool, String> {
        let slot = self.slots.get_mut(&seq).ok_or_else(|| format!("no frame {seq} in flight"))?;
        let particles: Vec<Grasp> = slot.swarm.pending().ok_or("swarm has no pending batch")?.to_vec();
        let rec = slot.swarm.submit(scores)?;
        slot.batch = None;
        slot.compute_ns += busy_ns;
        if let Some(w) = self.writer.as_mut() {
            let phase = match rec.phase {
                Phase::Init => "init",
                Phase::Search => "search",
                Phase::Rerank => "rerank",
            };
            let b = CandidateBatch {
                frame: seq,
                image: &slot.image,
                camera: slot.camera,
                iteration: rec.iteration as u32,
                phase,
                particles: &particles,
                scores,
                new_best: rec.new_best,
            };
            w.add_candidates(&b);
        }
        Ok(slot.swarm.is_done())
    }

    /// The finished swarm's outcome (judged when the frame has labels), recorded.
    pub fn finish_frame(&mut self, seq: u64) -> Option<FrameOutcome> {
        let slot = self.slots.remove(&seq)?;
        let age = slot.age_now();
        let res = slot.swarm.result();
        let det = Detection::from_swarm(&res, &slot.transform);
        let verdict = (!slot.labels.is_empty()).then(|| {
            judge(&det.grasps.iter().map(Detected::grasp).collect::<Vec<_>>(), &Labels::new(&slot.labels), self.job.detector.pso.top_k).into()
        });
        let o = FrameOutcome {
            seq,
            image: slot.image,
            path: slot.path,
            camera: slot.camera,
            grasps: det.grasps,
            iterations: det.iterations,
            evaluations: det.evaluations,
            converged: det.converged,
            latency_ms: age as f64 / 1e6,
            compute_ms: slot.compute_ns as f64 / 1e6,
            verdict,
            error: None,
        };
        self.record(&o);
        Some(o)
    }

    /// A frame that could not be searched (unreadable image, preprocessing failure).
    /// `age_ns`: the frame's age now (see [`Slot::age_now`]).
    pub fn fail_frame(&mut self, seq: u64, image: String, path: String, camera: u32, age_ns: u64, error: String) -> FrameOutcome {
        tracing::warn!(run = self.job.run, seq, file = path, "frame failed: {error}");
        self.failed.push(FailedFrame { seq, image: image.clone(), path: path.clone(), error: error.clone() });
        let o = FrameOutcome {
            seq,
            image,
            path,
            camera,
            grasps: Vec::new(),
            iterations: 0,
            evaluations: 0,
            converged: false,
            latency_ms: age_ns as f64 / 1e6,
            compute_ms: 0.0,
            verdict: None,
            error: Some(error),
        };
        self.record(&o);
        o
    }

    fn record(&mut self, o: &FrameOutcome) {
        self.finished += 1;
        if let Some(w) = self.writer.as_mut()
            && let Err(e) = w.add_result(o)
        {
            self.store_failed(e.to_string());
        }
    }

    /// Closes the files and writes run.json: what is on disk, and what is not.
    pub fn close(mut self) -> RunSummary {
        let mut candidate_rows = self.writer.as_ref().map_or(0, |w| w.candidate_rows());
        let mut candidates_bytes = 0;
        let mut on_disk = self.writer.as_ref().map(|w| w.on_disk().clone());
        if self.abandoned.is_some() {
            if let Some(w) = self.writer.as_mut() {
                w.release_reserve();
            }
            // The failed writes may have left a pair of parts on disk after all (the directory's
            // fsync failed after the rename): count what the files hold.
            let dir = std::path::Path::new(&self.job.out_dir);
            if let Ok(c) = grasp_store::check_run(dir, self.job.log_candidates) {
                on_disk = Some(c.complete);
                candidate_rows = grasp_store::count_table(dir, grasp_store::CANDIDATES).map_or(candidate_rows, |(rows, _, _)| rows);
            }
        } else if let Some(w) = self.writer.take() {
            // Closed only once idle (`ready_to_close`): finishing writes nothing more, so the
            // counts read above stand.
            match w.finish() {
                Ok(b) => candidates_bytes = b,
                Err(e) => {
                    self.error.get_or_insert(e.to_string());
                }
            }
        }
        // A run that gave up counts the frames it had in flight; those it never took are
        // counted once the cameras' END said how many there are.
        let searched = self.total.unwrap_or(0).max(self.finished + self.abandoned.unwrap_or(0));
        let frames = searched + self.resumed;
        let written = on_disk.as_ref().map_or(0, |d| d.len() as u64);
        let stored_ok = self.abandoned.is_none() && self.error.is_none();
        let failed_on_disk = self.failed.iter().filter(|f| on_disk.as_ref().is_some_and(|d| d.contains(&f.seq))).count() as u64;
        let frames_ok = if stored_ok { frames - self.failed.len() as u64 } else { written.saturating_sub(failed_on_disk) };
        let s = RunSummary {
            run: self.job.run,
            name: self.job.name.clone(),
            out_dir: self.job.out_dir.clone(),
            source: self.job.source.clone(),
            frames,
            frames_resumed: self.resumed,
            frames_dropped: self.dropped,
            frames_ok,
            frames_failed: self.failed,
            frames_written: written,
            frames_unwritten: frames.saturating_sub(written),
            wall_s: self.first_frame.map_or(0.0, |t| t.elapsed().as_secs_f64()),
            candidate_rows,
            candidates_bytes,
            bytes_per_candidate: (candidate_rows > 0 && candidates_bytes > 0).then(|| candidates_bytes as f64 / candidate_rows as f64),
            scorers_seen: self.scorers_seen,
            scorers_lost: self.scorers_lost,
            batches_resent: self.resent,
            batches_by_scorer: self.batches_by_scorer,
            evaluations_shared: self.evaluations_shared,
            model: self.job.model.clone(),
            model_fingerprint: self.job.model_fingerprint.clone(),
            revision: self.job.revision.clone(),
            detector: self.job.detector.clone(),
            error: self.error,
        };
        if let Err(e) = grasp_store::write_summary(std::path::Path::new(&self.job.out_dir), &s) {
            tracing::error!(run = s.run, "{e}");
        }
        tracing::info!(run = s.run, frames = s.frames, written = s.frames_written, failed = s.frames_failed.len(), wall_s = s.wall_s, "run finished");
        s
    }
}

fn w_unwritten(w: Option<&RunWriter>) -> u64 {
    w.map_or(0, |w| w.unwritten() as u64)
}

/// The job, as `RUN_DIR/job.json`: what `grasp run --resume RUN_DIR` continues.
fn write_job(dir: &std::path::Path, job: &JobSpec) -> Result<(), grasp_store::StoreError> {
    grasp_store::writer::write_json(dir, grasp_store::JOB_FILE, job)
}

/// Failed frames of the attempts before a resume (their rows carry the error).
fn earlier_failures(dir: &std::path::Path) -> Vec<FailedFrame> {
    match grasp_store::read_results(dir) {
        Ok(rows) => rows.into_iter().filter_map(|r| Some(FailedFrame { seq: r.frame, image: r.image, path: r.path, error: r.error? })).collect(),
        Err(e) => {
            tracing::error!("reading the results of the earlier attempts: {e}");
            Vec::new()
        }
    }
}

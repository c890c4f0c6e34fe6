//! A client's session with a cell: uses the running cell or starts one for the session, then
//! submits jobs and follows each to its end. `grasp run` submits one job, `grasp sweep` many.

use crate::launcher::Cell;
use anyhow::{Context, Result, bail};
use grasp_cell_config::CellConfig;
use grasp_core::outcome::{FrameOutcome, RunSummary};
use grasp_transport::{AnyTransport, CellView};
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{JobHeader, ResultHeader, result_kind};
use grasp_wire::{Receiver, Sender, Transport, topics};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant, SystemTime};

/// What a client shows while a run goes (the CLI: a progress bar and warnings).
pub trait RunProgress {
    /// One frame's outcome arrived (`o.error` says when the frame failed).
    fn frame(&self, o: &FrameOutcome);
    /// The run ended.
    fn finished(&self);
}

/// One message of a cell's results topic.
pub enum CellResult {
    Frame(u64, FrameOutcome),
    Done(u64, Box<RunSummary>),
}

/// A finished run: its summary and its frames' outcomes in frame order.
pub type RunOutcome = (RunSummary, Vec<FrameOutcome>);

pub struct Session {
    cell_name: String,
    // Field order is drop order: the ports and our node go before the cell stops, so its
    // clean-up finds the cell empty.
    results: <AnyTransport as Transport>::Receiver<ResultHeader>,
    jobs: <AnyTransport as Transport>::Sender<JobHeader>,
    t: AnyTransport,
    cell: Option<Cell>,
    /// A run gives up when the cell has had no scorer this long.
    pub no_scorer_timeout: Duration,
}

/// A fresh id and a name `<kind>-<unix seconds>-<4 hex digits of the id>`.
pub fn new_run_name(kind: &str) -> Result<(u64, String)> {
    let unix = SystemTime::now().duration_since(SystemTime::UNIX_EPOCH)?;
    let run_id = (unix.as_nanos() as u64) ^ (u64::from(std::process::id()) << 40);
    Ok((run_id, format!("{kind}-{}-{:04x}", unix.as_secs(), run_id & 0xffff)))
}

impl Session {
    /// Joins `cfg.cell`, starting it first (logs into `log`) when no orchestrator is up.
    pub fn open(cfg: &CellConfig, config_path: Option<PathBuf>, model: &Path, log: &Path) -> Result<Session> {
        let up = CellView::open(cfg)?.live()?.iter().any(|p| p.name == topics::ORCHESTRATOR_NODE);
        let cell = if up {
            eprintln!("using the running cell {:?} (its scorers and model)", cfg.cell);
            None
        } else {
            let mut c = Cell::start(cfg.clone(), config_path, std::fs::canonicalize(model)?, Some(log.to_path_buf()))?;
            c.wait_ready(Duration::from_secs(120))?;
            Some(c)
        };
        // Joined after a cell we start has cleaned up (that needs the cell empty).
        let t = grasp_transport::join(cfg, &format!("grasp-run/{}", std::process::id()))?;
        let results = t.receiver::<ResultHeader>(topics::RESULTS, topics::RESULTS_QOS)?;
        let jobs = t.sender::<JobHeader>(topics::JOBS, topics::JOBS_QOS)?;
        let mut s = Session { cell_name: cfg.cell.clone(), results, jobs, t, cell, no_scorer_timeout: Duration::from_secs(30) };
        // Ingest, preprocess and the orchestrator must all hold a job before its frames flow.
        let start = Instant::now();
        while s.jobs.receivers() < 3 {
            s.supervise()?;
            if start.elapsed() > Duration::from_secs(60) {
                bail!("cell {:?}: ingest, preprocess and orchestrator did not all connect within 60 s", s.cell_name);
            }
            if s.t.wait(Duration::from_millis(5)).is_err() {
                bail!("interrupted");
            }
        }
        Ok(s)
    }

    /// Restarts what died in a cell this client started (nothing for a cell it joined).
    pub fn supervise(&mut self) -> Result<()> {
        match self.cell.as_mut() {
            Some(c) => c.supervise(),
            None => Ok(()),
        }
    }

    /// Submits `job` and follows it: a progress bar over `frames`, every frame's outcome, the
    /// run's summary.
    pub fn run_job(&mut self, job: &JobSpec, progress: &dyn RunProgress) -> Result<RunOutcome> {
        self.run_runs(job, progress)?.into_iter().next().expect("a job has at least one run")
    }

    /// Submits `job` and follows each of its runs (one, or a sweep's trials) to its end: per
    /// run, in `job.runs()` order, its summary and frame outcomes, or why it failed.
    pub fn run_runs(&mut self, job: &JobSpec, progress: &dyn RunProgress) -> Result<Vec<Result<RunOutcome>>> {
        let mut runs: Vec<Followed> = Vec::new();
        for j in job.runs() {
            let out = PathBuf::from(&j.out_dir);
            std::fs::create_dir_all(&out).with_context(|| format!("cannot create run directory {}", out.display()))?;
            let summary_path = out.join(grasp_store::SUMMARY_FILE);
            // A stale summary must never be mistaken for this run's.
            let _ = std::fs::remove_file(&summary_path);
            runs.push(Followed { run: j.run, out, summary_path, outcomes: BTreeMap::new(), ending: None, summary: None });
        }
        if self.jobs.send_bytes(&JobHeader { run: job.run }, &serde_json::to_vec(job)?)? < 3 {
            bail!("cell {:?}: the job did not reach every stage", self.cell_name);
        }
        let dirs = runs_dirs(&runs);
        let (mut checked, mut scorer_seen, mut orchestrator_seen) = (Instant::now(), Instant::now(), Instant::now());
        while runs.iter().any(|r| r.summary.is_none()) {
            let msg = self.results.recv(|h, p| (h.kind, h.run, p.to_vec()))?;
            match msg {
                Some((kind, run, p)) => {
                    let Some(r) = runs.iter_mut().find(|r| r.run == run && r.summary.is_none()) else { continue };
                    match kind {
                        result_kind::FRAME => {
                            let o: FrameOutcome = serde_json::from_slice(&p)?;
                            progress.frame(&o);
                            // A frame searched again after the orchestrator restarted (its
                            // result had not reached the disk) arrives twice: the later counts.
                            r.outcomes.insert(o.seq, o);
                        }
                        _ => r.summary = Some(serde_json::from_slice(&p)?),
                    }
                }
                None => {
                    self.supervise()?;
                    for r in runs.iter_mut().filter(|r| r.summary.is_none()) {
                        r.check_ending()?;
                    }
                    // A cell that died, or has no scorer, would leave this loop waiting forever.
                    if checked.elapsed() > Duration::from_millis(250) {
                        checked = Instant::now();
                        let nodes = self.t.peers()?;
                        // A launcher restarts a dead orchestrator, which resumes the job: wait for it
                        // a while before giving up.
                        if nodes.iter().any(|p| p.name == topics::ORCHESTRATOR_NODE) {
                            orchestrator_seen = Instant::now();
                        } else if orchestrator_seen.elapsed() > ORCHESTRATOR_GRACE {
                            bail!(
                                "cell {:?}: the swarm-orchestrator is gone (and no new one came within {} s); the run's files so far are in {}; `grasp run --resume` continues it",
                                self.cell_name,
                                ORCHESTRATOR_GRACE.as_secs(),
                                dirs
                            );
                        }
                        if nodes.iter().any(|p| p.name.starts_with(topics::SCORER_NODE_PREFIX)) {
                            scorer_seen = Instant::now();
                        } else if scorer_seen.elapsed() > self.no_scorer_timeout {
                            bail!(
                                "cell {:?} has had no scorer for {:.0} s: start one (cnn-scorer --cell {}) or stop the cell so that `grasp run --scorers N` starts one; the run's files so far are in {}",
                                self.cell_name,
                                self.no_scorer_timeout.as_secs_f64(),
                                self.cell_name,
                                dirs
                            );
                        }
                    }
                    // Every 20 ms whatever the backend: the results queue holds 256 and this
                    // loop only counts them. Polling every 2 ms (iceoryx2's wait does not end
                    // on arrival) woke this process 1136 times in a warm 66-frame job, 318 at
                    // 20 ms, each on a core the scorers need (scripts/cell_profile.sh).
                    if self.t.wait(Duration::from_millis(20)).is_err() {
                        bail!("interrupted; the run's files so far are in {}", dirs);
                    }
                }
            }
        }
        progress.finished();
        Ok(runs.into_iter().map(Followed::finish).collect())
    }

    /// The cell's transport, for a client that also feeds the cell frames (a live service).
    pub fn transport(&self) -> &AnyTransport {
        &self.t
    }

    /// Submits a one-run `job` without following it: a standing job (a live service's) whose
    /// frames the caller sends and whose results [`Session::next_result`] returns.
    pub fn submit(&mut self, job: &JobSpec) -> Result<()> {
        let out = PathBuf::from(&job.out_dir);
        std::fs::create_dir_all(&out).with_context(|| format!("cannot create run directory {}", out.display()))?;
        if self.jobs.send_bytes(&JobHeader { run: job.run }, &serde_json::to_vec(job)?)? < 3 {
            bail!("cell {:?}: the job did not reach every stage", self.cell_name);
        }
        Ok(())
    }

    /// The next result of any run, if one has arrived: a frame's outcome, or a run's summary.
    pub fn next_result(&mut self) -> Result<Option<CellResult>> {
        let msg = self.results.recv(|h, p| (h.kind, h.run, p.to_vec()))?;
        Ok(match msg {
            Some((result_kind::FRAME, run, p)) => Some(CellResult::Frame(run, serde_json::from_slice(&p)?)),
            Some((_, run, p)) => Some(CellResult::Done(run, Box::new(serde_json::from_slice(&p)?))),
            None => None,
        })
    }

    /// Leaves the cell, stopping it if this client started it (dropping does the same).
    pub fn close(self) {}
}

/// One run of a job, as the session follows it.
struct Followed {
    run: u64,
    out: PathBuf,
    summary_path: PathBuf,
    /// By frame: one outcome each.
    outcomes: BTreeMap<u64, FrameOutcome>,
    /// run.json seen, and when: the results still on their way get END_GRACE.
    ending: Option<(RunSummary, Instant)>,
    summary: Option<RunSummary>,
}

/// Once run.json exists every frame result has been sent to us. Over shared memory that means
/// delivered; over a network the last ones may still be on their way, so the summary's frame
/// count says how many to wait for (up to this long).
const END_GRACE: Duration = Duration::from_secs(10);

/// How long a run waits for a restarted swarm-orchestrator (a launcher starts a new one within
/// its restart delay, at most 5 s).
const ORCHESTRATOR_GRACE: Duration = Duration::from_secs(10);

impl Followed {
    /// The DONE message is best effort; the summary on disk is the word that the run ended (the
    /// orchestrator writes it after sending every result).
    fn check_ending(&mut self) -> Result<()> {
        if let Some((s, since)) = &self.ending {
            if self.outcomes.len() as u64 >= s.frames.saturating_sub(s.frames_resumed) || since.elapsed() > END_GRACE {
                self.summary = Some(s.clone());
            }
        } else if self.summary_path.is_file() {
            let text = std::fs::read_to_string(&self.summary_path).with_context(|| format!("cannot read {}", self.summary_path.display()))?;
            let s: RunSummary = serde_json::from_str(&text).with_context(|| format!("{} is not a run summary", self.summary_path.display()))?;
            self.ending = Some((s, Instant::now()));
        }
        Ok(())
    }

    fn finish(self) -> Result<RunOutcome> {
        let summary = self.summary.expect("followed to its end");
        if let Some(e) = &summary.error {
            bail!("run {} failed: {e}", summary.name);
        }
        let mut by_seq = self.outcomes;
        // Frames finished by an earlier attempt (`--resume`, or an orchestrator that died after
        // writing a result it never sent) come from the run's files.
        if (by_seq.len() as u64) < summary.frames {
            let on_disk = grasp_store::read_outcomes(&self.out).with_context(|| format!("reading the results in {}", self.out.display()))?;
            for o in on_disk {
                by_seq.entry(o.seq).or_insert(o);
            }
        }
        let outcomes: Vec<FrameOutcome> = by_seq.into_values().collect();
        if (outcomes.len() as u64) < summary.frames {
            bail!(
                "received {} of {} frame results; read {} for all of them",
                outcomes.len(),
                summary.frames,
                self.out.join(grasp_store::RESULTS_GLOB).display()
            );
        }
        Ok((summary, outcomes))
    }
}

fn runs_dirs(runs: &[Followed]) -> String {
    runs.iter().map(|r| r.out.display().to_string()).collect::<Vec<_>>().join(", ")
}

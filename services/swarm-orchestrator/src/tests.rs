//! The orchestrator driven step by step over the in-memory transport, the test playing
//! camera-ingest, preprocess and the scorers: what happens to a run when a scorer is lost,
//! hangs or refuses, when a shared batch's owner dies, and when a run resumes. Each faulty run
//! must end with the grasps of the same run without faults.

use crate::orchestrator::Orchestrator;
use grasp_cell_config::CellConfig;
use grasp_core::Grasp;
use grasp_core::config::DetectorConfig;
use grasp_core::outcome::{FrameOutcome, RunSummary};
use grasp_wire::codec::{get_grasps, put_f32s};
use grasp_wire::job::{JobSpec, TrialRun};
use grasp_wire::memory::{MemoryHub, MemoryReceiver, MemorySender, MemoryTransport};
use grasp_wire::messages::{JobHeader, PreparedHeader, ResultHeader, ScoresHeader, WorkHeader, frame_status, result_kind, score_status, work_kind};
use grasp_wire::{Receiver, Sender, Transport, sections, topics};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::time::{Duration, Instant};

const MODEL: u64 = 0xab;
const FRAMES: u64 = 4;
const SIDE: u32 = 32;

/// How a fake scorer behaves.
#[derive(Clone, Copy, PartialEq, Debug)]
enum Behaviour {
    Answers,
    /// Takes batches and never answers.
    Hangs,
    /// Answers every batch with an error status.
    Refuses,
}

struct FakeScorer {
    work: MemoryReceiver<WorkHeader>,
    scores: MemorySender<ScoresHeader>,
    frames: HashSet<(u64, u64)>,
    behaviour: Behaviour,
    batches: u64,
}

/// A score that rewards particles near the frame's centre, so swarms converge as on a real
/// image, and depends on nothing but the particle (as a real scorer's does).
fn score(g: &Grasp) -> f32 {
    let d = ((g.x - 16.0).powi(2) + (g.y - 16.0).powi(2)).sqrt();
    (1.0 / (1.0 + d / 8.0)) as f32 * 0.9
}

impl FakeScorer {
    /// Handles what waits on its work topic.
    fn serve(&mut self) {
        while let Some((h, particles)) = self
            .work
            .recv(|h, p| {
                let mut g = Vec::new();
                if h.kind == work_kind::BATCH {
                    get_grasps(p, &mut g);
                }
                (*h, g)
            })
            .unwrap()
        {
            match h.kind {
                work_kind::FRAME => {
                    self.frames.insert((h.run, h.frame));
                }
                work_kind::FORGET => {
                    self.frames.remove(&(h.run, h.frame));
                }
                work_kind::BATCH => {
                    self.batches += 1;
                    let status = match self.behaviour {
                        Behaviour::Hangs => continue,
                        Behaviour::Refuses => 99,
                        Behaviour::Answers if !self.frames.contains(&(h.run, h.frame)) => score_status::UNKNOWN_FRAME,
                        Behaviour::Answers => score_status::OK,
                    };
                    let scores: Vec<f32> = if status == score_status::OK { particles.iter().map(score).collect() } else { vec![] };
                    let r = ScoresHeader { status, n: scores.len() as u32, run: h.run, frame: h.frame, batch: h.batch, model: MODEL, busy_ns: 1000 };
                    assert!(self.scores.send(&r, scores.len() * 4, |b| put_f32s(b, &scores)).unwrap() > 0, "the orchestrator's scores topic is full");
                }
                k => panic!("unexpected work kind {k}"),
            }
        }
    }
}

struct Cell {
    hub: MemoryHub,
    t: MemoryTransport,
    o: Orchestrator<MemoryTransport>,
    jobs_in: MemoryReceiver<JobHeader>,
    prepared_in: MemoryReceiver<PreparedHeader>,
    jobs: MemorySender<JobHeader>,
    prepared: MemorySender<PreparedHeader>,
    results: MemoryReceiver<ResultHeader>,
    /// Prepared frames not yet taken (the topic holds one at a time).
    to_send: VecDeque<(PreparedHeader, Vec<u8>)>,
    scorers: BTreeMap<String, FakeScorer>,
    frames: BTreeMap<(u64, u64), FrameOutcome>,
    done: BTreeMap<u64, RunSummary>,
    dir: tempfile::TempDir,
}

impl Cell {
    /// A cell named `name` whose config `tweak` changes.
    fn new(name: &str, tweak: impl FnOnce(&mut CellConfig)) -> Cell {
        let hub = MemoryHub::new();
        let t = hub.connect();
        let mut cfg = CellConfig { cell: format!("unit-{name}-{}", std::process::id()), ..CellConfig::default() };
        cfg.orchestrator.flush_ms = 10;
        tweak(&mut cfg);
        let o = Orchestrator::new(&t, &cfg).unwrap();
        Cell {
            jobs_in: t.receiver(topics::JOBS, topics::JOBS_QOS).unwrap(),
            prepared_in: t.receiver(topics::PREPARED, topics::PREPARED_QOS).unwrap(),
            jobs: t.sender(topics::JOBS, topics::JOBS_QOS).unwrap(),
            prepared: t.sender(topics::PREPARED, topics::PREPARED_QOS).unwrap(),
            results: t.receiver(topics::RESULTS, topics::RESULTS_QOS).unwrap(),
            to_send: VecDeque::new(),
            scorers: BTreeMap::new(),
            frames: BTreeMap::new(),
            done: BTreeMap::new(),
            dir: tempfile::tempdir().unwrap(),
            hub,
            t,
            o,
        }
    }

    fn add_scorer(&mut self, id: &str, behaviour: Behaviour) {
        let s = FakeScorer {
            work: self.t.receiver(&topics::work(id), topics::WORK_QOS).unwrap(),
            scores: self.t.sender(&topics::scores(id), topics::SCORES_QOS).unwrap(),
            frames: HashSet::new(),
            behaviour,
            batches: 0,
        };
        self.hub.add_peer(&format!("{}{id}", topics::SCORER_NODE_PREFIX));
        self.scorers.insert(id.to_string(), s);
    }

    /// The scorer process dies: gone from the peers, its topics closed.
    fn lose_scorer(&mut self, id: &str) {
        self.hub.remove_peer(&format!("{}{id}", topics::SCORER_NODE_PREFIX));
        self.scorers.remove(id);
    }

    fn job(&self, run: u64, trials: &[u64], resume: bool) -> JobSpec {
        let mut detector = DetectorConfig::default();
        detector.pso.swarm_size = 8;
        detector.pso.max_iter = 4;
        detector.pso.patience = 0;
        let dir = |r: u64| self.dir.path().join(format!("run{r}")).display().to_string();
        JobSpec {
            run,
            name: format!("run{run}"),
            source: "memory".into(),
            rate_hz: 0.0,
            camera: 0,
            cameras: vec![],
            out_dir: dir(run),
            trials: trials.iter().map(|&r| TrialRun { run: r, name: format!("run{r}"), out_dir: dir(r), detector: detector.clone() }).collect(),
            share_scores: !trials.is_empty(),
            detector,
            model: "unit".into(),
            model_fingerprint: format!("{MODEL:016x}"),
            input: Default::default(),
            revision: "unit".into(),
            log_candidates: true,
            live: false,
            resume,
            skip_frames: vec![],
        }
    }

    /// Submits `job` and queues its frames and its camera's END.
    fn submit(&mut self, job: &JobSpec) {
        assert!(self.jobs.send_bytes(&JobHeader { run: job.run }, &serde_json::to_vec(job).unwrap()).unwrap() > 0);
        for seq in 0..FRAMES {
            let image = vec![128u8; (SIDE * SIDE * 3) as usize];
            let (id, path) = (format!("img{seq}"), format!("/memory/img{seq}.png"));
            let (sections, payload) = sections::pack::<5>(&[&image, b"", id.as_bytes(), path.as_bytes(), b""]);
            let s = f64::from(SIDE);
            let h = PreparedHeader {
                run: job.run,
                seq,
                camera: 0,
                status: frame_status::OK,
                width: SIDE,
                height: SIDE,
                origin: [0.0, 0.0],
                scale: 1.0,
                prior: [s / 2.0, s / 2.0, s / 4.0, s / 3.0, s, s],
                sections,
                ..Default::default()
            };
            self.to_send.push_back((h, payload));
        }
        let end = PreparedHeader { run: job.run, seq: FRAMES, camera: 0, status: frame_status::END, ..Default::default() };
        self.to_send.push_back((end, vec![]));
    }

    /// One round: a prepared frame offered, the orchestrator stepped, the scorers served, the
    /// results collected.
    fn round(&mut self) {
        if let Some((h, p)) = self.to_send.front()
            && self.prepared.send_bytes(h, p).unwrap() > 0
        {
            self.to_send.pop_front();
        }
        self.o.step(&self.t, &mut self.jobs_in, &mut self.prepared_in).unwrap();
        for s in self.scorers.values_mut() {
            s.serve();
        }
        while let Some((h, p)) = self.results.recv(|h, p| (*h, p.to_vec())).unwrap() {
            match h.kind {
                result_kind::FRAME => {
                    let o: FrameOutcome = serde_json::from_slice(&p).unwrap();
                    assert!(self.frames.insert((h.run, h.seq), o).is_none(), "frame {} of run {} reported twice", h.seq, h.run);
                }
                _ => {
                    self.done.insert(h.run, serde_json::from_slice(&p).unwrap());
                }
            }
        }
    }

    /// Rounds until `cond` holds: the test waits for the event, however fast the machine is,
    /// and fails with `what` only if it never comes.
    fn until(&mut self, what: &str, cond: impl Fn(&Cell) -> bool) {
        let start = Instant::now();
        while !cond(self) {
            assert!(start.elapsed() < Duration::from_secs(60), "timed out waiting for {what}");
            self.round();
        }
    }

    fn summary(&mut self, run: u64) -> RunSummary {
        self.until(&format!("run {run} to end"), |c| c.done.contains_key(&run));
        self.done[&run].clone()
    }

    /// Each frame's grasps of `run`, by frame.
    fn grasps(&self, run: u64) -> Vec<String> {
        (0..FRAMES).map(|s| serde_json::to_string(&self.frames[&(run, s)].grasps).unwrap()).collect()
    }
}

/// The grasps of one run without faults, with one scorer.
fn baseline() -> Vec<String> {
    let mut c = Cell::new("baseline", |_| {});
    c.add_scorer("s0", Behaviour::Answers);
    let job = c.job(1, &[], false);
    c.submit(&job);
    let s = c.summary(1);
    assert_eq!((s.frames, s.frames_written, s.error.as_deref()), (FRAMES, FRAMES, None), "{s:?}");
    assert!(c.frames.values().all(|o| o.error.is_none() && !o.grasps.is_empty()));
    c.grasps(1)
}

#[test]
fn a_run_through_one_scorer_reports_every_frame_once_and_writes_it() {
    let mut c = Cell::new("one", |_| {});
    c.add_scorer("s0", Behaviour::Answers);
    let job = c.job(1, &[], false);
    c.submit(&job);
    let s = c.summary(1);
    assert_eq!((s.frames, s.frames_written, s.batches_resent), (FRAMES, FRAMES, 0), "{s:?}");
    assert_eq!(c.frames.len() as u64, FRAMES);
    assert_eq!(grasp_store::frames_in_results(&c.dir.path().join("run1")).unwrap().len() as u64, FRAMES);
    assert_eq!(c.grasps(1), baseline(), "the same every time");
}

#[test]
fn a_lost_scorers_batches_go_to_the_other_and_the_grasps_do_not_change() {
    let mut c = Cell::new("lost", |_| {});
    c.add_scorer("s0", Behaviour::Hangs);
    c.add_scorer("s1", Behaviour::Answers);
    let job = c.job(1, &[], false);
    c.submit(&job);
    c.until("a batch held by s0", |c| c.scorers["s0"].batches > 0);
    c.lose_scorer("s0");
    let s = c.summary(1);
    assert_eq!(s.scorers_lost, vec!["s0".to_string()]);
    assert!(s.batches_resent > 0, "{s:?}");
    assert_eq!(c.grasps(1), baseline());
}

#[test]
fn a_hung_scorers_batches_time_out_and_go_elsewhere() {
    let mut c = Cell::new("hung", |c| c.orchestrator.batch_timeout_ms = 50);
    c.add_scorer("s0", Behaviour::Hangs);
    c.add_scorer("s1", Behaviour::Answers);
    let job = c.job(1, &[], false);
    c.submit(&job);
    let s = c.summary(1);
    assert!(c.scorers["s0"].batches > 0, "s0 was given batches");
    assert!(s.batches_resent > 0 && s.scorers_lost.is_empty(), "{s:?}");
    assert_eq!(c.grasps(1), baseline());
}

#[test]
fn a_scorer_that_refuses_every_batch_fails_the_frames_after_bounded_tries_and_the_run_ends() {
    let mut c = Cell::new("refuses", |_| {});
    c.add_scorer("s0", Behaviour::Refuses);
    let job = c.job(1, &[], false);
    c.submit(&job);
    let s = c.summary(1);
    assert_eq!(s.frames_failed.len() as u64, FRAMES, "{s:?}");
    assert!(s.frames_failed.iter().all(|f| f.error.contains("given up after 3 tries")), "{s:?}");
    assert_eq!(c.scorers["s0"].batches, 3 * FRAMES, "3 tries per frame, no more");
}

#[test]
fn a_shared_batch_whose_owner_is_lost_releases_the_runs_waiting_for_it() {
    let mut c = Cell::new("shared", |_| {});
    c.add_scorer("s0", Behaviour::Hangs);
    // Two trials with the same settings: their first batches are identical, one is scored
    // and the other waits for it.
    let job = c.job(10, &[11, 12], false);
    c.submit(&job);
    c.until("s0 to hold the first batches", |c| c.scorers["s0"].batches >= FRAMES);
    assert_eq!(c.scorers["s0"].batches, FRAMES, "one first batch per frame, not one per trial");
    c.add_scorer("s1", Behaviour::Answers);
    c.lose_scorer("s0");
    let (a, b) = (c.summary(11), c.summary(12));
    assert_eq!((a.frames_written, b.frames_written), (FRAMES, FRAMES));
    assert!(a.evaluations_shared + b.evaluations_shared > 0, "the waiting trial took the other's scores");
    assert_eq!(c.grasps(11), baseline());
    assert_eq!(c.grasps(12), baseline());
}

#[test]
fn a_resumed_run_searches_only_the_frames_not_on_disk() {
    let mut c = Cell::new("resume", |_| {});
    c.add_scorer("s0", Behaviour::Answers);
    let job = c.job(1, &[], false);
    c.submit(&job);
    c.summary(1);
    let batches = c.scorers["s0"].batches;
    // The same run resumed under a new job: every frame is on disk already.
    let mut again = c.job(1, &[], true);
    again.run = 2;
    again.out_dir = c.dir.path().join("run1").display().to_string();
    again.name = "run1".into();
    c.done.clear();
    c.submit(&again);
    let s = c.summary(2);
    assert_eq!((s.frames, s.frames_resumed, s.frames_written), (FRAMES, FRAMES, FRAMES), "{s:?}");
    assert_eq!(c.scorers["s0"].batches, batches, "nothing was searched again");
}

#[test]
fn a_run_whose_directory_goes_stops_taking_frames_retries_then_ends_with_the_error() {
    let mut c = Cell::new("gone", |c| c.orchestrator.store_retry_ms = 200);
    c.add_scorer("s0", Behaviour::Answers);
    let job = c.job(1, &[], false);
    c.submit(&job);
    // The camera's END is held back, so the run cannot end before its directory goes.
    let end = c.to_send.pop_back().unwrap();
    c.until("the run's frames", |c| c.frames.len() as u64 == FRAMES);
    std::fs::remove_dir_all(c.dir.path().join("run1")).unwrap();
    c.to_send.push_back(end);
    let s = c.summary(1);
    let e = s.error.clone().unwrap_or_default();
    assert!(e.contains("No such file or directory") && e.contains("--resume"), "{s:?}");
    assert_eq!(s.frames_written + s.frames_unwritten, s.frames, "{s:?}");
    assert!(s.frames_written < FRAMES, "{s:?}");
}

#[test]
fn the_status_counts_the_runs_frames_and_batches_and_a_scorer_that_restarted() {
    use grasp_wire::messages::StatusHeader;
    use grasp_wire::status::CellStatus;
    let mut c = Cell::new("status", |_| {});
    let mut status = c.t.receiver::<StatusHeader>(topics::STATUS, topics::STATUS_QOS).unwrap();
    c.add_scorer("s0", Behaviour::Answers);
    c.add_scorer("s1", Behaviour::Answers);
    let job = c.job(1, &[], false);
    c.submit(&job);
    let s = c.summary(1);
    // s1 dies and comes back under its id: a restart.
    c.lose_scorer("s1");
    c.until("s1 to be seen gone", |c| !c.o.scorers.links.contains_key("s1"));
    c.add_scorer("s1", Behaviour::Answers);
    // One status a second: the first that shows the restart.
    let start = Instant::now();
    let st = loop {
        assert!(start.elapsed() < Duration::from_secs(60), "no status showed the restart");
        c.round();
        if let Some(st) = status.recv(|_, p| serde_json::from_slice::<CellStatus>(p).unwrap()).unwrap()
            && st.membership.restarts > 0
        {
            break st;
        }
    };
    assert!(st.job.is_none(), "{st:?}");
    assert_eq!(st.cameras.len(), 1, "{st:?}");
    assert_eq!((st.cameras[0].frames_in, st.cameras[0].frames_done, st.cameras[0].frames_failed), (FRAMES, FRAMES, 0));
    let by_scorer: BTreeMap<String, u64> = st.scorers.iter().map(|s| (s.id.clone(), s.batches)).collect();
    assert_eq!(by_scorer, s.batches_by_scorer, "the status's batches per scorer are the run's");
    assert_eq!(st.batches, by_scorer.values().sum::<u64>());
    assert!(st.scorers.iter().all(|s| s.busy_s > 0.0), "{st:?}");
    assert!((st.scorers.iter().map(|s| s.share).sum::<f64>() - 1.0).abs() < 1e-9);
    let m = &st.membership;
    assert_eq!((m.joined, m.left, m.restarts), (1, 1, 1), "{m:?}");
    let names: Vec<(&str, bool)> = m.recent.iter().map(|c| (c.name.as_str(), c.joined)).collect();
    assert_eq!(names, [("cnn-scorer/s1", false), ("cnn-scorer/s1", true)]);
}

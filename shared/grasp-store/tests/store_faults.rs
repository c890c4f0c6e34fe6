//! A store whose Nth file operation fails, for every N over a small run: every write, fsync
//! and rename of every part pair. Whatever fails, a frame whose results are on disk has all its
//! candidates in the part of the same number, no frame has rows twice, a failed write keeps its
//! rows for the retry, and a resume re-creates exactly what is missing.

use grasp_core::Grasp;
use grasp_core::detect::Detected;
use grasp_core::outcome::{FrameOutcome, Verdict};
use grasp_store::faults::{Faults, FileOp};
use grasp_store::*;
use std::collections::BTreeMap;
use std::path::Path;
use std::sync::{Arc, Mutex};

const FRAMES: u64 = 7;
/// Frame 3 fails before it is searched: a result with no candidates.
const FAILED: u64 = 3;
const PARTICLES: [Grasp; 3] = [
    Grasp { x: 1.0, y: 2.0, theta: 0.1, h: 10.0, w: 20.0 },
    Grasp { x: 3.0, y: 4.0, theta: -0.2, h: 11.0, w: 21.0 },
    Grasp { x: 5.0, y: 6.0, theta: 0.3, h: 12.0, w: 22.0 },
];
const BATCHES: u32 = 4;

fn meta() -> RunMeta {
    RunMeta { run: 3, w: 0.7, c1: 1.4, c2: 1.6, swarm_size: 3, kv: vec![] }
}

/// Result groups of 2 rows: a pair of parts every 2 frames, so 7 frames make 4 pairs.
fn flush() -> Flush {
    Flush { candidate_group: 1000, result_group: 2, every: std::time::Duration::from_secs(3600) }
}

fn outcome(seq: u64) -> FrameOutcome {
    let failed = seq == FAILED;
    let d = Detected { x: 10.0 + seq as f64, y: 20.0, theta: 0.0, w: 30.0, h: 12.0, score: 0.8 };
    FrameOutcome {
        seq,
        image: format!("img{seq}"),
        path: format!("/data/img{seq}.png"),
        camera: 0,
        grasps: if failed { vec![] } else { vec![d] },
        iterations: if failed { 0 } else { BATCHES as usize },
        evaluations: if failed { 0 } else { BATCHES as usize * PARTICLES.len() },
        converged: false,
        latency_ms: 1.0,
        compute_ms: 0.5,
        verdict: (!failed).then(|| Verdict {
            top1: seq.is_multiple_of(2),
            topk: true,
            top1_iou20: true,
            topk_iou20: true,
            best_iou: 0.5,
            best_angle_err_deg: None,
            ious: vec![0.5],
        }),
        error: failed.then(|| "unreadable".to_string()),
    }
}

/// Searches frame `seq` and records its result, as the orchestrator does, then waits for the
/// part write it may have started: parts are written in the background, and waiting makes
/// their boundaries, and so the numbering of the file operations, the same in every run.
fn run_frame(w: &mut RunWriter, seq: u64) -> Result<(), StoreError> {
    if seq != FAILED {
        search(w, seq);
    }
    w.add_result(&outcome(seq))?;
    w.wait()
}

/// Fails the operations numbered in `fail` (1-based, counted over the whole run) with ENOSPC
/// or EIO, and records every operation it sees.
#[derive(Clone)]
struct FailOps {
    fail: std::ops::Range<usize>,
    seen: Arc<Mutex<Vec<FileOp>>>,
}

impl FailOps {
    fn new(fail: std::ops::Range<usize>) -> Self {
        FailOps { fail, seen: Arc::default() }
    }
}

impl Faults for FailOps {
    fn check(&mut self, op: FileOp, _: &Path) -> std::io::Result<()> {
        let mut seen = self.seen.lock().unwrap();
        seen.push(op);
        let n = seen.len();
        if self.fail.contains(&n) {
            // Alternate the two errors a disk gives: full, and broken.
            return Err(std::io::Error::from_raw_os_error(if n.is_multiple_of(2) { 28 } else { 5 }));
        }
        Ok(())
    }
}

/// Runs every frame, then flushes until the writes succeed or `tries` run out, like the
/// orchestrator's retries. Returns whether everything reached the disk.
fn run(dir: &Path, faults: FailOps, tries: usize) -> bool {
    let mut w = RunWriter::create(dir, meta(), flush(), true).unwrap();
    w.inject_faults(Box::new(faults));
    let mut errors = 0;
    for seq in 0..FRAMES {
        if run_frame(&mut w, seq).is_err() {
            errors += 1;
            assert!(w.is_failing(), "a failed write leaves the writer failing");
        }
        // A failed write keeps every finished frame: on disk or buffered, never neither.
        for s in 0..=seq {
            assert!(w.is_finished(s), "frame {s} lost after a failed write");
        }
    }
    for _ in 0..tries {
        if w.flush().is_ok() {
            assert_eq!(w.unwritten(), 0);
            assert_eq!(w.on_disk().len() as u64, FRAMES);
            w.finish().unwrap();
            return true;
        }
        errors += 1;
    }
    assert!(errors > 0);
    // Given up: the process ends with rows unwritten (what a failed run leaves).
    false
}

/// Per frame, the rows each table holds, read back with Parquet's own reader, per part.
#[derive(Debug, Default)]
struct OnDisk {
    /// frame -> [(part, result rows, evaluations)]
    results: BTreeMap<u64, Vec<(u32, usize, u64)>>,
    /// (part, frame) -> candidate rows
    candidates: BTreeMap<(u32, u64), usize>,
}

fn read_disk(dir: &Path) -> OnDisk {
    use arrow_array::{Array, UInt32Array, UInt64Array};
    let mut d = OnDisk::default();
    let batches = |p: &Path| {
        let f = std::fs::File::open(p).unwrap();
        parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap().map(|b| b.unwrap()).collect::<Vec<_>>()
    };
    for (n, p) in grasp_store::parts::list_parts(dir, RESULTS).unwrap() {
        let mut rows: BTreeMap<u64, (usize, u64)> = BTreeMap::new();
        for b in batches(&p) {
            let frame = b.column_by_name("frame").unwrap().as_any().downcast_ref::<UInt64Array>().unwrap().clone();
            let evals = b.column_by_name("evaluations").unwrap().as_any().downcast_ref::<UInt32Array>().unwrap().clone();
            for i in 0..b.num_rows() {
                let e = rows.entry(frame.value(i)).or_default();
                e.0 += 1;
                e.1 = u64::from(evals.value(i));
            }
        }
        for (f, (r, e)) in rows {
            d.results.entry(f).or_default().push((n, r, e));
        }
    }
    for (n, p) in grasp_store::parts::list_parts(dir, CANDIDATES).unwrap() {
        for b in batches(&p) {
            let frame = b.column_by_name("frame").unwrap().as_any().downcast_ref::<UInt64Array>().unwrap().clone();
            for i in 0..frame.len() {
                *d.candidates.entry((n, frame.value(i))).or_default() += 1;
            }
        }
    }
    d
}

/// The invariant: every frame with results has them in one part only, with all its
/// candidates in the candidates part of the same number. Returns the frames with results.
fn assert_invariant(dir: &Path, case: &str) -> Vec<u64> {
    let d = read_disk(dir);
    for (f, parts) in &d.results {
        assert_eq!(parts.len(), 1, "{case}: frame {f} has results in parts {parts:?}");
        let (n, _, evals) = parts[0];
        let have = d.candidates.get(&(n, *f)).copied().unwrap_or(0) as u64;
        assert_eq!(have, evals, "{case}: frame {f} in results-{n:05} has {have} of its {evals} candidates there");
    }
    assert!(!dir.read_dir().unwrap().any(|e| e.unwrap().file_name().to_string_lossy().ends_with(".tmp")), "{case}: a temporary file was left behind");
    d.results.keys().copied().collect()
}

/// After a resume that searches what is missing, every frame is on disk exactly once, whole.
fn resume_and_assert_complete(dir: &Path, case: &str) {
    let mut w = RunWriter::resume(dir, meta(), flush(), true).unwrap();
    let todo: Vec<u64> = (0..FRAMES).filter(|s| !w.on_disk().contains(s)).collect();
    for seq in todo {
        run_frame(&mut w, seq).unwrap();
    }
    w.finish().unwrap();
    assert_all_frames_once(dir, case);
}

fn assert_all_frames_once(dir: &Path, case: &str) {
    let frames = assert_invariant(dir, case);
    assert_eq!(frames, (0..FRAMES).collect::<Vec<_>>(), "{case}: frames with results");
    let d = read_disk(dir);
    let total: usize = d.candidates.values().sum();
    assert_eq!(total, (FRAMES as usize - 1) * BATCHES as usize * PARTICLES.len(), "{case}: candidate rows (none twice)");
    assert!(check_run(dir, true).unwrap().is_consistent(), "{case}");
    // The values read back are the frames' own.
    let back = read_outcomes(dir).unwrap();
    assert_eq!(back, (0..FRAMES).map(outcome).collect::<Vec<_>>(), "{case}");
}

/// The operations of the whole run when nothing fails.
fn count_ops() -> Vec<FileOp> {
    let dir = tempfile::tempdir().unwrap();
    let f = FailOps::new(0..0);
    assert!(run(dir.path(), f.clone(), 1));
    assert_all_frames_once(dir.path(), "no faults");
    f.seen.lock().unwrap().clone()
}

#[test]
fn the_faulty_run_makes_every_kind_of_file_operation_of_four_part_pairs() {
    let ops = count_ops();
    for op in [FileOp::Create, FileOp::Write, FileOp::SyncFile, FileOp::Rename, FileOp::SyncDir] {
        // Four pairs of parts, each with candidates: 8 parts, each written in one or more
        // `write` calls.
        let n = ops.iter().filter(|&&o| o == op).count();
        assert!(if op == FileOp::Write { n >= 8 } else { n == 8 }, "{op:?} seen {n} times in {ops:?}");
    }
}

#[test]
fn a_disk_that_fails_from_the_nth_operation_on_keeps_the_invariant_and_resume_completes_the_run() {
    let total = count_ops().len();
    for n in 1..=total {
        let dir = tempfile::tempdir().unwrap();
        let case = format!("every operation from #{n} of {total} fails");
        assert!(!run(dir.path(), FailOps::new(n..usize::MAX), 3), "{case}: cannot have succeeded");
        assert_invariant(dir.path(), &case);
        resume_and_assert_complete(dir.path(), &case);
    }
}

#[test]
fn a_disk_that_fails_for_a_while_loses_nothing_once_the_retries_succeed() {
    let total = count_ops().len();
    for n in 1..=total {
        for len in [1, 3] {
            let dir = tempfile::tempdir().unwrap();
            let case = format!("operations #{n}..#{} of {total} fail", n + len - 1);
            // Plenty of retries: the disk recovers before they run out.
            assert!(run(dir.path(), FailOps::new(n..n + len), 2 * len + 2), "{case}: the retries never succeeded");
            assert_all_frames_once(dir.path(), &case);
        }
    }
}

#[test]
fn resume_repairs_results_without_their_candidates_and_candidates_without_results() {
    let dir = tempfile::tempdir().unwrap();
    assert!(run(dir.path(), FailOps::new(0..0), 1));
    // Break the run as another cause might: part 1's candidates lose one frame's rows (rewritten
    // without frame 2), and part 2's results vanish, orphaning its candidates.
    let p1 = dir.path().join("candidates-00001.parquet");
    let f = std::fs::File::open(&p1).unwrap();
    let batches: Vec<_> =
        parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap().map(|b| b.unwrap()).collect();
    let b = arrow_select::concat::concat_batches(&batches[0].schema(), &batches).unwrap();
    let frame = b.column_by_name("frame").unwrap().as_any().downcast_ref::<arrow_array::UInt64Array>().unwrap().clone();
    let keep: arrow_array::BooleanArray = frame.values().iter().map(|&f| Some(f != 2)).collect();
    let b = arrow_select::filter::filter_record_batch(&b, &keep).unwrap();
    let mut w = parquet::arrow::ArrowWriter::try_new(std::fs::File::create(&p1).unwrap(), b.schema(), None).unwrap();
    w.write(&b).unwrap();
    w.close().unwrap();
    std::fs::remove_file(dir.path().join("results-00002.parquet")).unwrap();

    let check = check_run(dir.path(), true).unwrap();
    assert!(!check.is_consistent());
    assert_eq!(check.complete.iter().copied().collect::<Vec<_>>(), vec![0, 1, 3, 6], "frame 2 lacks candidates; 4 and 5 lost their results");
    assert_eq!(check.incomplete.iter().copied().collect::<Vec<_>>(), vec![2, 4, 5]);
    resume_and_assert_complete(dir.path(), "repaired");
}

/// Holds every fsync of a part until the test lets it through: a disk as slow as the test
/// wants, without sleeping.
struct GatedSync {
    gate: std::sync::mpsc::Receiver<()>,
}

impl Faults for GatedSync {
    fn check(&mut self, op: FileOp, _: &Path) -> std::io::Result<()> {
        if op == FileOp::SyncFile {
            self.gate.recv().map_err(std::io::Error::other)?;
        }
        Ok(())
    }
}

#[test]
fn a_slow_disk_holds_up_only_the_rows_waiting_for_it_and_says_when_to_stop_taking_frames() {
    let dir = tempfile::tempdir().unwrap();
    let (open, gate) = std::sync::mpsc::channel();
    let mut w = RunWriter::create(dir.path(), meta(), flush(), true).unwrap();
    w.inject_faults(Box::new(GatedSync { gate }));
    // Frames 0 and 1 start the first pair, whose candidates part then waits for its fsync.
    for seq in 0..2 {
        let o = outcome_searched(&mut w, seq);
        w.add_result(&o).unwrap();
    }
    assert!(w.is_writing());
    // Recording frames meanwhile returns at once (this thread never waits for the disk) ...
    let o = outcome_searched(&mut w, 2);
    w.add_result(&o).unwrap();
    assert!(!w.is_backlogged(), "one frame waits: less than a part");
    let o = outcome_searched(&mut w, 4);
    w.add_result(&o).unwrap();
    // ... until a whole part waits behind the one being written: then the caller stops taking
    // frames, which bounds what the slow disk makes this process hold.
    assert!(w.is_writing() && w.is_backlogged());
    assert_eq!((w.on_disk().len(), w.unwritten()), (0, 4));
    // The disk catches up: two fsyncs per part, four parts.
    for _ in 0..4 {
        open.send(()).unwrap();
    }
    w.flush().unwrap();
    assert!(!w.is_backlogged() && w.is_idle());
    assert_eq!(w.on_disk().iter().copied().collect::<Vec<_>>(), vec![0, 1, 2, 4]);
    drop(open);
}

/// Frame `seq`'s candidates recorded, and its outcome to record.
fn outcome_searched(w: &mut RunWriter, seq: u64) -> FrameOutcome {
    search(w, seq);
    outcome(seq)
}

/// Frame `seq`'s swarm: its scored batches recorded.
fn search(w: &mut RunWriter, seq: u64) {
    for it in 0..BATCHES {
        let scores = [0.1 * it as f32, 0.9, 0.2 + seq as f32];
        let b = CandidateBatch {
            frame: seq,
            image: &format!("img{seq}"),
            camera: 0,
            iteration: it,
            phase: "search",
            particles: &PARTICLES,
            scores: &scores,
            new_best: None,
        };
        w.add_candidates(&b);
    }
}

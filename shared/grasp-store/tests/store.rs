use grasp_core::Grasp;
use grasp_core::detect::Detected;
use grasp_core::outcome::{FrameOutcome, Verdict};
use grasp_store::*;

fn meta() -> RunMeta {
    RunMeta { run: 7, w: 0.7, c1: 1.4, c2: 1.6, swarm_size: 3, kv: vec![("grasp.config".into(), "{\"seed\":1}".into())] }
}

fn outcome(seq: u64, grasps: Vec<Detected>, error: Option<String>) -> FrameOutcome {
    FrameOutcome {
        seq,
        image: format!("img{seq}"),
        path: format!("/data/img{seq}.png"),
        camera: 0,
        grasps,
        iterations: 4,
        evaluations: 12,
        converged: false,
        latency_ms: 1.0,
        compute_ms: 0.5,
        verdict: error.is_none().then(|| Verdict {
            top1: true,
            topk: true,
            top1_iou20: true,
            topk_iou20: true,
            best_iou: 0.5,
            best_angle_err_deg: None,
            ious: vec![0.5],
        }),
        error,
    }
}

fn flush(candidate_group: usize, result_group: usize) -> Flush {
    Flush { candidate_group, result_group, every: std::time::Duration::from_secs(3600) }
}

const PARTICLES: [Grasp; 3] = [
    Grasp { x: 1.0, y: 2.0, theta: 0.1, h: 10.0, w: 20.0 },
    Grasp { x: 3.0, y: 4.0, theta: -0.2, h: 11.0, w: 21.0 },
    Grasp { x: 5.0, y: 6.0, theta: 0.3, h: 12.0, w: 22.0 },
];

/// Four scored batches of three particles for `frame`.
fn search(w: &mut RunWriter, frame: u64) {
    for it in 0..4 {
        w.add_candidates(&CandidateBatch {
            frame,
            image: &format!("img{frame}"),
            camera: 0,
            iteration: it,
            phase: "search",
            particles: &PARTICLES,
            scores: &[0.1, 0.9, 0.2],
            new_best: (it == 0).then_some(1),
        });
    }
}

fn candidate_frames(dir: &std::path::Path) -> Vec<u64> {
    let mut frames = Vec::new();
    for (_, p) in grasp_store::parts::list_parts(dir, CANDIDATES).unwrap() {
        let f = std::fs::File::open(&p).unwrap();
        for b in parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder::try_new(f).unwrap().build().unwrap() {
            let b = b.unwrap();
            let c = b.column_by_name("frame").unwrap().as_any().downcast_ref::<arrow_array::UInt64Array>().unwrap().clone();
            frames.extend(c.values().iter().copied());
        }
    }
    frames
}

#[test]
fn a_run_round_trips_through_parquet_parts_with_row_groups_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = RunWriter::create(dir.path(), meta(), flush(4, 2), true).unwrap();
    search(&mut w, 0);
    let d = Detected { x: 100.5, y: 200.25, theta: 0.5, w: 40.0, h: 15.0, score: 0.9 };
    w.add_result(&outcome(0, vec![d, d], None)).unwrap();
    w.add_result(&outcome(1, vec![], Some("img1.png: not a PNG".into()))).unwrap();
    w.wait().unwrap();
    assert_eq!(w.candidate_rows(), 12);
    let dir_path = w.dir().to_path_buf();
    let bytes = w.finish().unwrap();
    write_summary(&dir_path, &serde_json::json!({"run": 7})).unwrap();
    assert!(bytes > 0);

    let (rows, groups, files) = count_table(dir.path(), CANDIDATES).unwrap();
    assert_eq!((rows, files), (12, 1));
    assert!(groups >= 3, "row groups of 4 rows: {groups}");
    let res = read_results(dir.path()).unwrap();
    assert_eq!(res.len(), 3);
    assert_eq!(res[0].grasp, Some([100.5, 200.25, 0.5, 15.0, 40.0]));
    assert_eq!((res[1].rank, res[1].top1, res[1].iou), (Some(1), Some(true), None), "outcome() has one IoU, for rank 0");
    assert_eq!(res[0].iou, Some(0.5));
    assert_eq!((res[2].grasp, res[2].top1, res[2].error.as_deref()), (None, None, Some("img1.png: not a PNG")));
    let (_, part) = &grasp_store::parts::list_parts(dir.path(), RESULTS).unwrap()[0];
    let kv = read_kv_metadata(part).unwrap();
    assert!(kv.contains(&("grasp.config".to_string(), "{\"seed\":1}".to_string())), "{kv:?}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join(SUMMARY_FILE)).unwrap()).unwrap();
    assert_eq!(summary["run"], 7);
    // The outcomes read back equal what was written.
    let back = read_outcomes(dir.path()).unwrap();
    assert_eq!(back, vec![outcome(0, vec![d, d], None), outcome(1, vec![], Some("img1.png: not a PNG".into()))]);
}

#[test]
fn a_killed_writer_leaves_readable_parts_and_resume_completes_every_frame_exactly_once() {
    let dir = tempfile::tempdir().unwrap();
    let d = Detected { x: 10.0, y: 20.0, theta: 0.0, w: 30.0, h: 12.0, score: 0.8 };
    // Result groups of 2 frames: frames 0-3 land as parts 0 and 1; frame 4 is buffered and
    // frame 5 is still being searched when the "process dies" (the writer is dropped).
    let mut w = RunWriter::create(dir.path(), meta(), flush(1000, 2), true).unwrap();
    for f in 0..5 {
        search(&mut w, f);
        w.add_result(&outcome(f, vec![d], None)).unwrap();
        // Parts are written in the background: waiting for each keeps them to pairs of 2.
        w.wait().unwrap();
    }
    search(&mut w, 5);
    drop(w);
    // What a death in the middle of a flush leaves: a half-written temporary and a candidates
    // part whose results part never landed.
    std::fs::write(dir.path().join(".results-00002.parquet.tmp"), b"PAR1 half").unwrap();
    std::fs::copy(dir.path().join("candidates-00001.parquet"), dir.path().join("candidates-00002.parquet")).unwrap();

    assert_eq!(frames_in_results(dir.path()).unwrap().into_iter().collect::<Vec<_>>(), vec![0, 1, 2, 3]);
    let mut w = RunWriter::resume(dir.path(), meta(), flush(1000, 2), true).unwrap();
    assert_eq!(w.on_disk().iter().copied().collect::<Vec<_>>(), vec![0, 1, 2, 3]);
    assert!(!dir.path().join(".results-00002.parquet.tmp").exists() && !dir.path().join("candidates-00002.parquet").exists(), "orphans removed");
    for f in [4, 5] {
        search(&mut w, f);
        w.add_result(&outcome(f, vec![d], None)).unwrap();
    }
    w.finish().unwrap();
    let res: Vec<u64> = read_results(dir.path()).unwrap().iter().map(|r| r.frame).collect();
    assert_eq!(res, vec![0, 1, 2, 3, 4, 5], "every frame's result exactly once");
    let mut cand = candidate_frames(dir.path());
    cand.sort();
    assert_eq!(cand, [0u64, 1, 2, 3, 4, 5].iter().flat_map(|&f| [f; 12]).collect::<Vec<_>>(), "every frame's 12 candidates exactly once");
}

#[test]
fn a_new_run_in_an_old_directory_replaces_its_parts() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = RunWriter::create(dir.path(), meta(), flush(1000, 1), true).unwrap();
    for f in 0..3 {
        w.add_result(&outcome(f, vec![], None)).unwrap();
    }
    w.finish().unwrap();
    let mut w = RunWriter::create(dir.path(), meta(), flush(1000, 1), true).unwrap();
    w.add_result(&outcome(9, vec![], None)).unwrap();
    w.finish().unwrap();
    assert_eq!(read_results(dir.path()).unwrap().iter().map(|r| r.frame).collect::<Vec<_>>(), vec![9]);
}

#[test]
fn an_unwritable_run_directory_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("plain-file");
    std::fs::write(&file, "x").unwrap();
    let e = RunWriter::create(&file.join("run"), meta(), flush(4, 2), true).err().unwrap().to_string();
    assert!(e.contains("plain-file"), "{e}");
}

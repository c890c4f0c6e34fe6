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

#[test]
fn a_run_round_trips_through_parquet_with_row_groups_and_metadata() {
    let dir = tempfile::tempdir().unwrap();
    let mut w = RunWriter::create(dir.path(), meta(), 4, 2, true).unwrap();
    let parts = [Grasp::new(1.0, 2.0, 0.1, 10.0, 20.0), Grasp::new(3.0, 4.0, -0.2, 11.0, 21.0), Grasp::new(5.0, 6.0, 0.3, 12.0, 22.0)];
    for it in 0..4 {
        w.add_candidates(&CandidateBatch {
            frame: 0,
            image: "img0",
            camera: 0,
            iteration: it,
            phase: "search",
            particles: &parts,
            scores: &[0.1, 0.9, 0.2],
            new_best: (it == 0).then_some(1),
        })
        .unwrap();
    }
    let d = Detected { x: 100.5, y: 200.25, theta: 0.5, w: 40.0, h: 15.0, score: 0.9 };
    w.add_result(&outcome(0, vec![d, d], None)).unwrap();
    w.add_result(&outcome(1, vec![], Some("img1.png: not a PNG".into()))).unwrap();
    assert_eq!(w.candidate_rows(), 12);
    let dir_path = w.dir().to_path_buf();
    let bytes = w.finish().unwrap();
    write_summary(&dir_path, &serde_json::json!({"run": 7})).unwrap();
    assert!(bytes > 0);

    let (rows, groups) = count_rows(&dir.path().join(CANDIDATES_FILE)).unwrap();
    assert_eq!(rows, 12);
    assert!(groups >= 3, "row groups of 4 rows: {groups}");
    let res = read_results(&dir.path().join(RESULTS_FILE)).unwrap();
    assert_eq!(res.len(), 3);
    assert_eq!(res[0].grasp, Some([100.5, 200.25, 0.5, 15.0, 40.0]));
    assert_eq!((res[1].rank, res[1].top1), (Some(1), Some(true)));
    assert_eq!((res[2].grasp, res[2].top1, res[2].error.as_deref()), (None, None, Some("img1.png: not a PNG")));
    let kv = read_kv_metadata(&dir.path().join(RESULTS_FILE)).unwrap();
    assert!(kv.contains(&("grasp.config".to_string(), "{\"seed\":1}".to_string())), "{kv:?}");
    let summary: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(dir.path().join(SUMMARY_FILE)).unwrap()).unwrap();
    assert_eq!(summary["run"], 7);
}

#[test]
fn an_unwritable_run_directory_is_an_error_naming_it() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("plain-file");
    std::fs::write(&file, "x").unwrap();
    let e = RunWriter::create(&file.join("run"), meta(), 4, 2, true).err().unwrap().to_string();
    assert!(e.contains("plain-file"), "{e}");
}

//! The distributed pipeline over real processes: `grasp run` through a cell of camera-ingest,
//! preprocess, swarm-orchestrator and cnn-scorer processes on iceoryx2, against the in-process
//! `grasp eval`, with Parquet read back by pyarrow and DuckDB, bad images and a killed scorer.

mod common;

use common::*;
use std::path::Path;
use std::process::Command;

fn eval_json(dataset: &Path, out: &Path) -> serde_json::Value {
    eval_report(dataset, &[], out)
}

fn run_json(cell: &str, dataset: &Path, scorers: usize, run_dir: &Path, out: &Path) -> serde_json::Value {
    run_json_with(cell, dataset, scorers, run_dir, out, &[])
}

/// `grasp run` with `extra` flags, and its report.
fn run_json_with(cell: &str, dataset: &Path, scorers: usize, run_dir: &Path, out: &Path, extra: &[&str]) -> serde_json::Value {
    let scorers = scorers.to_string();
    let mut args = vec![
        "run",
        "--cell",
        cell,
        "--dataset",
        dataset.to_str().unwrap(),
        "--scorers",
        &scorers,
        "--out",
        run_dir.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
        "--quiet",
    ];
    args.extend(extra);
    ok(&grasp(&args));
    json(out)
}

fn summary(run_dir: &Path) -> serde_json::Value {
    json(&run_dir.join("run.json"))
}

#[test]
fn run_with_one_and_three_scorers_equals_in_process_eval() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 8, 4);
    let eval = eval_json(&data, &d.path().join("eval.json"));
    for scorers in [1, 3] {
        let run_dir = d.path().join(format!("run{scorers}"));
        let run = run_json("e2e-equiv", &data, scorers, &run_dir, &d.path().join(format!("run{scorers}.json")));
        assert_same_detections(&eval, &run);
        assert_eq!(run["run_dir"], run_dir.canonicalize().unwrap().display().to_string());
        let s = summary(&run_dir);
        assert_eq!(s["frames"], 8);
        assert_eq!(s["scorers_seen"].as_array().unwrap().len(), scorers, "{s}");
        assert!(s["error"].is_null(), "{s}");
    }
}

/// pyarrow and DuckDB (from PyPI, set up by scripts/setup.sh) read the run's files.
#[test]
fn parquet_runs_read_back_with_pyarrow_and_duckdb() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 4, 2);
    let run_dir = d.path().join("run");
    let run = run_json("e2e-parquet", &data, 1, &run_dir, &d.path().join("run.json"));
    let s = summary(&run_dir);
    let script = r#"
import glob, json, sys
import pyarrow.parquet as pq, duckdb
run = sys.argv[1]
cand_parts, res_parts = sorted(glob.glob(f"{run}/candidates*.parquet")), sorted(glob.glob(f"{run}/results*.parquet"))
cand = pq.read_table(cand_parts)
res = pq.read_table(res_parts)
meta = {k.decode(): v.decode() for k, v in pq.read_metadata(res_parts[0]).metadata.items() if not k.startswith(b"ARROW")}
pf = pq.ParquetFile(cand_parts[0])
best = duckdb.sql(sys.argv[2].replace("{run}", run) + " order by frame").fetchall()
top = duckdb.sql(f"select frame, score, x from read_parquet('{run}/results*.parquet') where rank = 0 order by frame").fetchall()
print(json.dumps({
    "cand_rows": cand.num_rows, "cand_cols": cand.schema.names, "res_cols": res.schema.names,
    "compression": pf.metadata.row_group(0).column(0).compression, "meta": meta,
    "best": [b[1] for b in best], "reranked": [b[2] for b in best], "top": [t[1] for t in top], "top_x": [t[2] for t in top],
    "best_flags": duckdb.sql(f"select count(*) from read_parquet('{run}/candidates*.parquet') where best_so_far").fetchall()[0][0],
}))
"#;
    let out = python_script(&python, script, &[run_dir.as_os_str(), std::ffi::OsStr::new(RERANKED_BEST_SQL)]);
    let doc: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(doc["cand_rows"], s["candidate_rows"]);
    for c in ["run_id", "frame", "image", "camera", "iteration", "particle", "x", "y", "theta", "h", "w", "score", "best_so_far"] {
        assert!(doc["cand_cols"].as_array().unwrap().iter().any(|n| n == c), "candidates lack {c}");
    }
    for c in ["rank", "x", "score", "iterations", "evaluations", "latency_ms", "top1", "topk", "pso_w", "pso_c1", "pso_c2"] {
        assert!(doc["res_cols"].as_array().unwrap().iter().any(|n| n == c), "results lack {c}");
    }
    assert_eq!(doc["compression"], "ZSTD");
    let meta = &doc["meta"];
    for k in [
        "grasp.pso.w",
        "grasp.pso.c1",
        "grasp.pso.c2",
        "grasp.pso.swarm_size",
        "grasp.seed",
        "grasp.model_fingerprint",
        "grasp.revision",
        "grasp.detector",
    ] {
        assert!(meta[k].is_string(), "metadata lacks {k}: {meta}");
    }
    assert_eq!(meta["grasp.pso.swarm_size"], run["config"]["pso"]["swarm_size"].to_string());
    // The revision is the checkout's HEAD now, not the one of the first build (build.rs reruns
    // when HEAD moves). Uncommitted changes are not part of it.
    let head = Command::new("git").args(["rev-parse", "--short=12", "HEAD"]).current_dir(env!("CARGO_MANIFEST_DIR")).output().expect("git");
    assert!(head.status.success(), "this test needs the git checkout it was built from");
    assert_eq!(meta["grasp.revision"], String::from_utf8_lossy(&head.stdout).trim(), "revision in the Parquet footer");
    // Each frame's best re-ranked candidate is its top-1 result (the mean is taken in f32 by
    // the detector, in f64 by DuckDB), and the report's top-1 is that grasp.
    let floats = |k: &str| doc[k].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<_>>();
    let (best, top) = (floats("best"), floats("top"));
    assert_eq!(best.len(), top.len(), "a frame without re-ranked candidates: {doc}");
    assert!(best.iter().zip(&top).all(|(b, t)| (b - t).abs() < 1e-6), "best re-ranked {best:?} vs top-1 {top:?}");
    assert!(floats("reranked").iter().all(|&n| n == 5.0), "5 candidates re-ranked per frame: {doc}");
    let xs: Vec<f64> = run["per_image"].as_array().unwrap().iter().map(|p| p["grasps"][0]["x"].as_f64().unwrap()).collect();
    assert_eq!(doc["top_x"].as_array().unwrap().iter().map(|v| v.as_f64().unwrap()).collect::<Vec<_>>(), xs);
    assert!(doc["best_flags"].as_u64().unwrap() >= 4, "every frame has at least one best-so-far row");
}

#[test]
fn a_plain_folder_of_pngs_runs_without_labels() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 3, 2);
    let plain = d.path().join("plain");
    std::fs::create_dir_all(&plain).unwrap();
    for (i, n) in ["pcd0100r.png", "pcd0101r.png", "pcd0102r.png"].iter().enumerate() {
        std::fs::copy(data.join(n), plain.join(format!("shot-{i}.png"))).unwrap();
    }
    // Plain PNGs have no depth: they need the RGB model.
    let rgb = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/graspnet-rgb.gnet");
    let run_dir = d.path().join("run");
    let out = d.path().join("run.json");
    let (p, r, o) = (plain.to_str().unwrap(), run_dir.to_str().unwrap(), out.to_str().unwrap());
    ok(&grasp(&["run", "--cell", "e2e-plain", "--model", rgb, "--dataset", p, "--scorers", "1", "--out", r, "--json", o, "--quiet"]));
    let run = json(&out);
    assert_eq!(run["images"], 0, "nothing to judge without labels");
    let s = summary(&run_dir);
    assert_eq!((s["frames"].as_u64(), s["frames_ok"].as_u64()), (Some(3), Some(3)), "{s}");
    assert!(s["candidate_rows"].as_u64().unwrap() > 0);
    // The default model reads depth: every frame fails, naming its file and what is missing.
    let run_dir = d.path().join("run-rgd");
    let failed = grasp(&["run", "--cell", "e2e-plain", "--dataset", p, "--scorers", "1", "--out", run_dir.to_str().unwrap(), "--quiet"]);
    let s = summary(&run_dir);
    assert_eq!(s["frames_ok"].as_u64(), Some(0), "{s}");
    let why = s["frames_failed"].to_string();
    assert!(why.contains("shot-0.png") && why.contains("depth"), "{why}\n{}", String::from_utf8_lossy(&failed.stderr));
}

#[test]
fn unreadable_images_are_reported_and_the_rest_of_the_run_is_unchanged() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 6, 3);
    let eval_before = eval_json(&data, &d.path().join("before.json"));
    let corrupt = data.join("pcd0101r.png");
    std::fs::write(&corrupt, b"this is not a png").unwrap();
    let truncated = data.join("pcd0104r.png");
    let bytes = std::fs::read(&truncated).unwrap();
    std::fs::write(&truncated, &bytes[..bytes.len() / 3]).unwrap();
    let run_dir = d.path().join("run");
    let run = run_json("e2e-corrupt", &data, 1, &run_dir, &d.path().join("run.json"));
    let skipped: Vec<&str> = run["skipped"].as_array().unwrap().iter().map(|s| s["image"].as_str().unwrap()).collect();
    assert_eq!(skipped, ["pcd0101", "pcd0104"]);
    for s in run["skipped"].as_array().unwrap() {
        assert!(s["error"].as_str().unwrap().contains("r.png"), "error names the file: {s}");
    }
    let s = summary(&run_dir);
    assert_eq!((s["frames"].as_u64(), s["frames_ok"].as_u64()), (Some(6), Some(4)));
    assert!(s["frames_failed"][0]["path"].as_str().unwrap().ends_with("pcd0101r.png"));
    let log = std::fs::read_to_string(run_dir.join("cell.log")).unwrap();
    assert!(log.contains("pcd0101r.png") && log.contains("pcd0104r.png"), "the log names both files:\n{log}");
    // The other four frames are exactly what they were before the damage.
    let kept: Vec<&serde_json::Value> =
        eval_before["per_image"].as_array().unwrap().iter().filter(|p| !skipped.contains(&p["image"].as_str().unwrap())).collect();
    let got = run["per_image"].as_array().unwrap();
    assert_eq!(kept.len(), got.len());
    for (a, b) in kept.iter().zip(got) {
        assert_eq!((&a["image"], &a["grasps"]), (&b["image"], &b["grasps"]));
    }
}

#[test]
fn a_scorer_killed_mid_run_loses_nothing() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 12, 4);
    let eval = eval_json(&data, &d.path().join("eval.json"));
    let cell = "e2e-kill";
    let run_dir = d.path().join("run");
    let out = d.path().join("run.json");
    let mut child = Command::new(bin("grasp"))
        .args([
            "run",
            "--cell",
            cell,
            "--dataset",
            data.to_str().unwrap(),
            "--scorers",
            "3",
            // 3 s at least, so that however fast the machine, the kill lands mid-run.
            "--rate",
            "4",
            "--out",
            run_dir.to_str().unwrap(),
            "--json",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .spawn()
        .unwrap();
    kill_a_busy_scorer(cell, 3, &run_dir);
    let status = child.wait().unwrap();
    assert!(status.success(), "grasp run failed after a scorer was killed: {status}");
    let run = json(&out);
    assert_same_detections(&eval, &run);
    let s = summary(&run_dir);
    assert!(!s["scorers_lost"].as_array().unwrap().is_empty(), "the orchestrator noticed the lost scorer: {s}");
}

/// A scorer cache smaller than the frames in flight makes scorers drop frames that batches
/// still need: they answer UNKNOWN_FRAME, the orchestrator resends, results stay the same.
#[test]
fn frames_dropped_from_a_scorer_cache_are_resent_and_results_do_not_change() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 4, 2);
    let eval = eval_json(&data, &d.path().join("eval.json"));
    let cfg = d.path().join("tiny-cache.toml");
    std::fs::write(&cfg, "cell = \"e2e-cache\"\n[orchestrator]\nframes_in_flight = 4\n[scorer]\ncache_frames = 1\n").unwrap();
    let run_dir = d.path().join("run");
    let out = d.path().join("run.json");
    ok(&grasp(&[
        "run",
        "--config",
        cfg.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
        "--scorers",
        "1",
        "--out",
        run_dir.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
        "--quiet",
    ]));
    assert_same_detections(&eval, &json(&out));
    let s = summary(&run_dir);
    assert!(s["batches_resent"].as_u64().unwrap() > 0, "the tiny cache forced resends: {s}");
}

#[test]
fn a_scorer_that_refuses_every_batch_fails_the_frames_instead_of_hanging_the_run() {
    use grasp_wire::messages::{ScoresHeader, WorkHeader, score_status, work_kind};
    use grasp_wire::{Receiver, Sender, Transport, topics};
    use grasp_wire_iceoryx::Iceoryx;
    let cell = "e2e-refuse";
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 2, 1);
    // The cell without a launcher, and without a real scorer: this test is its only scorer,
    // and it refuses every batch.
    let services = headless_cell(cell);
    let node = Iceoryx::join(cell, &format!("{}refuser", topics::SCORER_NODE_PREFIX)).unwrap();
    let mut work = node.receiver::<WorkHeader>(&topics::work("refuser"), topics::WORK_QOS).unwrap();
    let mut scores = node.sender::<ScoresHeader>(&topics::scores("refuser"), topics::SCORES_QOS).unwrap();
    let report = d.path().join("run.json");
    let mut run = Command::new(bin("grasp"))
        .args(["run", "--cell", cell, "--dataset", data.to_str().unwrap(), "--quiet", "--json", report.to_str().unwrap(), "--out"])
        .arg(d.path().join("run"))
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let start = std::time::Instant::now();
    let mut refused = 0;
    let status = loop {
        if let Some(s) = run.try_wait().unwrap() {
            break s;
        }
        if start.elapsed().as_secs() > 120 {
            let _ = run.kill();
            panic!("grasp run still waiting after 120 s ({refused} batches refused): refused batches go round forever");
        }
        while let Some(h) = work.recv(|h, _| *h).unwrap() {
            if h.kind == work_kind::BATCH {
                let no = ScoresHeader { status: score_status::REJECTED, n: 0, run: h.run, frame: h.frame, batch: h.batch, model: 0, busy_ns: 0 };
                scores.send(&no, 0, |_| {}).unwrap();
                refused += 1;
            }
        }
        node.wait(std::time::Duration::from_millis(1)).unwrap();
    };
    drop(services);
    assert!(status.success(), "grasp run ends normally, reporting the failed frames: {status}");
    // Three refusals per frame, then the frame fails with the reason; the run ends.
    assert_eq!(refused, 2 * 3, "each frame's batch is tried three times");
    let r = json(&report);
    assert_eq!(r["images"], 0, "{r}");
    let skipped = r["skipped"].as_array().unwrap();
    assert_eq!(skipped.len(), 2, "{r}");
    assert!(skipped.iter().all(|s| s["error"].as_str().unwrap().contains("rejected its batch")), "{skipped:?}");
}

/// Processes stopped (SIGTERM, then reaped) when the test ends, also when it fails.
struct Services(Vec<std::process::Child>);

impl Drop for Services {
    fn drop(&mut self) {
        for s in &mut self.0 {
            kill(s.id() as i32, libc::SIGTERM);
            let _ = s.wait();
        }
    }
}

/// Ingest, preprocess and orchestrator of `cell`, without a launcher and without a scorer.
fn headless_cell(cell: &str) -> Services {
    use grasp_wire::topics;
    use grasp_wire_iceoryx::Iceoryx;
    Iceoryx::clean_dead_nodes(cell).unwrap();
    Iceoryx::purge_idle_cell(cell).unwrap();
    let services: Vec<std::process::Child> = ["camera-ingest", "preprocess", "swarm-orchestrator"]
        .iter()
        .map(|b| Command::new(bin(b)).args(["--cell", cell]).stderr(std::process::Stdio::null()).spawn().unwrap())
        .collect();
    wait_for(60, "the orchestrator", || Iceoryx::live_nodes(cell).unwrap().iter().any(|p| p.name == topics::ORCHESTRATOR_NODE));
    Services(services)
}

#[test]
fn a_run_against_a_cell_without_scorers_ends_with_the_reason() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 2, 1);
    let run = |cell: &str, timeout: &str| {
        Command::new(bin("grasp"))
            .args(["run", "--cell", cell, "--dataset", data.to_str().unwrap(), "--quiet", "--no-scorer-timeout", timeout, "--out"])
            .arg(d.path().join(format!("run-{timeout}")))
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .unwrap()
    };
    let finish = |child: std::process::Child, what: &str| {
        let pid = child.id() as i32;
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::spawn(move || tx.send(child.wait_with_output().unwrap()).unwrap());
        rx.recv_timeout(std::time::Duration::from_secs(90)).unwrap_or_else(|_| {
            kill(pid, libc::SIGKILL);
            panic!("grasp run still waiting after 90 s: {what}")
        })
    };
    // No scorer at all: the run gives up after its timeout, naming the cell.
    let services = headless_cell("e2e-noscorer");
    let out = finish(run("e2e-noscorer", "2"), "a cell without scorers");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("has had no scorer for 2 s") && err.contains("e2e-noscorer"), "{err}");
    drop(services);
}

/// Live mode: the camera runs at 5000 frames/s, far faster than one scorer searches (about
/// 25 frames/s on a 2-core Xeon with AMX), so frames must wait however fast the machine. The frames
/// that wait are replaced by newer ones and counted as dropped; every frame that was searched
/// has exactly eval's grasps, and searched + dropped is every frame of the folder.
#[test]
fn a_live_run_drops_the_frames_it_cannot_keep_up_with_and_searches_the_newest() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 30, 4);
    let eval = eval_json(&data, &d.path().join("eval.json"));
    let (run_dir, out) = (d.path().join("run"), d.path().join("run.json"));
    let run = run_json_with("e2e-live", &data, 1, &run_dir, &out, &["--live", "--rate", "5000"]);
    let s = summary(&run_dir);
    let (searched, dropped) = (s["frames"].as_u64().unwrap(), s["frames_dropped"].as_u64().unwrap());
    assert_eq!(searched + dropped, 30, "{s}");
    assert!(dropped > 0, "one scorer kept up with 5000 frames/s? {s}");
    assert!(searched >= 2, "{s}");
    let by_image: std::collections::HashMap<String, serde_json::Value> =
        eval["per_image"].as_array().unwrap().iter().map(|p| (p["image"].as_str().unwrap().to_string(), p["grasps"].clone())).collect();
    let images = run["per_image"].as_array().unwrap();
    assert_eq!(images.len() as u64, searched);
    for p in images {
        assert_eq!(p["grasps"], by_image[p["image"].as_str().unwrap()], "grasps of {}", p["image"]);
    }
    // The last frame is never dropped: nothing newer came to replace it.
    assert_eq!(images.last().unwrap()["image"], eval["per_image"].as_array().unwrap().last().unwrap()["image"]);
}

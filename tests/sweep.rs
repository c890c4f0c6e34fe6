//! `grasp sweep` and `grasp report` end to end: trials through a real cell, trials.parquet read
//! back by pyarrow and DuckDB, resumption (more trials, and after SIGKILL), and the report's
//! pictures decoded.

mod common;

use common::{bin, grasp, json, kill, ok, pids_of, python, python_script, shared_datasets, synth, wait_for};
use std::path::Path;
use std::process::Command;

/// trials.parquet as pyarrow reads it, one JSON object per row, while the sweep may be
/// replacing it. The file is replaced whole (rename), but `pq.read_table(path)` opens a path
/// twice (footer, then data), and a rename in between pairs one file's footer with the next
/// one's bytes; so the bytes are read once and parsed from memory. With pyarrow's thread pools
/// off, as README advises: its threaded read of a buffer aborted at exit far more often (the
/// exit itself is guarded in `python_script`).
fn trials(dir: &Path) -> Vec<serde_json::Value> {
    let q = "import pyarrow as pa, pyarrow.parquet as pq, json, sys; \
             data = open(sys.argv[1] + '/trials.parquet', 'rb').read(); \
             print(json.dumps(pq.read_table(pa.BufferReader(data), use_threads=False, pre_buffer=False).to_pylist()))";
    let out = python_script(&python(), q, &[dir.as_os_str()]);
    serde_json::from_str::<serde_json::Value>(&out).unwrap().as_array().unwrap().clone()
}

fn duckdb(query: &str, dir: &Path) -> String {
    let script = format!("import duckdb, sys; d = sys.argv[1]; print(duckdb.sql(f\"{query}\").fetchall())");
    python_script(&python(), &script, &[dir.as_os_str()]).trim().to_string()
}

fn complete(rows: &[serde_json::Value]) -> usize {
    rows.iter().filter(|r| r["state"] == "complete").count()
}

/// A PNG that decodes, is at least `w` x `h`, and is not blank (many colours, not all white).
fn assert_picture(path: &Path, w: u32, h: u32) {
    let img = image::open(path).unwrap_or_else(|e| panic!("{}: {e}", path.display())).into_rgb8();
    assert!(img.width() >= w && img.height() >= h, "{} is {}x{}", path.display(), img.width(), img.height());
    let colours: std::collections::HashSet<[u8; 3]> = img.pixels().map(|p| p.0).collect();
    assert!(colours.len() > 20, "{} has only {} colours", path.display(), colours.len());
    let white = img.pixels().filter(|p| p.0 == [255, 255, 255]).count();
    assert!((white as f64) < 0.97 * f64::from(img.width() * img.height()), "{} is nearly all white", path.display());
}

/// A grid walked with two trials in flight at once gives, trial by trial, what `grasp eval`
/// gives with that setting (the same top-1 grasp of every image, bit for bit), and DuckDB joins
/// trials.parquet to every trial's results through the hive folders.
#[test]
fn grid_trials_in_flight_together_equal_eval_and_duckdb_joins_them() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 4, 2);
    let out = d.path().join("sweep");
    let fast = ["--swarm-size", "16"];
    let mut args = vec!["sweep", "--cell", "e2e-sweep-grid", "--dataset", data.to_str().unwrap(), "--w-grid", "0.5,0.9", "--c2-grid", "1.2"];
    args.extend(["--iterations", "4", "--parallel", "2", "--out", out.to_str().unwrap(), "--quiet"]);
    args.extend(fast);
    ok(&grasp(&args));
    let rows = trials(&out);
    assert_eq!(rows.len(), 2);
    assert_eq!(complete(&rows), 2, "{rows:?}");
    for r in &rows {
        let w = r["w"].as_f64().unwrap().to_string();
        let e = d.path().join(format!("eval-{w}.json"));
        let mut eargs =
            vec!["eval", "--dataset", data.to_str().unwrap(), "--w", &w, "--c2", "1.2", "--max-iter", "4", "--json", e.to_str().unwrap(), "--quiet"];
        eargs.extend(fast);
        ok(&grasp(&eargs));
        let ev = json(&e);
        assert_eq!((&r["accuracy_top1"], &r["accuracy_topk"]), (&ev["accuracy_top1"], &ev["accuracy_topk"]), "w={w}");
        let dir = r["run_dir"].as_str().unwrap();
        assert!(dir.ends_with(&format!("trials/trial={:04}", r["trial"].as_u64().unwrap())), "{dir}");
        let best = duckdb("select image, x, y, theta from read_parquet('{d}/results*.parquet') where rank = 0 order by image", Path::new(dir));
        let from_eval: Vec<String> = ev["per_image"]
            .as_array()
            .unwrap()
            .iter()
            .map(|p| {
                format!(
                    "('{}', {:?}, {:?}, {:?})",
                    p["image"].as_str().unwrap(),
                    p["grasps"][0]["x"].as_f64().unwrap(),
                    p["grasps"][0]["y"].as_f64().unwrap(),
                    p["grasps"][0]["theta"].as_f64().unwrap()
                )
            })
            .collect();
        assert_eq!(best, format!("[{}]", from_eval.join(", ")), "w={w}: the trial's top-1 grasps are eval's");
    }
    let joined = duckdb(
        "select t.trial, t.w, count(distinct r.frame), min(r.pso_w) from read_parquet('{d}/trials.parquet') t join read_parquet('{d}/trials/*/results*.parquet', hive_partitioning = true) r on r.trial = t.trial group by all order by 1",
        &out,
    );
    assert_eq!(joined, "[(0, 0.5, 4, 0.5), (1, 0.9, 4, 0.9)]");
}

/// The acceptance on the Cornell sample: 3 random trials, then 5 with the first 3 rows
/// untouched, a different space refused, and the report's plots.
#[test]
fn a_random_sweep_on_cornell_grows_without_touching_finished_trials_and_reports() {
    let cornell = shared_datasets().join("cornell-sample");
    let d = tempfile::tempdir().unwrap();
    let out = d.path().join("sw");
    let sweep = |trials: &str, w: &str| {
        let args = [
            "sweep",
            "--cell",
            "e2e-sweep-cornell",
            "--search",
            "random",
            "--trials",
            trials,
            "--w",
            w,
            "--c1",
            "1.0:2.0",
            "--c2",
            "1.0,1.5,2.0",
            "--seed",
            "5",
            "--dataset",
            cornell.to_str().unwrap(),
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ];
        grasp(&args)
    };
    ok(&sweep("3", "0.4:0.9"));
    let first = trials(&out);
    assert_eq!((first.len(), complete(&first)), (3, 3), "{first:?}");
    for r in &first {
        let (w, c1, c2) = (r["w"].as_f64().unwrap(), r["c1"].as_f64().unwrap(), r["c2"].as_f64().unwrap());
        assert!((0.4..=0.9).contains(&w) && (1.0..=2.0).contains(&c1) && [1.0, 1.5, 2.0].contains(&c2), "{r}");
        assert!(r["accuracy_top1"].as_f64().unwrap() > 0.3 && r["images_per_second"].as_f64().unwrap() > 0.0, "{r}");
        assert_eq!(r["evaluations_per_image_mean"].as_f64().map(|e| e > 0.0), Some(true));
    }
    ok(&sweep("5", "0.4:0.9"));
    let more = trials(&out);
    assert_eq!((more.len(), complete(&more)), (5, 5));
    assert_eq!(&more[..3], &first[..], "the first 3 trials are neither rerun nor changed");
    let other = sweep("6", "0.4:0.8");
    assert!(!other.status.success());
    let e = String::from_utf8_lossy(&other.stderr);
    assert!(e.contains("holds another sweep") && e.contains("space"), "{e}");
    assert_eq!(trials(&out), more, "a refused sweep changes nothing");

    ok(&grasp(&["report", out.to_str().unwrap()]));
    let html = std::fs::read_to_string(out.join("report/index.html")).unwrap();
    let pngs: Vec<String> = html.split("<img src=\"").skip(1).map(|s| s.split('"').next().unwrap().to_string()).collect();
    for want in ["accuracy-w.png", "accuracy-c1.png", "accuracy-c2.png", "heatmap-w-c1.png", "pareto.png"] {
        assert!(pngs.iter().any(|p| p == want), "{want} not on the page: {pngs:?}");
    }
    for p in &pngs {
        assert_picture(&out.join("report").join(p), 300, 200);
    }
    // The page itself, as a browser shows it.
    let shot = d.path().join("page.png");
    let chromium = Command::new("chromium")
        .args(["--headless", "--no-sandbox", "--disable-gpu", "--hide-scrollbars", "--window-size=1200,1800"])
        .arg(format!("--screenshot={}", shot.display()))
        .arg(format!("file://{}", out.join("report/index.html").display()))
        .output()
        .expect("chromium is not installed: scripts/setup.sh installs it from Debian's packages");
    assert!(chromium.status.success(), "chromium: {}", String::from_utf8_lossy(&chromium.stderr));
    assert_picture(&shot, 1200, 1800);
}

/// A sweep SIGKILLed while a trial runs: the same command finishes it, rerunning only the
/// unfinished trials and leaving the finished rows as they were.
#[test]
fn a_killed_sweep_resumes_without_rerunning_finished_trials() {
    let cell = "e2e-sweep-kill";
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 24, 3);
    let out = d.path().join("sw");
    let args = [
        "sweep",
        "--cell",
        cell,
        "--search",
        "random",
        "--trials",
        "4",
        "--parallel",
        "1",
        "--w",
        "0.4:0.9",
        "--seed",
        "3",
        "--dataset",
        data.to_str().unwrap(),
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    let mut child = Command::new(bin("grasp")).args(args).stdout(std::process::Stdio::null()).stderr(std::process::Stdio::null()).spawn().unwrap();
    let mut before = Vec::new();
    wait_for(300, "a first finished trial", || {
        if out.join("trials.parquet").is_file() {
            before = trials(&out);
        }
        complete(&before) >= 1
    });
    kill(child.id() as i32, libc::SIGKILL);
    child.wait().unwrap();
    let before: Vec<serde_json::Value> = before.into_iter().filter(|r| r["state"] == "complete").collect();
    assert!(before.len() < 4, "the sweep ended before it could be killed");
    // The cell dies with its launcher (PR_SET_PDEATHSIG).
    wait_for(30, "the killed sweep's cell to go", || pids_of("swarm-orchestrator", cell).is_empty());
    ok(&grasp(&args));
    let after = trials(&out);
    assert_eq!((after.len(), complete(&after)), (4, 4), "{after:?}");
    for r in &before {
        assert!(after.contains(r), "finished trial {} changed or vanished", r["trial"]);
    }
}

/// TPE: random for its first 4 finished trials, then proposals from them, all inside the space.
#[test]
fn a_tpe_sweep_stays_inside_its_space() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 3, 1);
    let out = d.path().join("sw");
    let space = d.path().join("space.toml");
    std::fs::write(&space, "w = \"0.3:0.9\"\nswarm_size = \"8:24\"\niterations = [2, 3]\n").unwrap();
    let args = [
        "sweep",
        "--cell",
        "e2e-sweep-tpe",
        "--search",
        "tpe",
        "--trials",
        "6",
        "--parallel",
        "2",
        "--space",
        space.to_str().unwrap(),
        "--objective",
        "topk",
        "--dataset",
        data.to_str().unwrap(),
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ];
    ok(&grasp(&args));
    let rows = trials(&out);
    assert_eq!((rows.len(), complete(&rows)), (6, 6));
    for r in &rows {
        let (w, s, it) = (r["w"].as_f64().unwrap(), r["swarm_size"].as_u64().unwrap(), r["iterations"].as_u64().unwrap());
        assert!((0.3..=0.9).contains(&w) && (8..=24).contains(&s) && [2, 3].contains(&it), "{r}");
        assert_eq!(r["objective"], r["accuracy_topk"], "--objective topk");
    }
    let bad = d.path().join("bad.toml");
    std::fs::write(&bad, "w = \"0.3:0.9\"\nwarm = 2\n").unwrap();
    let o = grasp(&["sweep", "--space", bad.to_str().unwrap(), "--dataset", data.to_str().unwrap(), "--out", d.path().join("x").to_str().unwrap()]);
    let e = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && e.contains("bad.toml") && e.contains("line 2") && e.contains("warm"), "{e}");
}

/// A run's report: convergence, hit/miss scores and the worst frames, each a real picture.
#[test]
fn a_run_report_draws_convergence_scores_and_the_worst_frames() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 8, 2);
    let run = d.path().join("run");
    // A tiny search misses some frames: the worst-frames sheet has something to show.
    let args = [
        "run",
        "--cell",
        "e2e-report-run",
        "--dataset",
        data.to_str().unwrap(),
        "--swarm-size",
        "6",
        "--max-iter",
        "2",
        "--quiet",
        "--out",
        run.to_str().unwrap(),
    ];
    ok(&grasp(&args));
    ok(&grasp(&["report", run.to_str().unwrap()]));
    let html = std::fs::read_to_string(run.join("report/index.html")).unwrap();
    for p in ["convergence.png", "scores.png", "worst.png"] {
        assert!(html.contains(&format!("src=\"{p}\"")), "{p} not on the page");
        assert_picture(&run.join("report").join(p), 300, 200);
    }
    let o = grasp(&["report", d.path().to_str().unwrap()]);
    assert!(!o.status.success() && String::from_utf8_lossy(&o.stderr).contains("neither a sweep"), "{o:?}");
}

/// Waves of one trial each (`--parallel 1`): the second trial's first batches come from the
/// first trial's (same seed and swarm size, same prepared frames), and every grasp is the one
/// scoring them again gives.
#[test]
fn first_batches_carry_from_one_wave_to_the_next_without_changing_a_grasp() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 4, 2);
    let sweep = |out: &Path, extra: &[&str]| {
        let mut args =
            vec!["sweep", "--cell", "e2e-sweep-carry", "--w-grid", "0.5,0.9", "--swarm-size", "16", "--iterations", "3", "--parallel", "1"];
        args.extend(["--dataset", data.to_str().unwrap(), "--quiet", "--out", out.to_str().unwrap()]);
        args.extend(extra);
        let o = grasp(&args);
        ok(&o);
        String::from_utf8_lossy(&o.stderr).to_string()
    };
    let (shared, alone) = (d.path().join("shared"), d.path().join("alone"));
    let log = sweep(&shared, &[]);
    // 4 frames x one 16-particle first batch, reused by the second trial.
    assert!(log.contains("sweep: 64 of the"), "{log}");
    sweep(&alone, &["--no-shared-work"]);
    let rows = |dir: &Path| {
        duckdb(
            "select trial, frame, rank, x, y, theta, score from read_parquet('{d}/trials/*/results*.parquet', hive_partitioning = true) order by all",
            dir,
        )
    };
    assert_eq!(rows(&shared), rows(&alone));
}

//! Crash-safe runs: the swarm-orchestrator is SIGKILLed in the middle of `grasp run`. In a cell
//! that may not restart it, what the run had finished stays readable (DuckDB over the globs)
//! and `grasp run --resume` finishes it; in a cell whose launcher restarts it, the new
//! orchestrator resumes the job by itself. Either way every frame's rows are there exactly once
//! with the grasps of `grasp eval`.

mod common;

use common::*;
use std::path::Path;
use std::process::Command;

/// Results reach disk every two frames or within 50 ms, so a kill finds some frames durable.
const CELL_CONFIG: &str = "cell = \"e2e-resume\"\nscorers = 1\n[orchestrator]\nresult_row_group = 2\nflush_ms = 50\n";
/// Added to it: a launcher that stops the cell when anything dies (the whole-cell crash).
const NO_RESTART: &str = "[supervisor]\nrestart = \"never\"\n";

fn duckdb(python: &str, run_dir: &Path, query: &str) -> String {
    let script = format!("import duckdb, sys; run = sys.argv[1]; print(duckdb.sql(f\"{query}\").fetchall())");
    python_script(python, &script, &[run_dir.as_os_str()]).trim().to_string()
}

fn result_parts(run_dir: &Path) -> usize {
    std::fs::read_dir(run_dir).map_or(0, |d| d.flatten().filter(|e| e.file_name().to_string_lossy().starts_with("results-")).count())
}

#[test]
fn a_run_whose_orchestrator_was_killed_resumes_to_the_same_grasps_with_every_frame_once() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 16, 4);
    let eval = eval_report(&data, &[], &d.path().join("eval.json"));
    let config = d.path().join("cell.toml");
    std::fs::write(&config, format!("{CELL_CONFIG}{NO_RESTART}")).unwrap();
    let run_dir = d.path().join("run");
    // Replayed at 8 frames/s so that the kill lands mid-run.
    let mut child = grasp_run(&config, &data, &run_dir, &["--rate", "8"]).spawn().unwrap();
    wait_for(120, "frames on disk", || result_parts(&run_dir) >= 1);
    let orchestrator = pids_of("swarm-orchestrator", "e2e-resume");
    assert_eq!(orchestrator.len(), 1, "one orchestrator in the cell");
    kill(orchestrator[0], libc::SIGKILL);
    let status = child.wait().unwrap();
    assert!(!status.success(), "grasp run must fail when its orchestrator dies");
    assert!(!run_dir.join("run.json").exists(), "the run did not end");

    // After the crash: the finished frames are readable, each once, with all their candidates.
    let done = duckdb(&python, &run_dir, "select count(*), count(distinct frame) from read_parquet('{run}/results*.parquet') where rank = 0");
    let counts: Vec<u64> = done.trim_matches(|c| "[()]".contains(c)).split(',').map(|v| v.trim().parse().unwrap()).collect();
    assert!(counts[0] >= 1 && counts[0] < 16, "some frames, not all, are durable: {done}");
    assert_eq!(counts[0], counts[1], "each durable frame once: {done}");

    let out = d.path().join("resumed.json");
    ok(&grasp(&["run", "--config", config.to_str().unwrap(), "--resume", run_dir.to_str().unwrap(), "--json", out.to_str().unwrap(), "--quiet"]));
    let resumed = json(&out);
    assert_same_detections(&eval, &resumed);
    let s = json(&run_dir.join("run.json"));
    assert_eq!((s["frames"].as_u64(), s["frames_resumed"].as_u64()), (Some(16), Some(counts[0])), "{s}");

    // Every frame's rows exactly once: one rank-0 result per frame, no candidate twice.
    let rows = duckdb(&python, &run_dir, "select count(*), count(distinct frame) from read_parquet('{run}/results*.parquet') where rank = 0");
    assert_eq!(rows, "[(16, 16)]");
    let cand = duckdb(
        &python,
        &run_dir,
        "select count(*) = count(distinct (frame, iteration, phase, particle)), count(distinct frame) from read_parquet('{run}/candidates*.parquet')",
    );
    assert_eq!(cand, "[(True, 16)]");
    // The earlier attempt's candidates and the resumed ones agree with the results: each
    // frame's best re-ranked candidate is its top-1 grasp's score.
    let agree = duckdb(
        &python,
        &run_dir,
        &format!(
            "select count(*) from ({RERANKED_BEST_SQL}) c join (select frame, score from read_parquet('{{run}}/results*.parquet') \
             where rank = 0) r using (frame) where abs(c.s - r.score) < 1e-6"
        ),
    );
    assert_eq!(agree, "[(16,)]");
}

/// `grasp run` in a cell it started with the default policy: the orchestrator is SIGKILLed
/// twice mid-run, the launcher restarts it each time, the new one resumes the job, and the run
/// ends on its own with every frame once and eval's grasps.
#[test]
fn a_restarted_orchestrator_resumes_its_job_and_the_run_ends_as_if_nothing_happened() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 24, 4);
    let eval = eval_report(&data, &[], &d.path().join("eval.json"));
    let config = d.path().join("cell.toml");
    std::fs::write(&config, CELL_CONFIG.replace("e2e-resume", "e2e-restart")).unwrap();
    let (run_dir, out) = (d.path().join("run"), d.path().join("run-report.json"));
    // 4 frames/s: the 24 frames take 6 s, time for two kills.
    let mut child = KillOnDrop(
        Command::new(bin("grasp"))
            .args(["run", "--config", config.to_str().unwrap(), "--dataset", data.to_str().unwrap(), "--rate", "4"])
            .args(["--out", run_dir.to_str().unwrap(), "--json", out.to_str().unwrap(), "--quiet"])
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut killed = Vec::new();
    for parts in [1, 4] {
        wait_for(120, "frames on disk", || result_parts(&run_dir) >= parts);
        let mut now = Vec::new();
        // The restarted orchestrator is a new process.
        wait_for(60, "a (new) orchestrator", || {
            now = pids_of("swarm-orchestrator", "e2e-restart").into_iter().filter(|p| !killed.contains(p)).collect();
            now.len() == 1
        });
        assert!(!run_dir.join("run.json").exists(), "the run ended before the kill");
        kill(now[0], libc::SIGKILL);
        killed.push(now[0]);
    }
    let status = child.0.wait().unwrap();
    assert!(status.success(), "grasp run must finish: its orchestrator was restarted");
    let log = std::fs::read_to_string(run_dir.join("cell.log")).unwrap_or_default();
    assert!(log.contains("resuming the job that was running"), "the new orchestrator resumed: {log}");
    assert_same_detections(&eval, &json(&out));
    let s = json(&run_dir.join("run.json"));
    assert_eq!(s["frames"].as_u64(), Some(24), "{s}");
    assert!(s["frames_resumed"].as_u64().unwrap() >= 1, "{s}");
    let rows = duckdb(&python, &run_dir, "select count(*), count(distinct frame) from read_parquet('{run}/results*.parquet') where rank = 0");
    assert_eq!(rows, "[(24, 24)]");
    let cand = duckdb(
        &python,
        &run_dir,
        "select count(*) = count(distinct (frame, iteration, phase, particle)) from read_parquet('{run}/candidates*.parquet')",
    );
    assert_eq!(cand, "[(True,)]");
}

#[test]
fn resuming_a_folder_that_is_not_a_run_names_it() {
    let d = tempfile::tempdir().unwrap();
    let out = grasp(&["run", "--resume", d.path().to_str().unwrap(), "--quiet"]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("job.json") && err.contains(d.path().to_str().unwrap()), "{err}");
}

//! Soak: frames replayed through one cell, run after run, while a scorer is SIGKILLed every
//! two seconds (the launcher restarts each). No frame may be lost or duplicated, every run must
//! give eval's grasps, and no process's memory may grow. `GRASP_SOAK_FRAMES` sets the total
//! (600 by default, which CI runs; the closing note's figures are from 5000), and the RSS of
//! every process over time is written to `$GRASP_SOAK_RSS` when set.

mod common;

use common::*;
use std::collections::BTreeMap;
use std::process::Command;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

const CELL: &str = "e2e-soak";
const ROLES: [&str; 4] = ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"];

fn rss_kb(pid: i32) -> Option<u64> {
    let s = std::fs::read_to_string(format!("/proc/{pid}/status")).ok()?;
    s.lines().find_map(|l| l.strip_prefix("VmRSS:")).and_then(|v| v.split_whitespace().next()?.parse().ok())
}

/// (seconds since start, role, pid, RSS kB).
type Sample = (f64, &'static str, i32, u64);

/// Samples every process of the cell every 500 ms until `stop`.
fn sample_rss(stop: Arc<AtomicBool>, out: Arc<Mutex<Vec<Sample>>>) {
    let start = Instant::now();
    while !stop.load(Ordering::Relaxed) {
        for role in ROLES {
            for pid in pids_of(role, CELL) {
                if let Some(kb) = rss_kb(pid) {
                    out.lock().unwrap().push((start.elapsed().as_secs_f64(), role, pid, kb));
                }
            }
        }
        // The sampling period, not a wait for anything.
        std::thread::sleep(Duration::from_millis(500));
    }
}

#[test]
fn a_soak_with_scorers_killed_every_two_seconds_loses_no_frame_and_grows_no_memory() {
    let python = python();
    let target: usize = std::env::var("GRASP_SOAK_FRAMES").ok().and_then(|v| v.parse().ok()).unwrap_or(600);
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    let images = 100;
    synth(&data, images, 5);
    let search = ["--swarm-size", "12", "--max-iter", "3"];
    let mut eargs = search.to_vec();
    eargs.extend(["--workers", "1"]);
    let eval = eval_report(&data, &eargs, &d.path().join("eval.json"));
    let config = d.path().join("cell.toml");
    std::fs::write(&config, format!("cell = \"{CELL}\"\nscorers = 2\n[supervisor]\nmax_restarts = 100000\n")).unwrap();
    let _cell = KillOnDrop(
        Command::new(bin("grasp"))
            .args(["up", "--config", config.to_str().unwrap()])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap(),
    );
    wait_for(120, "the cell", || pids_of("cnn-scorer", CELL).len() == 2 && pids_of("swarm-orchestrator", CELL).len() == 1);

    let stop = Arc::new(AtomicBool::new(false));
    let samples = Arc::new(Mutex::new(Vec::new()));
    let sampler = {
        let (stop, samples) = (stop.clone(), samples.clone());
        std::thread::spawn(move || sample_rss(stop, samples))
    };
    let killer = {
        let stop = stop.clone();
        std::thread::spawn(move || {
            let mut kills = 0u32;
            while !stop.load(Ordering::Relaxed) {
                // The kill cadence, not a wait for anything.
                std::thread::sleep(Duration::from_secs(2));
                let live = pids_of("cnn-scorer", CELL);
                if let Some(&pid) = live.get(kills as usize % live.len().max(1)) {
                    kill(pid, libc::SIGKILL);
                    kills += 1;
                }
            }
            kills
        })
    };

    let (mut frames, mut runs) = (0, 0);
    let started = Instant::now();
    while frames < target {
        let (dir, out) = (d.path().join(format!("runs/run-{runs:03}")), d.path().join(format!("run-{runs:03}.json")));
        let mut args = vec![
            "run",
            "--cell",
            CELL,
            "--dataset",
            data.to_str().unwrap(),
            "--out",
            dir.to_str().unwrap(),
            "--json",
            out.to_str().unwrap(),
            "--quiet",
        ];
        args.extend(search);
        ok(&grasp(&args));
        assert_same_detections(&eval, &json(&out));
        frames += images;
        runs += 1;
    }
    let wall = started.elapsed().as_secs_f64();
    stop.store(true, Ordering::Relaxed);
    let kills = killer.join().unwrap();
    sampler.join().unwrap();
    // One every 2 s, less the rounds that found no scorer up (both restarting).
    assert!(f64::from(kills) >= (wall / 4.0).max(1.0), "{kills} kills in {wall:.0} s");

    // Every frame of every run exactly once, over all runs' files.
    let q = "import duckdb, sys; print(duckdb.sql(f\"select count(*), count(distinct (run_id, frame)), count(distinct run_id) from read_parquet('{sys.argv[1]}/*/results*.parquet') where rank = 0\").fetchall())";
    let counted = python_script(&python, q, &[d.path().join("runs").as_os_str()]);
    assert_eq!(counted.trim(), format!("[({frames}, {frames}, {runs})]"));

    // Memory: per role, the largest RSS of the last third of the soak against the first third.
    let samples = samples.lock().unwrap();
    if let Ok(path) = std::env::var("GRASP_SOAK_RSS") {
        let csv: String = samples.iter().map(|(t, r, p, kb)| format!("{t:.1},{r},{p},{kb}\n")).collect();
        std::fs::write(&path, format!("seconds,role,pid,rss_kb\n{csv}")).unwrap();
    }
    let end = samples.last().map_or(0.0, |s| s.0);
    let mut by_role: BTreeMap<&str, (u64, u64, u64)> = BTreeMap::new();
    for &(t, role, _, kb) in samples.iter() {
        let e = by_role.entry(role).or_default();
        if t < end / 3.0 {
            e.0 = e.0.max(kb);
        } else if t > 2.0 * end / 3.0 {
            e.1 = e.1.max(kb);
        }
        e.2 = e.2.max(kb);
    }
    println!("soak: {frames} frames in {runs} runs, {wall:.0} s, {kills} scorers killed; RSS max kB (first third / last third / whole):");
    for (role, (first, last, max)) in &by_role {
        println!("  {role:<20} {first:>8} {last:>8} {max:>8}");
    }
    assert_eq!(by_role.len(), ROLES.len(), "every role was sampled: {by_role:?}");
    for (role, (first, last, _)) in &by_role {
        assert!(*last <= first + first / 4 + 16 * 1024, "{role}: RSS grew from {first} kB to {last} kB");
    }
}

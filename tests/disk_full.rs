//! Storage faults end to end, on a real filesystem that fills up: a tmpfs of half the size a
//! run needs (mounting it needs root, as CI runs). A full disk fails the run cleanly, its
//! run.json says what is on disk (what DuckDB counts), and `grasp run --resume` completes it to
//! the grasps of `grasp eval`, every frame's rows once; a disk that frees up while the run
//! waits loses nothing; a run directory deleted mid-run is a clear error, not a panic.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

const FRAMES: u64 = 24;

/// Parts every 4 frames or 50 ms, so the disk fills mid-run.
fn cell_config(dir: &Path, cell: &str, retry_ms: u64) -> PathBuf {
    let p = dir.join(format!("{cell}.toml"));
    let text = format!("cell = \"{cell}\"\nscorers = 2\n[orchestrator]\nresult_row_group = 4\nflush_ms = 50\nstore_retry_ms = {retry_ms}\n");
    std::fs::write(&p, text).unwrap();
    p
}

/// A tmpfs mounted for the test, unmounted when dropped.
struct Tmpfs(PathBuf);

impl Tmpfs {
    fn mount(dir: &Path, bytes: u64) -> Tmpfs {
        std::fs::create_dir_all(dir).unwrap();
        let o = Command::new("mount").args(["-t", "tmpfs", "-o", &format!("size={bytes}"), "tmpfs"]).arg(dir).output().unwrap();
        assert!(o.status.success(), "this test mounts a small tmpfs, which needs root: mount said {}", String::from_utf8_lossy(&o.stderr));
        Tmpfs(dir.to_path_buf())
    }

    fn resize(&self, bytes: u64) {
        let o = Command::new("mount").args(["-o", &format!("remount,size={bytes}")]).arg(&self.0).output().unwrap();
        assert!(o.status.success(), "remount: {}", String::from_utf8_lossy(&o.stderr));
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg("-l").arg(&self.0).status();
    }
}

/// Half the bytes of a whole run's Parquet files (a reference run on a disk with room, in a
/// cell of its own), in whole pages: the disk then fills up part-way through the run, whatever
/// the data.
fn half_a_run(data: &Path, dir: &Path, cell: &str) -> u64 {
    let run = dir.join("reference");
    let config = cell_config(dir, &format!("{cell}-reference"), 1000);
    ok(&grasp(&["run", "--config", config.to_str().unwrap(), "--dataset", data.to_str().unwrap(), "--out", run.to_str().unwrap(), "--quiet"]));
    let bytes: u64 = std::fs::read_dir(&run)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().ends_with(".parquet"))
        .map(|e| e.metadata().unwrap().len())
        .sum();
    (bytes / 2).div_ceil(4096) * 4096
}

fn duckdb(python: &str, run_dir: &Path, query: &str) -> String {
    let script = format!("import duckdb, sys; run = sys.argv[1]; print(duckdb.sql(f\"{query}\").fetchall())");
    python_script(python, &script, &[run_dir.as_os_str()]).trim().to_string()
}

fn numbers(s: &str) -> Vec<u64> {
    s.trim_matches(|c| "[()]".contains(c))
        .split(',')
        .filter(|v| !v.trim().is_empty())
        .map(|v| v.trim().parse().unwrap_or_else(|e| panic!("{s}: {e}")))
        .collect()
}

/// The frames with results, and candidate rows, as DuckDB counts them; and the frames whose
/// candidates are not exactly their evaluations (the invariant says none).
fn on_disk(python: &str, run: &Path) -> (u64, u64, u64) {
    let frames = numbers(&duckdb(python, run, "select count(distinct frame) from read_parquet('{run}/results*.parquet')"))[0];
    let rows = numbers(&duckdb(python, run, "select count(*) from read_parquet('{run}/candidates*.parquet')"))[0];
    let broken = numbers(&duckdb(
        python,
        run,
        "select count(*) from (select frame, any_value(evaluations) e from read_parquet('{run}/results*.parquet') group by frame) r \
         left join (select frame, count(*) n from read_parquet('{run}/candidates*.parquet') group by frame) c using (frame) \
         where coalesce(c.n, 0) <> r.e",
    ))[0];
    (frames, rows, broken)
}

/// Every frame's rows exactly once, each frame with all its candidates.
fn assert_complete(python: &str, run: &Path) {
    let rows =
        duckdb(python, run, "select count(*), count(distinct frame) from read_parquet('{run}/results*.parquet') where rank = 0 or rank is null");
    assert_eq!(numbers(&rows), vec![FRAMES, FRAMES], "one best (or empty) result per frame");
    let dup =
        duckdb(python, run, "select count(*) - count(distinct (frame, iteration, phase, particle)) from read_parquet('{run}/candidates*.parquet')");
    assert_eq!(numbers(&dup), vec![0], "no candidate twice");
    assert_eq!(on_disk(python, run).2, 0, "every frame has all its candidates");
}

/// What the two full-disk tests start from: synthetic data, `grasp eval`'s report on it, the
/// cell's config, and a tmpfs of half a run's size.
struct Setup {
    python: String,
    d: tempfile::TempDir,
    data: PathBuf,
    eval: serde_json::Value,
    config: PathBuf,
    small: Tmpfs,
}

fn setup(cell: &str, retry_ms: u64) -> Setup {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, FRAMES as usize, 4);
    let eval = eval_report(&data, &[], &d.path().join("eval.json"));
    let config = cell_config(d.path(), cell, retry_ms);
    let small = Tmpfs::mount(&d.path().join("small"), half_a_run(&data, d.path(), cell));
    Setup { python, d, data, eval, config, small }
}

#[test]
fn a_full_disk_fails_the_run_truthfully_and_resume_completes_it_with_the_grasps_of_eval() {
    // Writes are retried for 1 s only: the disk stays full.
    let Setup { python, d, data, eval, config, small } = setup("e2e-disk-full", 1000);
    let run = small.0.join("run");

    let o = grasp(&["run", "--config", config.to_str().unwrap(), "--dataset", data.to_str().unwrap(), "--out", run.to_str().unwrap(), "--quiet"]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a run whose disk is full must fail: {err}");
    assert!(err.contains("No space left on device") && err.contains("--resume"), "the error says why and what to run: {err}");
    assert!(!err.contains("panicked"), "{err}");

    // run.json tells what the files hold.
    let s = json(&run.join("run.json"));
    let (frames, rows, broken) = on_disk(&python, &run);
    assert_eq!(broken, 0, "a frame with results on disk has all its candidates there");
    assert!(frames < FRAMES, "the disk was full before the end: {frames} frames on disk");
    assert_eq!(s["frames"].as_u64(), Some(FRAMES), "{s}");
    assert_eq!(s["frames_written"].as_u64(), Some(frames), "{s}");
    assert_eq!(s["frames_unwritten"].as_u64(), Some(FRAMES - frames), "{s}");
    assert_eq!(s["frames_ok"].as_u64(), Some(frames), "{s}");
    assert_eq!(s["candidate_rows"].as_u64(), Some(rows), "{s}");
    assert!(s["error"].as_str().is_some_and(|e| e.contains("No space left on device")), "{s}");

    // Room again: the resume searches every frame not wholly on disk.
    small.resize(64 << 20);
    let out = d.path().join("resumed.json");
    let o = grasp(&["run", "--config", config.to_str().unwrap(), "--resume", run.to_str().unwrap(), "--json", out.to_str().unwrap(), "--quiet"]);
    ok(&o);
    assert_same_detections(&eval, &json(&out));
    let s = json(&run.join("run.json"));
    assert_eq!((s["frames"].as_u64(), s["frames_resumed"].as_u64(), s["frames_written"].as_u64()), (Some(FRAMES), Some(frames), Some(FRAMES)), "{s}");
    assert_complete(&python, &run);
}

/// `grasp up` with its log (the services' logs) in `log`, outside the small disk; stopped when
/// dropped, so that a failed test leaves no cell behind.
struct Cell(Child);

impl Cell {
    fn up(config: &Path, log: &Path) -> Cell {
        let f = std::fs::File::create(log).unwrap();
        Cell(Command::new(bin("grasp")).args(["up", "--config", config.to_str().unwrap()]).stdout(Stdio::null()).stderr(f).spawn().unwrap())
    }

    fn stop(mut self) {
        kill(self.0.id() as i32, libc::SIGTERM);
        assert!(self.0.wait().unwrap().success(), "the cell stops cleanly");
    }
}

impl Drop for Cell {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            kill(self.0.id() as i32, libc::SIGTERM);
            let _ = self.0.wait();
        }
    }
}

fn services(cell: &str) -> usize {
    ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"].iter().map(|b| pids_of(b, cell).len()).sum()
}

#[test]
fn a_disk_that_frees_up_while_the_run_waits_loses_nothing() {
    let cell_name = "e2e-disk-frees";
    // Writes are retried for up to 5 minutes: far longer than the test takes to free the disk.
    let Setup { python, d, data, eval, config, small } = setup(cell_name, 300_000);
    let log = d.path().join("cell.log");
    let cell = Cell::up(&config, &log);
    wait_for(120, "the cell's services", || services(cell_name) == 5);

    let run = small.0.join("run");
    let out = d.path().join("run.json");
    let mut job = grasp_run(&config, &data, &run, &["--json", out.to_str().unwrap()]).stdout(Stdio::null()).stderr(Stdio::piped()).spawn().unwrap();
    // The orchestrator says when a write failed and it stopped taking frames.
    wait_for(300, "the run to stall on the full disk", || {
        assert!(
            job.try_wait().unwrap().is_none(),
            "the run ended before it stalled; the cell's log:\n{}",
            std::fs::read_to_string(&log).unwrap_or_default()
        );
        std::fs::read_to_string(&log).unwrap_or_default().contains("taking no new frames")
    });
    small.resize(64 << 20);
    let status = job.wait().unwrap();
    let mut err = String::new();
    std::io::Read::read_to_string(job.stderr.as_mut().unwrap(), &mut err).unwrap();
    assert!(status.success(), "the run recovers once the disk has room: {err}");
    assert!(std::fs::read_to_string(&log).unwrap().contains("writes succeed again"));
    assert_same_detections(&eval, &json(&out));
    let s = json(&run.join("run.json"));
    assert_eq!((s["frames_written"].as_u64(), s["frames_unwritten"].as_u64(), s["error"].as_str()), (Some(FRAMES), Some(0), None), "{s}");
    assert_complete(&python, &run);
    cell.stop();
}

#[test]
fn a_run_directory_deleted_mid_run_is_a_clear_error_and_the_cell_takes_the_next_job() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, FRAMES as usize, 4);
    let cell_name = "e2e-disk-gone";
    let config = cell_config(d.path(), cell_name, 1000);
    let log = d.path().join("cell.log");
    let cell = Cell::up(&config, &log);
    wait_for(120, "the cell's services", || services(cell_name) == 5);

    let run = d.path().join("doomed");
    // Paced at 8 frames/s, so that the directory goes while the run is under way.
    let job = grasp_run(&config, &data, &run, &["--rate", "8"]).stderr(Stdio::piped()).spawn().unwrap();
    wait_for(120, "a first part on disk", || run.join("results-00000.parquet").exists());
    // Gone from its path at once: a rename is atomic, where remove_dir_all races the
    // orchestrator's next file (ENOTEMPTY when one lands between the unlinks and the rmdir).
    // The moved folder is the temp dir's to clean up.
    std::fs::rename(&run, d.path().join("doomed-moved-away")).unwrap();
    let o = job.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success(), "a run whose directory is gone fails: {err}");
    assert!(err.contains(run.to_str().unwrap()) && err.contains("No such file or directory"), "the error names the directory and the cause: {err}");
    let cell_log = std::fs::read_to_string(&log).unwrap();
    assert!(!cell_log.contains("panicked"), "no service panicked:\n{cell_log}");

    // The cell is still good for the next job.
    let again = d.path().join("again");
    ok(&grasp(&["run", "--config", config.to_str().unwrap(), "--dataset", data.to_str().unwrap(), "--out", again.to_str().unwrap(), "--quiet"]));
    assert_eq!(json(&again.join("run.json"))["frames_written"].as_u64(), Some(FRAMES));
    cell.stop();
}

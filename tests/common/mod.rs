//! Shared helpers: locating the built binaries and the data handed to the project.

#![allow(dead_code)]

pub mod docker;
pub mod hosts;

use std::path::PathBuf;
use std::process::{Command, Output};

/// The Python that scripts/setup.sh set up with pyarrow, DuckDB and polars (`GRASP_PYTHON`).
pub fn python() -> String {
    std::env::var("GRASP_PYTHON").expect("GRASP_PYTHON is not set: run the suite through scripts/test.sh (it installs pyarrow, duckdb and polars)")
}

/// Runs one of the tests' own Python scripts (pyarrow, DuckDB, polars) with `python`
/// (`python()`, asked for first so that a missing reader fails a test before its long part)
/// and `args`; its stdout, or a failed test showing its output. The script ends in
/// `os._exit(0)` after flushing: pyarrow sometimes aborts at interpreter exit, after printing
/// its answer, when a C++ thread pool is torn down with a worker alive (apache/arrow#34314,
/// `scripts/pyarrow_exit_check.sh`; it failed `tests/sweep.rs` in CI), and `_exit` runs no C++
/// destructors. An error in the script still fails it, with its traceback.
pub fn python_script(python: &str, script: &str, args: &[&std::ffi::OsStr]) -> String {
    let script = format!("{script}\nimport os as _os, sys as _sys\n_sys.stdout.flush()\n_os._exit(0)\n");
    ok(&Command::new(python).arg("-c").arg(script).args(args).output().unwrap_or_else(|e| panic!("cannot run {python}: {e}")))
}

/// DuckDB: each frame's best re-ranked candidate of the run in `{run}` (substituted by the
/// caller): the detector re-ranks its best candidates by the mean of their search score and
/// their turned view's (phase 'rerank', same rectangle, angle + pi), so the top-1 result is the
/// best such mean. Columns: frame, s (that mean), n (candidates re-ranked).
pub const RERANKED_BEST_SQL: &str = "select v.frame, max((c.score + v.score) / 2) s, count(distinct v.particle) n \
     from read_parquet('{run}/candidates*.parquet') v join read_parquet('{run}/candidates*.parquet') c \
     on v.frame = c.frame and v.phase = 'rerank' and c.phase <> 'rerank' \
     and v.x = c.x and v.y = c.y and v.h = c.h and v.w = c.w group by v.frame";

/// A binary of the workspace, built by the same `cargo test` run (target/<profile>/NAME).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>/deps/..");
    let p = dir.join(name);
    assert!(p.is_file(), "{} is not built (run `cargo build --release --workspace` first)", p.display());
    p
}

pub fn grasp(args: &[&str]) -> Output {
    Command::new(bin("grasp")).args(args).env("NO_COLOR", "1").output().expect("run grasp")
}

pub fn ok(out: &Output) -> String {
    assert!(
        out.status.success(),
        "exit {:?}\nstdout:\n{}\nstderr:\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// `../shared/datasets` beside the repository. A test that needs the data handed to the
/// project fails here, naming the folder, when it is missing: it never passes by skipping.
pub fn shared_datasets() -> PathBuf {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/datasets");
    assert!(
        p.join("cornell-sample").is_dir(),
        "{} is missing: this test needs the Cornell sample handed to the project beside the repository",
        p.join("cornell-sample").display()
    );
    p
}

pub fn synth(dir: &std::path::Path, images: usize, objects: usize) {
    ok(&grasp(&["synth", "--out", dir.to_str().unwrap(), "--images", &images.to_string(), "--objects", &objects.to_string(), "--seed", "5"]));
}

/// `grasp eval --dataset DATASET EXTRA... --json OUT --quiet`, and its report.
pub fn eval_report(dataset: &std::path::Path, extra: &[&str], out: &std::path::Path) -> serde_json::Value {
    let mut args = vec!["eval", "--dataset", dataset.to_str().unwrap()];
    args.extend(extra);
    args.extend(["--json", out.to_str().unwrap(), "--quiet"]);
    ok(&grasp(&args));
    json(out)
}

pub fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

/// Pids of running processes started from `binary` with `--cell <cell>` on their command line.
pub fn pids_of(binary: &str, cell: &str) -> Vec<i32> {
    let mut pids = Vec::new();
    for e in std::fs::read_dir("/proc").unwrap().flatten() {
        let Ok(pid) = e.file_name().to_string_lossy().parse::<i32>() else { continue };
        let Ok(cmd) = std::fs::read(e.path().join("cmdline")) else { continue };
        let args: Vec<String> = cmd.split(|&b| b == 0).map(|a| String::from_utf8_lossy(a).to_string()).collect();
        let named = args.first().is_some_and(|a| a.ends_with(&format!("/{binary}")));
        let in_cell = args.windows(2).any(|w| w[0] == "--cell" && w[1] == cell);
        if named && in_cell && !is_zombie(pid) {
            pids.push(pid);
        }
    }
    pids
}

pub fn is_zombie(pid: i32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).map_or(true, |s| s.rsplit(')').next().is_some_and(|r| r.trim_start().starts_with('Z')))
}

/// CPU time (user + system clock ticks) a process has used.
pub fn cpu_ticks(pid: i32) -> u64 {
    let s = std::fs::read_to_string(format!("/proc/{pid}/stat")).unwrap_or_default();
    let fields: Vec<&str> = s.rsplit(')').next().unwrap_or("").split_whitespace().collect();
    // After the command: state is field 0, utime field 11, stime field 12.
    fields.get(11).and_then(|u| u.parse::<u64>().ok()).unwrap_or(0) + fields.get(12).and_then(|u| u.parse::<u64>().ok()).unwrap_or(0)
}

pub fn kill(pid: i32, signal: i32) {
    // SAFETY: kill(2) has no memory-safety preconditions.
    unsafe {
        libc::kill(pid, signal);
    }
}

/// Polls `cond` every 10 ms until it holds; panics with `what` after `secs`.
pub fn wait_for(secs: u64, what: &str, mut cond: impl FnMut() -> bool) {
    let start = std::time::Instant::now();
    while !cond() {
        assert!(start.elapsed().as_secs() < secs, "timed out after {secs} s waiting for {what}");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
}

/// `grasp eval` and `grasp run` reports agree frame by frame: same images, same grasps (bit
/// for bit), same verdicts, same accuracies.
pub fn assert_same_detections(eval: &serde_json::Value, run: &serde_json::Value) {
    let (a, b) = (eval["per_image"].as_array().unwrap(), run["per_image"].as_array().unwrap());
    assert_eq!(a.len(), b.len(), "images judged");
    for (x, y) in a.iter().zip(b) {
        assert_eq!(x["image"], y["image"]);
        assert_eq!(x["grasps"], y["grasps"], "grasps of {}", x["image"]);
        for k in ["top1", "topk", "top1_iou20", "topk_iou20", "best_iou", "evaluations", "iterations"] {
            assert_eq!(x[k], y[k], "{k} of {}", x["image"]);
        }
    }
    for k in ["images", "accuracy_top1", "accuracy_topk", "accuracy_top1_iou20", "accuracy_topk_iou20", "top_k", "config", "scorer"] {
        assert_eq!(eval[k], run[k], "{k}");
    }
}

/// Mid-run: once the run has started (its job.json exists; the cell was up before the job
/// went out) and one of the cell's `scorers` scorers has since spent CPU on batches (not on
/// loading the model), SIGKILLs that scorer. Panics if the run ended first.
pub fn kill_a_busy_scorer(cell: &str, scorers: usize, run_dir: &std::path::Path) {
    wait_for(120, "the run to start", || run_dir.join("job.json").exists());
    let start: Vec<(i32, u64)> = pids_of("cnn-scorer", cell).into_iter().map(|p| (p, cpu_ticks(p))).collect();
    assert_eq!(start.len(), scorers);
    let mut victim = None;
    wait_for(120, "a busy scorer", || {
        victim = start.iter().find(|&&(p, t0)| cpu_ticks(p) >= t0 + 10).map(|&(p, _)| p);
        victim.is_some()
    });
    assert!(!run_dir.join("run.json").exists(), "the run ended before a scorer could be killed");
    kill(victim.unwrap(), libc::SIGKILL);
}

/// configs/zenoh-local.toml as shipped with each `(from, to)` replaced, written to `path`.
/// Panics, naming the key, when the shipped file no longer holds a line a test relies on.
pub fn zenoh_local_config(path: &std::path::Path, replace: &[(&str, String)]) -> std::path::PathBuf {
    shipped_config("zenoh-local.toml", path, replace)
}

/// configs/`name` as shipped with each `(from, to)` replaced, written to `path`; panics, naming
/// the text, when the shipped file no longer holds a line a test relies on.
pub fn shipped_config(name: &str, path: &std::path::Path, replace: &[(&str, String)]) -> std::path::PathBuf {
    let shipped = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs").join(name);
    let mut text = std::fs::read_to_string(&shipped).unwrap_or_else(|e| panic!("{}: {e}", shipped.display()));
    for (from, to) in replace {
        assert!(text.contains(from), "{} no longer contains {from:?}", shipped.display());
        text = text.replace(from, to);
    }
    std::fs::write(path, text).unwrap();
    path.to_path_buf()
}

/// Runs openssl in `dir`; a machine without it fails the test, saying so.
fn openssl(dir: &std::path::Path, args: &[&str]) {
    let out = std::process::Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("cannot run openssl (TLS tests make their certificates with it): {e}"));
    assert!(out.status.success(), "openssl {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

/// `config` (a cell config whose last table is `[zenoh]`, written from the shipped zenoh one)
/// over mutual TLS: a CA and one certificate it signs for the router and every member, made
/// beside `config` (EC P-256, subjectAltName `san`, e.g. "DNS:localhost" or "IP:10.0.0.1"),
/// and every `tcp/{from}:` endpoint turned into `tls/{to}:`.
pub fn over_mutual_tls(config: &std::path::Path, from: &str, to: &str, san: &str) {
    let dir = config.parent().expect("the config sits in a directory");
    let key = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"];
    openssl(dir, &[&["req", "-x509"], &key[..], &["-keyout", "ca.key", "-out", "ca.pem", "-days", "2", "-subj", "/CN=test-ca"]].concat());
    std::fs::write(dir.join("san.ext"), format!("subjectAltName={san}\nbasicConstraints=CA:FALSE\n")).unwrap();
    openssl(dir, &[&["req"], &key[..], &["-keyout", "cell.key", "-out", "cell.csr", "-subj", "/CN=grasp-cell"]].concat());
    let sign = ["x509", "-req", "-in", "cell.csr", "-CA", "ca.pem", "-CAkey", "ca.key", "-CAcreateserial", "-out", "cell.pem"];
    openssl(dir, &[&sign[..], &["-days", "2", "-extfile", "san.ext"]].concat());
    let text = std::fs::read_to_string(config).unwrap();
    let (tcp, tls) = (format!("tcp/{from}:"), format!("tls/{to}:"));
    assert!(text.contains(&tcp), "{} has no {tcp} endpoint to encrypt", config.display());
    let d = dir.display();
    let files = format!("tls_ca_file = \"{d}/ca.pem\"\ntls_cert_file = \"{d}/cell.pem\"\ntls_key_file = \"{d}/cell.key\"\ntls_mtls = true\n");
    std::fs::write(config, text.replace(&tcp, &tls) + &files).unwrap();
}

/// A child process that is killed (SIGINT, then waited for) when the test ends, passing or
/// not: a panicking test must not leave its cell running.
pub struct KillOnDrop(pub std::process::Child);

impl Drop for KillOnDrop {
    fn drop(&mut self) {
        if let Ok(None) = self.0.try_wait() {
            kill(self.0.id() as i32, libc::SIGINT);
            let _ = self.0.wait();
        }
    }
}

/// `grasp run` of `config` over `data` into `run`, quiet, with `extra` flags (e.g. `--rate 8`,
/// so that a test can act mid-run whatever the machine's speed).
pub fn grasp_run(config: &std::path::Path, data: &std::path::Path, run: &std::path::Path, extra: &[&str]) -> Command {
    let mut c = Command::new(bin("grasp"));
    c.args(["run", "--config", config.to_str().unwrap(), "--dataset", data.to_str().unwrap(), "--out", run.to_str().unwrap()]);
    c.args(extra).arg("--quiet");
    c
}

/// Distinct frames in a run's results files, as DuckDB counts them.
pub fn result_frames(run: &std::path::Path) -> u64 {
    let script = "import duckdb, sys; print(duckdb.sql(f\"select count(distinct frame) from read_parquet('{sys.argv[1]}/results*.parquet')\").fetchall()[0][0])";
    let out = python_script(&python(), script, &[run.as_os_str()]);
    out.trim().parse().unwrap_or_else(|e| panic!("DuckDB's count of {}: {out:?}: {e}", run.display()))
}

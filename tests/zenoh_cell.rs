//! Whole cells over zenoh: real processes, each a zenoh client of the router that the
//! launcher runs, on loopback TCP (or over mutual TLS). `configs/zenoh-local.toml` as shipped
//! gives the grasps of the in-process `grasp eval`, so do direct links and TLS, and a scorer
//! killed mid-run loses nothing, as over iceoryx2.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The shipped zenoh config under another cell name, on a free port (tests run in parallel),
/// with `more` lines replaced too.
fn zenoh_config(dir: &Path, cell: &str, more: &[(&str, String)]) -> PathBuf {
    let port = grasp_test_ports::listen_port();
    let mut replace = vec![("127.0.0.1:7447", format!("127.0.0.1:{port}")), ("cell = \"zlocal\"", format!("cell = \"{cell}\""))];
    replace.extend_from_slice(more);
    zenoh_local_config(&dir.join(format!("{cell}.toml")), &replace)
}

fn run_args<'a>(config: &'a str, data: &'a str, scorers: &'a str, run_dir: &'a str, out: &'a str) -> Vec<&'a str> {
    vec!["run", "--config", config, "--dataset", data, "--scorers", scorers, "--out", run_dir, "--json", out, "--quiet"]
}

/// `grasp run --scorers 2` over the config `config` writes (or names) in a fresh directory, on
/// 8 synthetic frames: its grasps must equal `grasp eval`'s. Returns the run's run.json.
fn two_scorer_run_equals_eval(config: impl FnOnce(&Path) -> PathBuf) -> serde_json::Value {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 8, 4);
    let eval = eval_report(&data, &[], &d.path().join("eval.json"));
    let config = config(d.path());
    let (run_dir, out) = (d.path().join("run"), d.path().join("run.json"));
    ok(&grasp(&run_args(config.to_str().unwrap(), data.to_str().unwrap(), "2", run_dir.to_str().unwrap(), out.to_str().unwrap())));
    assert_same_detections(&eval, &json(&out));
    json(&run_dir.join("run.json"))
}

#[test]
fn the_shipped_zenoh_local_config_equals_in_process_eval() {
    let s = two_scorer_run_equals_eval(|_| repo().join("configs/zenoh-local.toml"));
    assert_eq!(s["frames"], 8);
    assert_eq!(s["scorers_seen"].as_array().unwrap().len(), 2, "{s}");
    assert!(s["error"].is_null(), "{s}");
}

/// `[zenoh] peer_listen`: the members link to each other directly (zenoh peers found through
/// the router's gossip); the grasps do not change.
#[test]
fn a_cell_with_direct_links_between_members_equals_in_process_eval() {
    let s = two_scorer_run_equals_eval(|dir| zenoh_config(dir, "ze2e-peers", &[("peer_listen = []", "peer_listen = [\"tcp/127.0.0.1:0\"]".into())]));
    assert_eq!(s["scorers_seen"].as_array().unwrap().len(), 2, "{s}");
}

/// A whole cell over mutual TLS (our TLS in front of zenoh's TCP, one certificate of the cell's
/// CA for the router and every member): the grasps do not change. zenoh's own TLS link failed
/// such a cell under load.
#[test]
fn a_cell_over_mutual_tls_equals_in_process_eval() {
    let s = two_scorer_run_equals_eval(|dir| {
        let config = zenoh_config(dir, "ze2e-tls", &[]);
        over_mutual_tls(&config, "127.0.0.1", "localhost", "DNS:localhost");
        config
    });
    assert_eq!(s["scorers_seen"].as_array().unwrap().len(), 2, "{s}");
}

#[test]
fn a_scorer_killed_mid_run_over_zenoh_loses_nothing() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 24, 4);
    let eval = eval_report(&data, &[], &d.path().join("eval.json"));
    let cell = "ze2e-kill";
    let config = zenoh_config(d.path(), cell, &[]);
    let (run_dir, out) = (d.path().join("run"), d.path().join("run.json"));
    let mut child = Command::new(bin("grasp"))
        .args(run_args(config.to_str().unwrap(), data.to_str().unwrap(), "3", run_dir.to_str().unwrap(), out.to_str().unwrap()))
        // Replayed at 8 frames/s: the run goes on for seconds after the kill, so the
        // orchestrator sees the scorer's liveliness token go even if it owed nothing then.
        .args(["--cell", cell, "--rate", "8"])
        .spawn()
        .unwrap();
    kill_a_busy_scorer(cell, 3, &run_dir);
    let status = child.wait().unwrap();
    assert!(status.success(), "grasp run over zenoh failed after a scorer was killed: {status}");
    assert_same_detections(&eval, &json(&out));
    let s = json(&run_dir.join("run.json"));
    let log = std::fs::read_to_string(run_dir.join("cell.log")).unwrap_or_default();
    let scorer_lines: Vec<&str> = log.lines().filter(|l| l.contains("scorer") && !l.contains("INFO cnn_scorer")).collect();
    assert!(!s["scorers_lost"].as_array().unwrap().is_empty(), "the orchestrator noticed the lost scorer: {s}\n{}", scorer_lines.join("\n"));
    // The cell went down with its launcher: nothing of it is left.
    wait_for(30, "the cell's processes to exit", || pids_of("cnn-scorer", cell).is_empty() && pids_of("swarm-orchestrator", cell).is_empty());
}

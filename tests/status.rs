//! `grasp status` on one host, over iceoryx2 and over zenoh: every member of a running cell
//! with its role, id, host, pid and incarnation, and the orchestrator's view of the work,
//! whose counts equal the run's files at the end. (Across hosts: tests/hosts.rs.)

mod common;

use common::*;
use serde_json::Value;
use std::path::Path;
use std::process::{Command, Stdio};

fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().as_millis() as u64
}

fn status(config: &Path) -> Value {
    serde_json::from_str(&ok(&grasp(&["status", "--config", config.to_str().unwrap(), "--json"]))).unwrap()
}

/// `grasp status --json` once the cell answers: `Null` while a zenoh cell's router is not up yet.
fn status_once_up(config: &Path) -> Value {
    let out = grasp(&["status", "--config", config.to_str().unwrap(), "--json"]);
    if out.status.success() { serde_json::from_slice(&out.stdout).unwrap() } else { Value::Null }
}

fn this_host() -> String {
    std::fs::read_to_string("/proc/sys/kernel/hostname").unwrap().trim().to_string()
}

/// The members' (role, id) pairs, in the report's order.
fn roles(s: &Value) -> Vec<(String, String)> {
    s["members"].as_array().unwrap().iter().map(|m| (m["role"].as_str().unwrap().to_string(), m["id"].as_str().unwrap().to_string())).collect()
}

/// Starts a two-scorer cell of `config`, checks what `grasp status` says of it before, during
/// and after a paced job, and returns the cell's launcher (still running).
fn check_a_cell(config: &Path, cell: &str, dir: &Path) -> KillOnDrop {
    let data = dir.join("data");
    synth(&data, 24, 4);
    let before_up = unix_ms();
    let log = std::fs::File::create(dir.join("cell.log")).unwrap();
    let up = KillOnDrop(Command::new(bin("grasp")).args(["up", "--config", config.to_str().unwrap(), "--scorers", "2"]).stderr(log).spawn().unwrap());
    let mut s = Value::Null;
    wait_for(120, "every member of the cell in grasp status", || {
        s = status_once_up(config);
        s["members"].as_array().is_some_and(|m| m.len() == 5) && !s["work"].is_null()
    });

    // 1. The members, idle.
    let r = roles(&s);
    let kinds: Vec<&str> = r.iter().map(|(role, _)| role.as_str()).collect();
    assert_eq!(kinds, ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer", "cnn-scorer"], "{s:#}");
    assert_eq!(r[0].1, "0", "the head's camera-ingest is camera 0: {s:#}");
    let mut incarnations = std::collections::HashSet::new();
    for m in s["members"].as_array().unwrap() {
        let role = m["role"].as_str().unwrap();
        assert_eq!(m["host"].as_str().unwrap(), this_host(), "{m}");
        let pid = m["pid"].as_i64().unwrap() as i32;
        assert!(pids_of(role, cell).contains(&pid), "{role}'s pid {pid} is not a {role} of cell {cell}: {m}");
        let since = m["up_since_ms"].as_u64().unwrap();
        // iceoryx2 keeps a node's creation time to the second.
        assert!(since + 1000 >= before_up && since <= unix_ms(), "{role} up since {since}, the cell started at {before_up}");
        assert!(incarnations.insert(m["incarnation"].as_str().unwrap().to_string()), "incarnations are unique: {s:#}");
    }
    let w = &s["work"];
    assert!(w["job"].is_null(), "no job yet: {w}");
    assert_eq!(w["batches"], 0);

    // 2. During a paced job (2 frames/s, so 12 s long): the job, the run's client, the camera's
    // rate. Each `grasp status` is a process that starts libtorch and joins the cell; on a
    // loaded machine one took long enough that a 3 s job (8 frames/s) was over before any call
    // saw it running.
    let run = dir.join("run");
    let mut job = grasp_run(config, &data, &run, &["--rate", "2"]).stdout(Stdio::null()).spawn().unwrap();
    wait_for(120, "the job's frames in grasp status", || {
        s = status(config);
        s["work"]["job"]["frames_done"].as_u64().unwrap_or(0) >= 2 && s["work"]["cameras"][0]["rate_hz"].as_f64().unwrap_or(0.0) > 0.0
    });
    let w = &s["work"];
    assert_eq!(w["job"]["runs"], 1, "{w}");
    assert!(w["job"]["frames_done"].as_u64().unwrap() < 24, "the job was over before the status was read: {w}");
    assert_eq!(w["cameras"][0]["camera"], 0);
    let rate = w["cameras"][0]["rate_hz"].as_f64().unwrap();
    assert!(rate > 0.0 && rate < 3.0, "the camera replays at 2 frames/s, the status says {rate}: {w}");
    let client = s["members"].as_array().unwrap().iter().find(|m| m["role"] == "grasp-run").unwrap_or_else(|| panic!("the job's client: {s:#}"));
    assert_eq!(client["pid"].as_u64(), Some(u64::from(job.id())));
    assert!(job.wait().unwrap().success());

    // 3. After the job: the counts equal the run's files.
    wait_for(60, "the idle cell in grasp status", || {
        s = status(config);
        s["work"]["job"].is_null()
    });
    let w = &s["work"];
    assert_eq!(result_frames(&run), 24);
    assert_eq!(w["cameras"][0]["frames_done"], 24, "{w}");
    assert_eq!(w["cameras"][0]["frames_in"], 24, "{w}");
    assert_eq!(w["cameras"][0]["frames_failed"], 0, "{w}");
    let summary = json(&run.join("run.json"));
    let scorers = w["scorers"].as_array().unwrap();
    // Which scorers take work is up to the dispatch (at 2 frames/s a fast one may take it all):
    // the status lists exactly those the run counted.
    let mut listed: Vec<&str> = scorers.iter().map(|sc| sc["id"].as_str().unwrap()).collect();
    listed.sort();
    let counted: Vec<&str> = summary["batches_by_scorer"].as_object().unwrap().keys().map(String::as_str).collect();
    assert_eq!(listed, counted, "status {w}, run {summary}");
    let mut shares = 0.0;
    for sc in scorers {
        let id = sc["id"].as_str().unwrap();
        assert_eq!(sc["present"], true, "{sc}");
        assert_eq!(sc["batches"], summary["batches_by_scorer"][id], "scorer {id}'s batches: status {w}, run {summary}");
        assert!(s["members"].as_array().unwrap().iter().any(|m| m["role"] == "cnn-scorer" && m["id"] == id), "scorer {id} is a member");
        assert!(sc["busy_s"].as_f64().unwrap() > 0.0, "{sc}");
        shares += sc["share"].as_f64().unwrap();
    }
    assert!((shares - 1.0).abs() < 1e-9, "shares add up to 1: {w}");
    assert_eq!(w["batches"].as_u64(), Some(scorers.iter().map(|sc| sc["batches"].as_u64().unwrap()).sum()));

    // 4. The health check.
    let c = config.to_str().unwrap();
    let healthy = ok(&grasp(&["status", "--config", c, "--expect", "cnn-scorer", "--expect", "swarm-orchestrator", "--here"]));
    assert!(healthy.contains("cnn-scorer, swarm-orchestrator up on this host"), "{healthy}");
    let sick = grasp(&["status", "--config", c, "--expect", "cnn-scorer", "--expect", "no-such-role"]);
    assert!(!sick.status.success());
    let err = String::from_utf8_lossy(&sick.stderr);
    assert!(err.contains("no no-such-role up"), "{err}");
    up
}

#[test]
fn status_reports_every_member_and_the_work_of_an_iceoryx2_cell() {
    let d = tempfile::tempdir().unwrap();
    let cell = format!("e2e-status-{}", std::process::id());
    let config = shipped_config("local.toml", &d.path().join("cell.toml"), &[("cell = \"local\"", format!("cell = {cell:?}"))]);
    drop(check_a_cell(&config, &cell, d.path()));
}

#[test]
fn status_reports_every_member_and_the_work_of_a_zenoh_cell_and_names_a_router_that_is_down() {
    let d = tempfile::tempdir().unwrap();
    let cell = format!("e2e-zstatus-{}", std::process::id());
    let port = grasp_test_ports::listen_port();
    let config = zenoh_local_config(
        &d.path().join("cell.toml"),
        &[
            ("127.0.0.1:7447", format!("127.0.0.1:{port}")),
            ("cell = \"zlocal\"", format!("cell = {cell:?}")),
            ("connect_timeout_ms = 10000", "connect_timeout_ms = 1000".into()),
        ],
    );
    let up = check_a_cell(&config, &cell, d.path());
    drop(up);
    let down = grasp(&["status", "--config", config.to_str().unwrap()]);
    assert!(!down.status.success(), "a cell that is down is an error");
    let err = String::from_utf8_lossy(&down.stderr);
    assert!(err.contains(&format!("127.0.0.1:{port}")), "the error names the router: {err}");
}

//! The cell's Prometheus metrics (`[metrics] listen`): scraped during a job and after it, both
//! parsed by Python's prometheus_client (OpenMetrics parser), and the frame counters equal the
//! run's frames as DuckDB counts them.

mod common;

use common::*;
use std::io::{Read, Write};
use std::process::{Command, Stdio};

/// `GET /metrics` on the loopback port: the body, or `None` while nothing answers.
fn scrape(port: u16) -> Option<String> {
    let mut s = std::net::TcpStream::connect(("127.0.0.1", port)).ok()?;
    s.write_all(b"GET /metrics HTTP/1.1\r\nHost: localhost\r\n\r\n").ok()?;
    let mut text = String::new();
    s.read_to_string(&mut text).ok()?;
    let (head, body) = text.split_once("\r\n\r\n")?;
    head.starts_with("HTTP/1.1 200").then(|| body.to_string())
}

/// A counter's value in the text, e.g. `grasp_frames_done_total{camera="0"}`.
fn value(text: &str, sample: &str) -> f64 {
    text.lines().find_map(|l| l.strip_prefix(sample).and_then(|v| v.trim().parse().ok())).unwrap_or(0.0)
}

const PARSE: &str = "import json, sys
from prometheus_client.openmetrics.parser import text_string_to_metric_families
out = []
for path in sys.argv[1:]:
    samples = {}
    for family in text_string_to_metric_families(open(path).read()):
        for s in family.samples:
            samples[s.name + json.dumps(s.labels, sort_keys=True)] = s.value
    out.append(samples)
print(json.dumps(out))";

#[test]
fn a_scrape_during_a_job_parses_and_the_frame_counters_equal_the_runs_frames() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 24, 4);
    let port = grasp_test_ports::listen_port();
    let cell = format!("e2e-metrics-{}", std::process::id());
    let config = shipped_config(
        "local.toml",
        &d.path().join("cell.toml"),
        &[("cell = \"local\"", format!("cell = {cell:?}")), ("listen = \"\"   # e.g. \"127.0.0.1:9464\"", format!("listen = \"127.0.0.1:{port}\""))],
    );
    let log = std::fs::File::create(d.path().join("cell.log")).unwrap();
    let _up = KillOnDrop(Command::new(bin("grasp")).args(["up", "--config", config.to_str().unwrap()]).stderr(log).spawn().unwrap());
    wait_for(120, "the cell's services", || {
        ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"].iter().all(|b| pids_of(b, &cell).len() == 1)
    });
    wait_for(60, "the orchestrator's metrics", || scrape(port).is_some());

    // Paced, so that the job is still going when its first result is counted.
    let run = d.path().join("run");
    let mut job = grasp_run(&config, &data, &run, &["--rate", "8"]).stdout(Stdio::null()).spawn().unwrap();
    let done = "grasp_frames_done_total{camera=\"0\"}";
    let mut during = String::new();
    wait_for(120, "a frame result in the metrics", || {
        during = scrape(port).unwrap_or_default();
        value(&during, done) > 0.0
    });
    assert!(job.wait().unwrap().success());
    let after = scrape(port).unwrap();
    assert!(value(&during, done) < 24.0, "the first scrape came after the job: {during}");
    let (during_file, after_file) = (d.path().join("during.txt"), d.path().join("after.txt"));
    std::fs::write(&during_file, &during).unwrap();
    std::fs::write(&after_file, &after).unwrap();

    let parsed = python_script(&python, PARSE, &[during_file.as_os_str(), after_file.as_os_str()]);
    let parsed: serde_json::Value = serde_json::from_str(parsed.trim()).unwrap();
    let (during, after) = (&parsed[0], &parsed[1]);
    let camera0 = |m: &serde_json::Value, name: &str| m[format!("{name}{{\"camera\": \"0\"}}")].as_f64().unwrap_or(-1.0);
    assert!(camera0(during, "grasp_frames_done_total") >= 1.0, "{during}");
    let rows = result_frames(&run) as f64;
    assert_eq!(rows, 24.0);
    assert_eq!(camera0(after, "grasp_frames_done_total"), rows, "{after}");
    assert_eq!(camera0(after, "grasp_frames_in_total"), rows, "{after}");
    assert_eq!(after["grasp_frame_latency_seconds_count{}"].as_f64(), Some(rows), "{after}");
    assert!(after["grasp_batches_total{}"].as_f64().unwrap() >= rows, "at least one batch per frame: {after}");
    assert!(after["grasp_batch_round_trip_seconds_count{}"].as_f64().unwrap() >= rows);
    assert_eq!(after["grasp_scorers{}"].as_f64(), Some(1.0));
    // Per scorer: its batches add up to all batches, and it was busy.
    let per_scorer = |prefix: &str| -> Vec<f64> {
        after.as_object().unwrap().iter().filter(|(k, _)| k.starts_with(prefix)).map(|(_, v)| v.as_f64().unwrap()).collect()
    };
    let batches = per_scorer("grasp_scorer_batches_total{\"scorer\"");
    assert_eq!(batches.len(), 1, "one scorer: {after}");
    assert_eq!(batches.iter().sum::<f64>(), after["grasp_batches_total{}"].as_f64().unwrap());
    assert!(per_scorer("grasp_scorer_busy_seconds_total{\"scorer\"")[0] > 0.0, "{after}");
}

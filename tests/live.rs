//! A live cell driven by clients that are not ours: eclipse-zenoh from PyPI (tests/live/client.py)
//! puts PNG frames on camera 1, bad payloads on camera 2, and queries detect. Every frame's
//! grasps equal `grasp detect --config configs/live.toml` on the same file, bit for bit; each
//! bad payload gets an error result on its camera's key while the cell goes on; the recording
//! reads back with DuckDB.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command};

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
}

/// A free TCP port on the loopback (the live cell listens there).
fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

/// `grasp live`, stopped with SIGTERM when dropped.
struct Live(Child);

impl Drop for Live {
    fn drop(&mut self) {
        if self.0.try_wait().ok().flatten().is_none() {
            kill(self.0.id() as i32, libc::SIGTERM);
            let _ = self.0.wait();
        }
    }
}

#[test]
fn python_cameras_and_controllers_get_the_grasps_of_grasp_detect_and_bad_frames_get_errors() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let sample = shared_datasets().join("cornell-sample");
    let images: Vec<PathBuf> = ["pcd0100r.png", "pcd0101r.png", "pcd0110r.png", "pcd0120r.png"].iter().map(|n| sample.join(n)).collect();
    let (model, config) = (repo("models/graspnet-rgb.gnet"), repo("configs/live.toml"));
    let common = ["--model", model.to_str().unwrap(), "--config", config.to_str().unwrap()];

    // What `grasp detect` finds in each file.
    let detect_json = d.path().join("detect.json");
    let mut args = vec!["detect", "--quiet", "--out", d.path().to_str().unwrap(), "--json", detect_json.to_str().unwrap()];
    args.extend(common);
    args.extend(images.iter().map(|p| p.to_str().unwrap()));
    ok(&grasp(&args));
    let detected = json(&detect_json);

    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let cell = format!("e2e-live-{}", std::process::id());
    let log = d.path().join("live.log");
    let record = d.path().join("recording");
    let live = Live(
        Command::new(bin("grasp"))
            .args(["live", "--cell", &cell, "--listen", &endpoint, "--record", record.to_str().unwrap()])
            .args(common)
            .stderr(std::fs::File::create(&log).unwrap())
            .spawn()
            .unwrap(),
    );
    wait_for(60, "the live cell to serve", || std::fs::read_to_string(&log).unwrap_or_default().contains("Ctrl-C stops it"));

    let client = repo("tests/live/client.py");
    let mut client_args = vec![client.as_os_str(), std::ffi::OsStr::new(&endpoint), std::ffi::OsStr::new(&cell)];
    client_args.extend(images.iter().map(|p| p.as_os_str()));
    let out = Command::new(&python).args(&client_args).output().unwrap();
    let stdout = ok(&out);
    let got: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"));

    // Camera 1: one result per frame, in order, each with detect's grasps.
    let frames = got["camera1"].as_array().unwrap();
    assert_eq!(frames.len(), images.len());
    for (i, (m, d)) in frames.iter().zip(detected.as_array().unwrap()).enumerate() {
        assert_eq!(m["camera"], "1");
        assert_eq!(m["seq"].as_u64(), Some(i as u64 + 1));
        assert_eq!(m["error"], serde_json::Value::Null, "{m}");
        assert_eq!(m["dropped"].as_u64(), Some(0), "a frame waited for its predecessor's grasps");
        assert!(!m["grasps"].as_array().unwrap().is_empty());
        assert_eq!(m["grasps"], d["grasps"], "grasps of {} differ from grasp detect", d["image"]);
        assert_eq!(m["evaluations"], d["evaluations"]);
    }
    // The detect query: the same answer for the same image.
    assert_eq!(got["detect"]["grasps"], detected[0]["grasps"]);
    assert_eq!(got["detect"]["image"], "pcd0100");
    // Camera 2: each bad payload is an error on its own key, and camera 1 went on regardless.
    let bad = got["camera2"].as_array().unwrap();
    assert_eq!(bad.len(), 3);
    assert!(bad[0]["error"].as_str().unwrap().contains("not a Png image"), "{}", bad[0]);
    assert!(bad[1]["error"].as_str().unwrap().contains("\"text/plain\" is not one this cell reads"), "{}", bad[1]);
    assert!(bad[2]["error"].as_str().unwrap().contains("not a Png image"), "a truncated PNG: {}", bad[2]);
    assert!(bad.iter().all(|m| m["grasps"].as_array().unwrap().is_empty()));

    // Stopped cleanly, and the recording has every served frame, read by DuckDB.
    let mut live = live;
    kill(live.0.id() as i32, libc::SIGTERM);
    assert!(live.0.wait().unwrap().success(), "{}", std::fs::read_to_string(&log).unwrap());
    let script = "import duckdb, sys; print(duckdb.sql(f\"select camera, count(distinct frame), count(*) filter (where error is not null) from read_parquet('{sys.argv[1]}/results*.parquet') group by camera order by camera\").fetchall())";
    let rows = python_script(&python, script, &[record.as_os_str()]);
    assert_eq!(rows.trim(), format!("[(1, {}, 0), (2, 3, 3)]", images.len()));
}

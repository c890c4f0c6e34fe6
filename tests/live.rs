//! A live cell driven by clients that are not ours, eclipse-zenoh from PyPI (tests/live/*.py):
//! PNG frames, with TIFF depth for the default RG-D model, bad payloads, and a detect query.
//! Every frame's grasps equal `grasp detect --config configs/live.toml` on the same file, bit
//! for bit; each bad payload gets an error result on its camera's key while the cell goes on;
//! the recording reads back with DuckDB.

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

/// `grasp detect` on `images` with `extra` flags: its JSON.
fn detect(images: &[PathBuf], extra: &[&str], dir: &Path) -> serde_json::Value {
    let out = dir.join("detect.json");
    let mut args = vec!["detect", "--quiet", "--out", dir.to_str().unwrap(), "--json", out.to_str().unwrap()];
    args.extend(extra);
    args.extend(images.iter().map(|p| p.to_str().unwrap()));
    ok(&grasp(&args));
    json(&out)
}

/// `grasp live` on a free port with `extra` flags, once it serves; its endpoint and cell.
fn start_live(extra: &[&str], log: &Path) -> (Live, String, String) {
    let endpoint = format!("tcp/127.0.0.1:{}", free_port());
    let cell = format!("e2e-live-{}-{}", std::process::id(), log.file_stem().unwrap().to_string_lossy());
    let child = Command::new(bin("grasp"))
        .args(["live", "--cell", &cell, "--listen", &endpoint])
        .args(extra)
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap();
    let live = Live(child);
    wait_for(60, "the live cell to serve", || std::fs::read_to_string(log).unwrap_or_default().contains("Ctrl-C stops it"));
    (live, endpoint, cell)
}

/// Runs one of the Python clients in tests/live/ against a live cell: its JSON.
fn client(python: &str, script: &str, endpoint: &str, cell: &str, images: &[PathBuf]) -> serde_json::Value {
    let path = repo(&format!("tests/live/{script}"));
    let mut args = vec![path.as_os_str(), std::ffi::OsStr::new(endpoint), std::ffi::OsStr::new(cell)];
    args.extend(images.iter().map(|p| p.as_os_str()));
    let stdout = ok(&Command::new(python).args(&args).output().unwrap());
    serde_json::from_str(stdout.trim()).unwrap_or_else(|e| panic!("{e}: {stdout}"))
}

#[test]
fn a_camera_with_depth_feeds_the_default_rgd_model_and_a_frame_without_depth_gets_an_error() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let sample = shared_datasets().join("cornell-sample");
    let images: Vec<PathBuf> = ["pcd0100r.png", "pcd0110r.png"].iter().map(|n| sample.join(n)).collect();
    let config = repo("configs/live.toml");
    // The default model reads depth: `grasp detect` takes each image's pcdNNNNd.tiff beside it.
    let detected = detect(&images, &["--config", config.to_str().unwrap()], d.path());
    let (_live, endpoint, cell) = start_live(&["--config", config.to_str().unwrap()], &d.path().join("rgbd.log"));
    let got = client(&python, "rgbd_client.py", &endpoint, &cell, &images);
    let frames = got["camera1"].as_array().unwrap();
    assert_eq!(frames.len(), images.len());
    for (m, d) in frames.iter().zip(detected.as_array().unwrap()) {
        assert_eq!(m["error"], serde_json::Value::Null, "{m}");
        assert_eq!(m["grasps"], d["grasps"], "grasps of {} differ from grasp detect", d["image"]);
    }
    let e = got["camera3"][0]["error"].as_str().unwrap_or_default();
    assert!(e.contains("reads depth") && e.contains("grasp/<cell>/camera/3/depth"), "{e}");
}

#[test]
fn python_cameras_and_controllers_get_the_grasps_of_grasp_detect_and_bad_frames_get_errors() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let sample = shared_datasets().join("cornell-sample");
    let mut images: Vec<PathBuf> = ["pcd0100r.png", "pcd0101r.png", "pcd0110r.png", "pcd0120r.png"].iter().map(|n| sample.join(n)).collect();
    // And one JPEG: a sample image encoded here, under a name of its own.
    let jpeg = d.path().join("pcd0106r.jpg");
    image::open(sample.join("pcd0106r.png")).unwrap().to_rgb8().save_with_format(&jpeg, image::ImageFormat::Jpeg).unwrap();
    images.push(jpeg);
    let (model, config) = (repo("models/graspnet-rgb.gnet"), repo("configs/live.toml"));
    let common = ["--model", model.to_str().unwrap(), "--config", config.to_str().unwrap()];

    // What `grasp detect` finds in each file.
    let detected = detect(&images, &common, d.path());
    let record = d.path().join("recording");
    let log = d.path().join("rgb.log");
    let mut extra = vec!["--record", record.to_str().unwrap()];
    extra.extend(common);
    let (live, endpoint, cell) = start_live(&extra, &log);
    let got = client(&python, "client.py", &endpoint, &cell, &images);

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

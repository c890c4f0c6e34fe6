//! A live cell driven by clients that are not ours, eclipse-zenoh from PyPI (tests/live/*.py):
//! PNG frames, with TIFF depth for the default RG-D model, bad payloads, and a detect query.
//! Every frame's grasps equal `grasp detect --config configs/live.toml` on the same file, bit
//! for bit; each bad payload gets an error result on its camera's key while the cell goes on;
//! the recording reads back with DuckDB.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::Command;

fn repo(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").join(rel)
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
fn start_live(extra: &[&str], log: &Path) -> (KillOnDrop, String, String) {
    let endpoint = format!("tcp/127.0.0.1:{}", grasp_test_ports::listen_port());
    let cell = format!("e2e-live-{}-{}", std::process::id(), log.file_stem().unwrap().to_string_lossy());
    let child = Command::new(bin("grasp"))
        .args(["live", "--cell", &cell, "--listen", &endpoint])
        .args(extra)
        .stderr(std::fs::File::create(log).unwrap())
        .spawn()
        .unwrap();
    let live = KillOnDrop(child);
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
    assert_eq!(bad.len(), 4);
    assert!(bad[0]["error"].as_str().unwrap().contains("not a Png image"), "{}", bad[0]);
    assert!(bad[1]["error"].as_str().unwrap().contains("\"text/plain\" is not one this cell reads"), "{}", bad[1]);
    assert!(bad[2]["error"].as_str().unwrap().contains("not a Png image"), "a truncated PNG: {}", bad[2]);
    assert!(bad[3]["error"].as_str().unwrap().contains("over the 32 MiB limit"), "100 MB: {}", bad[3]);
    assert!(bad.iter().all(|m| m["grasps"].as_array().unwrap().is_empty()));

    // Stopped cleanly, and the recording has every served frame, read by DuckDB.
    let mut live = live;
    kill(live.0.id() as i32, libc::SIGTERM);
    assert!(live.0.wait().unwrap().success(), "{}", std::fs::read_to_string(&log).unwrap());
    let script = "import duckdb, sys; print(duckdb.sql(f\"select camera, count(distinct frame), count(*) filter (where error is not null) from read_parquet('{sys.argv[1]}/results*.parquet') group by camera order by camera\").fetchall())";
    let rows = python_script(&python, script, &[record.as_os_str()]);
    assert_eq!(rows.trim(), format!("[(1, {}, 0), (2, 4, 4)]", images.len()));
}

/// Writes the raw frames the ROS 2 client serialises (RGB bytes, float32 metres), and its
/// manifest.
fn ros2_manifest(dir: &Path, names: &[&str]) -> PathBuf {
    let sample = shared_datasets().join("cornell-sample");
    let frames: Vec<serde_json::Value> = names
        .iter()
        .map(|n| {
            let png = sample.join(format!("{n}r.png"));
            let tiff = sample.join(format!("{n}d.tiff"));
            let rgb = image::open(&png).unwrap().to_rgb8();
            let depth = grasp_data::depth::read_depth(&tiff).unwrap();
            assert_eq!((depth.width, depth.height), (rgb.width() as usize, rgb.height() as usize));
            let (raw_rgb, raw_depth) = (dir.join(format!("{n}.rgb")), dir.join(format!("{n}.f32")));
            std::fs::write(&raw_rgb, rgb.as_raw()).unwrap();
            std::fs::write(&raw_depth, depth.data.iter().flat_map(|v| v.to_le_bytes()).collect::<Vec<u8>>()).unwrap();
            serde_json::json!({"name": format!("{n}r.png"), "png": png, "tiff": tiff, "width": rgb.width(), "height": rgb.height(), "rgb": raw_rgb, "depth": raw_depth})
        })
        .collect();
    let path = dir.join("manifest.json");
    std::fs::write(&path, serde_json::json!({ "frames": frames }).to_string()).unwrap();
    path
}

#[test]
fn ros2_images_on_our_keys_and_on_an_rmw_zenoh_topic_give_the_grasps_of_grasp_detect_and_record_to_mcap() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let names = ["pcd0100", "pcd0110"];
    let manifest = ros2_manifest(d.path(), &names);
    let sample = shared_datasets().join("cornell-sample");
    let config = repo("configs/live.toml");
    let cfg = ["--config", config.to_str().unwrap()];
    // The default RG-D model. Frames named by their file get the seeds of `grasp detect` on
    // those files; the ROS 2 topic's frames are named <camera>@<stamp>, so detect runs on
    // copies named so, their depth beside them.
    let originals: Vec<PathBuf> = names.iter().map(|n| sample.join(format!("{n}r.png"))).collect();
    let detected = detect(&originals, &cfg, d.path());
    let copies: Vec<PathBuf> = names
        .iter()
        .enumerate()
        .map(|(i, n)| {
            let id = format!("ros@{}.000000000", 100 + i);
            std::fs::copy(sample.join(format!("{n}d.tiff")), d.path().join(format!("{id}d.tiff"))).unwrap();
            let p = d.path().join(format!("{id}.png"));
            std::fs::copy(sample.join(format!("{n}r.png")), &p).unwrap();
            p
        })
        .collect();
    let detected_ros = detect(&copies, &cfg, d.path());

    let cameras = d.path().join("cameras.toml");
    std::fs::write(
        &cameras,
        "[[camera]]\nid = \"ros\"\nimage = \"0/cam/color/image_raw/sensor_msgs::msg::dds_::Image_/*\"\ndepth = \"0/cam/depth/image_raw/sensor_msgs::msg::dds_::Image_/*\"\n",
    )
    .unwrap();
    let mcap = d.path().join("session.mcap");
    let log = d.path().join("ros2.log");
    let (live, endpoint, cell) = start_live(&["--cameras", cameras.to_str().unwrap(), "--mcap", mcap.to_str().unwrap(), cfg[0], cfg[1]], &log);
    let got = client(&python, "ros2_client.py", &endpoint, &cell, &[manifest]);

    let same = |camera: &str, expected: &serde_json::Value| {
        let frames = got[camera].as_array().unwrap_or_else(|| panic!("camera {camera}: {got}"));
        assert_eq!(frames.len(), names.len(), "camera {camera}");
        for (m, e) in frames.iter().zip(expected.as_array().unwrap()) {
            assert_eq!(m["error"], serde_json::Value::Null, "camera {camera}: {m}");
            assert_eq!(m["grasps"], e["grasps"], "camera {camera}: grasps of {} differ from grasp detect", e["image"]);
        }
    };
    same("1", &detected);
    same("2", &detected);
    same("ros", &detected_ros);
    same("5", &detected);
    assert_eq!(got["ros"][1]["stamp"], "101.000000000");
    assert_eq!(got["ros"][0]["image"], "ros@100.000000000");
    // The camera that came back: its frames are counted on, and none was lost.
    assert_eq!(got["5"].as_array().unwrap().iter().map(|m| m["seq"].as_u64().unwrap()).collect::<Vec<_>>(), [1, 2]);
    // Millimetre depth is read (its grasps differ from the float depth's by the rounding).
    let mm = &got["3"][0];
    assert!(mm["error"].is_null() && !mm["grasps"].as_array().unwrap().is_empty(), "{mm}");
    assert_eq!(mm["stamp"], "7.000000000");
    let lone = got["4"][0]["error"].as_str().unwrap_or_default();
    assert!(lone.contains("got no colour frame"), "{lone}");
    let wrong = got["6"][0]["error"].as_str().unwrap_or_default();
    assert!(wrong.contains("needs 921600 bytes of data, the message has 10"), "{wrong}");
    assert_eq!(got["detect"]["grasps"], detected[0]["grasps"], "detect with a CDR depth attachment");

    // Stopped cleanly; the MCAP reads back with the mcap readers: every served frame's image,
    // decoded by its ROS 2 schema, and its grasps.
    let mut live = live;
    kill(live.0.id() as i32, libc::SIGTERM);
    assert!(live.0.wait().unwrap().success(), "{}", std::fs::read_to_string(&log).unwrap());
    let read = python_script(&python, &std::fs::read_to_string(repo("tests/live/read_mcap.py")).unwrap(), &[mcap.as_os_str()]);
    let m: serde_json::Value = serde_json::from_str(read.trim()).unwrap();
    assert_eq!(m["profile"], "ros2");
    let topic = |t: &str| &m["topics"][t];
    assert_eq!(topic("/camera/ros/image")["schema"], "sensor_msgs/msg/Image");
    assert_eq!(topic("/camera/ros/image")["decoded"][0], serde_json::json!([640, 480, "bgr8"]));
    assert_eq!(topic("/camera/2/image")["schema"], "sensor_msgs/msg/CompressedImage");
    assert_eq!(topic("/camera/2/image")["decoded"][0][0], "png");
    for camera in ["1", "ros", "2", "5"] {
        let served: Vec<&serde_json::Value> = got[camera].as_array().unwrap().iter().map(|g| &g["image"]).collect();
        let recorded: Vec<&serde_json::Value> = m["grasps"][format!("/camera/{camera}/grasps")].as_array().unwrap().iter().collect();
        assert_eq!(served, recorded, "camera {camera}'s grasps in the MCAP");
        assert_eq!(topic(&format!("/camera/{camera}/image"))["count"].as_u64(), Some(names.len() as u64), "camera {camera}'s images");
        assert_eq!(topic(&format!("/camera/{camera}/image"))["decoded"].as_array().unwrap().len(), names.len());
    }
    assert_eq!(m["grasps"]["/detect/grasps"], serde_json::json!(["pcd0100"]));
}

#[test]
fn with_users_a_camera_puts_only_its_own_frames_and_a_controller_only_reads_grasps_and_queries() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let users = d.path().join("users");
    std::fs::write(&users, "camera-1:camera-1-secret\ncamera-2:camera-2-secret\ncontroller:controller-secret\n").unwrap();
    let model = repo("models/graspnet-rgb.gnet");
    let args = ["--users", users.to_str().unwrap(), "--model", model.to_str().unwrap()];
    let (_live, endpoint, cell) = start_live(&args, &d.path().join("access.log"));
    let png = shared_datasets().join("cornell-sample/pcd0100r.png");
    let got = client(&python, "access_client.py", &endpoint, &cell, &[png]);
    let names = |camera: &str| got[camera].as_array().unwrap().iter().map(|m| m["image"].as_str().unwrap().to_string()).collect::<Vec<_>>();
    assert_eq!(names("camera1"), ["own-1-0", "own-1-1"]);
    assert_eq!(names("camera2"), ["own-2-0", "own-2-1"], "a put on camera 2's key by another user reached the cell");
    assert!(got["camera2"].as_array().unwrap().iter().all(|m| m["dropped"] == 0), "an intruder's frame was filed and replaced: {}", got["camera2"]);
    assert_eq!(got["camera2_seen_by_camera1"], 0, "camera-1 read camera 2's grasps");
    assert!(!got["detect"]["grasps"].as_array().unwrap().is_empty(), "the controller's query: {}", got["detect"]);
    assert_eq!(got["detect_replies_to_camera"], 0, "a camera's detect query was answered");
    assert!(got["wrong_password"].as_str().unwrap().starts_with("refused"), "{}", got["wrong_password"]);
}

#[test]
fn through_a_cells_scorers_cameras_keep_getting_detects_grasps_when_a_scorer_is_killed() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let sample = shared_datasets().join("cornell-sample");
    let images: Vec<PathBuf> = ["pcd0100r.png", "pcd0101r.png", "pcd0110r.png"].iter().map(|n| sample.join(n)).collect();
    let (model, config) = (repo("models/graspnet-rgb.gnet"), repo("configs/live.toml"));
    let common = ["--model", model.to_str().unwrap(), "--config", config.to_str().unwrap()];
    let detected = detect(&images, &common, d.path());
    // A batch cell of its own (shared memory), two scorers.
    let scorer_cell = format!("e2e-live-cell-{}", std::process::id());
    let cell_config = shipped_config("local.toml", &d.path().join("cell.toml"), &[("cell = \"local\"", format!("cell = {scorer_cell:?}"))]);
    let runs = d.path().join("runs");
    let log = d.path().join("through-cell.log");
    let mut args = vec!["--cell-config", cell_config.to_str().unwrap(), "--scorers", "2", "--in-flight", "2", "--record", runs.to_str().unwrap()];
    args.extend(common);
    let (live, endpoint, cell) = start_live(&args, &log);

    let stop = d.path().join("stop");
    let script = repo("tests/live/steady_cameras.py");
    let cameras = Command::new(&python)
        .arg(&script)
        .args([&endpoint, &cell, stop.to_str().unwrap()])
        .args(&images)
        .stdout(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let run_dir = std::fs::read_dir(&runs).unwrap().flatten().map(|e| e.path()).find(|p| p.is_dir()).expect("the session's run directory");
    kill_a_busy_scorer(&scorer_cell, 2, &run_dir);
    std::fs::write(&stop, "").unwrap();
    let out = cameras.wait_with_output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let by_name: std::collections::BTreeMap<String, &serde_json::Value> =
        detected.as_array().unwrap().iter().map(|d| (grasp_id(d["image"].as_str().unwrap()), &d["grasps"])).collect();
    for camera in ["1", "2"] {
        let frames = got[camera].as_array().unwrap();
        assert!(frames.len() > 10, "camera {camera}: {} results", frames.len());
        for m in frames {
            assert_eq!(m["error"], serde_json::Value::Null, "camera {camera}: {m}");
            assert_eq!(&m["grasps"], by_name[m["image"].as_str().unwrap()], "camera {camera}: grasps of {} differ from grasp detect", m["image"]);
        }
    }
    // The session's run: every served frame, the killed scorer among those lost.
    let mut live = live;
    kill(live.0.id() as i32, libc::SIGTERM);
    assert!(live.0.wait().unwrap().success(), "{}", std::fs::read_to_string(&log).unwrap());
    let summary = json(&run_dir.join("run.json"));
    let served = got["1"].as_array().unwrap().len() + got["2"].as_array().unwrap().len();
    assert_eq!(summary["frames_ok"].as_u64(), Some(served as u64), "{summary}");
    assert!(!summary["scorers_lost"].as_array().unwrap().is_empty(), "no scorer was lost: {summary}");
    wait_for(30, "the cell to stop", || pids_of("cnn-scorer", &scorer_cell).is_empty());
}

/// The id `grasp detect` gives an image file (`.../pcd0100r.png` is `pcd0100`).
fn grasp_id(path: &str) -> String {
    let stem = Path::new(path).file_stem().unwrap().to_string_lossy().to_string();
    stem.strip_suffix('r').unwrap_or(&stem).to_string()
}

#[test]
fn two_and_four_cameras_above_capacity_each_get_results_every_frame_is_served_or_counted_and_ages_stay_bounded() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let model = repo("models/graspnet-rgb.gnet");
    let config = repo("configs/live.toml");
    let (_live, endpoint, cell) =
        start_live(&["--model", model.to_str().unwrap(), "--config", config.to_str().unwrap()], &d.path().join("burst.log"));
    let sample = shared_datasets().join("cornell-sample");
    let images: Vec<PathBuf> = ["pcd0100r.png", "pcd0101r.png", "pcd0110r.png"].iter().map(|n| sample.join(n)).collect();
    let script = repo("tests/live/burst_cameras.py");
    for cameras in ["2", "4"] {
        // 40 frames per camera at 40 Hz each: however fast the cell, every put is either served
        // or replaced by a newer one and counted, and the last one is always served.
        let out = Command::new(&python).arg(&script).args([&endpoint, &cell, cameras, "40", "40"]).args(&images).output().unwrap();
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let got: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
        let got = got.as_object().unwrap();
        assert_eq!(got.len(), cameras.parse::<usize>().unwrap());
        for (camera, c) in got {
            let results = c["results"].as_array().unwrap();
            assert!(!results.is_empty(), "camera {camera} got no results");
            let last = results.last().unwrap();
            assert_eq!(last["image"], format!("{camera}-39"), "camera {camera}: its last frame is served last");
            assert_eq!(last["seq"], 40, "camera {camera}: the cell received every frame put");
            assert_eq!(results.len() as u64 + last["dropped"].as_u64().unwrap(), 40, "camera {camera}: served + dropped = put");
            for m in results {
                assert!(m["error"].is_null(), "{m}");
                // Newest wins: a served frame waited for at most one search per camera, never
                // for a backlog.
                assert!(m["latency_ms"].as_f64().unwrap() < 10_000.0, "camera {camera}: a frame {} ms old", m["latency_ms"]);
            }
        }
    }
}

//! `grasp up`: a cell that starts over the remains of a crashed one, takes jobs from
//! `grasp run`, gives work to a scorer that joins mid-run, and stops cleanly on SIGTERM
//! leaving no stale shared memory.

mod common;

use common::*;
use grasp_wire_iceoryx::Iceoryx;
use std::process::{Child, Command};

fn up(cell: &str) -> Child {
    Command::new(bin("grasp")).args(["up", "--cell", cell, "--scorers", "1"]).spawn().unwrap()
}

fn orchestrator_live(cell: &str) -> bool {
    Iceoryx::live_nodes(cell).unwrap().iter().any(|p| p.name == "swarm-orchestrator")
}

/// Files iceoryx2 keeps for the cell's nodes and services (the 16-byte global node counter,
/// `*.global_mgmt`, is meant to persist).
fn cell_files(cell: &str) -> Vec<String> {
    fn walk(dir: &std::path::Path, prefix: &str, found: &mut Vec<String>) {
        for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
            let n = e.file_name().to_string_lossy().to_string();
            if e.path().is_dir() {
                walk(&e.path(), prefix, found);
            } else if n.starts_with(prefix) && !n.ends_with(".global_mgmt") {
                found.push(e.path().display().to_string());
            }
        }
    }
    let mut found = Vec::new();
    for dir in ["/dev/shm", "/tmp/iceoryx2"] {
        walk(std::path::Path::new(dir), &format!("grasp_{cell}_"), &mut found);
    }
    found
}

#[test]
fn a_cell_starts_after_a_crash_takes_jobs_and_new_scorers_and_stops_cleanly() {
    let cell = "e2e-cell";
    // 1. A cell that crashes: every process killed with SIGKILL, nothing cleaned up.
    let mut first = up(cell);
    wait_for(120, "the first cell", || orchestrator_live(cell));
    // The launcher may still be starting the scorer when the orchestrator is already up.
    let services =
        || -> Vec<i32> { ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"].iter().flat_map(|b| pids_of(b, cell)).collect() };
    wait_for(60, "the first cell's four services", || services().len() == 4);
    let services = services();
    // The launcher is frozen first: it neither restarts nor cleans up, and its death (which
    // sends its children SIGTERM) comes after theirs.
    kill(first.id() as i32, libc::SIGSTOP);
    for &p in &services {
        kill(p, libc::SIGKILL);
    }
    kill(first.id() as i32, libc::SIGKILL);
    first.wait().unwrap();
    wait_for(30, "the crashed processes to go", || services.iter().all(|&p| is_zombie(p)));
    // (Checked before anything lists the cell's nodes: listing reclaims dead nodes.)
    assert!(!cell_files(cell).is_empty(), "a crash leaves files behind");

    // 2. A new cell starts over them.
    let mut second = up(cell);
    wait_for(120, "the second cell", || orchestrator_live(cell));

    // 3. A job through the running cell, with a scorer joining mid-run (the replay is paced
    //    so the run outlasts the new scorer's start).
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 8, 4);
    let run_dir = d.path().join("run");
    let mut run = Command::new(bin("grasp"))
        .args([
            "run",
            "--cell",
            cell,
            "--dataset",
            data.to_str().unwrap(),
            "--rate",
            "3",
            "--out",
            run_dir.to_str().unwrap(),
            "--json",
            d.path().join("run.json").to_str().unwrap(),
            "--quiet",
        ])
        .spawn()
        .unwrap();
    wait_for(60, "the run to start", || run_dir.join("job.json").exists());
    let mut extra = Command::new(bin("cnn-scorer"))
        .args(["--cell", cell, "--id", "extra", "--model", concat!(env!("CARGO_MANIFEST_DIR"), "/../models/graspnet-default.gnet"), "--threads", "1"])
        .spawn()
        .unwrap();
    assert!(run.wait().unwrap().success());
    let s = json(&run_dir.join("run.json"));
    assert_eq!(s["frames_ok"], 8, "{s}");
    assert!(s["batches_by_scorer"]["extra"].as_u64().unwrap_or(0) > 0, "the scorer that joined mid-run got work: {s}");
    let report = json(&d.path().join("run.json"));
    assert_eq!(report["images"], 8);

    // 4. SIGTERM stops the cell: exit 0, no process left, no stale shared memory.
    kill(extra.id() as i32, libc::SIGTERM);
    assert!(extra.wait().unwrap().success(), "a scorer exits 0 on SIGTERM");
    kill(second.id() as i32, libc::SIGTERM);
    let status = second.wait().unwrap();
    assert!(status.success(), "grasp up exits 0 on SIGTERM: {status}");
    for b in ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"] {
        assert!(pids_of(b, cell).is_empty(), "{b} still running");
    }
    assert!(Iceoryx::live_nodes(cell).unwrap().is_empty());
    assert_eq!(cell_files(cell), Vec::<String>::new(), "stale shared memory after a clean stop");
}

#[test]
fn a_launcher_killed_with_sigkill_takes_its_cell_with_it() {
    let cell = "e2e-orphan";
    // Killed when the test ends, passing or not: a failed assertion before the SIGKILL below
    // left this cell running and failed the next runs of the test.
    let mut launcher = KillOnDrop(up(cell));
    // The orchestrator can be live before the launcher has started every other service (a
    // clean-clone CI run saw three).
    let running = || ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"].iter().flat_map(|b| pids_of(b, cell)).collect::<Vec<i32>>();
    wait_for(120, "the cell and its four services", || orchestrator_live(cell) && running().len() >= 4);
    let services = running();
    assert_eq!(services.len(), 4, "four services in the cell");
    kill(launcher.0.id() as i32, libc::SIGKILL);
    launcher.0.wait().unwrap();
    // Without PR_SET_PDEATHSIG they lived on as an orphan cell that the next `grasp run`
    // silently joined.
    wait_for(30, "the orphaned services to exit", || services.iter().all(|&p| is_zombie(p) || !std::path::Path::new(&format!("/proc/{p}")).exists()));
    wait_for(30, "the cell's nodes to go", || !orchestrator_live(cell));
}

#[test]
fn ctrl_c_while_grasp_run_starts_its_cell_leaves_nothing_behind() {
    let cell = "e2e-ctrlc";
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 2, 1);
    let mut run = Command::new(bin("grasp"))
        .args([
            "run",
            "--cell",
            cell,
            "--scorers",
            "1",
            "--dataset",
            data.to_str().unwrap(),
            // Paced, so that however fast the machine, the run is still going when the
            // interrupt comes.
            "--rate",
            "1",
            "--out",
            d.path().join("run").to_str().unwrap(),
            "--quiet",
        ])
        .spawn()
        .unwrap();
    // Interrupted while the cell it started is still coming up (a scorer loads its model).
    wait_for(60, "the cell's first processes", || !pids_of("swarm-orchestrator", cell).is_empty());
    let services: Vec<i32> = ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"].iter().flat_map(|b| pids_of(b, cell)).collect();
    kill(run.id() as i32, libc::SIGINT);
    assert!(!run.wait().unwrap().success(), "an interrupted run fails");
    wait_for(30, "the cell's processes to exit", || services.iter().all(|&p| is_zombie(p) || !std::path::Path::new(&format!("/proc/{p}")).exists()));
    wait_for(30, "the cell's shared memory to go", || cell_files(cell).is_empty());
}

#[test]
fn services_reject_bad_configuration_with_the_file_named() {
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("bad-cell.toml");
    std::fs::write(&cfg, "cell = \"x\"\n[orchestrator]\nframes_in_flite = 3\n").unwrap();
    for b in ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"] {
        let o = Command::new(bin(b)).args(["--config", cfg.to_str().unwrap()]).output().unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{b}: {err}");
        assert!(err.contains("bad-cell.toml") && err.contains("frames_in_flite"), "{b}: {err}");
    }
    let o = grasp(&["up", "--config", cfg.to_str().unwrap()]);
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("bad-cell.toml"));
}

/// A job for another model than the running cell's scorers fails loudly, naming the model,
/// instead of waiting for a scorer that will never come.
#[test]
fn a_job_for_another_model_than_the_cells_fails_with_the_reason() {
    let cell = "e2e-model";
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 3, 2);
    let other = d.path().join("other.gnet");
    ok(&grasp(&["train", "--dataset", data.to_str().unwrap(), "--out", other.to_str().unwrap(), "--epochs", "1", "--width", "0.25", "--quiet"]));
    let mut cellp = Command::new(bin("grasp")).args(["up", "--cell", cell, "--scorers", "1", "--model", other.to_str().unwrap()]).spawn().unwrap();
    wait_for(120, "the cell", || orchestrator_live(cell));
    // The job names the shipped model (the default); the cell's scorer runs `other`.
    let o = grasp(&["run", "--cell", cell, "--dataset", data.to_str().unwrap(), "--out", d.path().join("run").to_str().unwrap(), "--quiet"]);
    kill(cellp.id() as i32, libc::SIGTERM);
    assert!(cellp.wait().unwrap().success());
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success() && err.contains("no scorer in the cell runs the job's model"), "{err}");
    let s = json(&d.path().join("run").join("run.json"));
    assert_eq!(s["frames_failed"].as_array().unwrap().len(), 3, "{s}");
}

/// With `restart = "never"` a scorer's death stops the whole cell, loudly: non-zero exit, the
/// dead process named, nothing left running.
#[test]
fn a_cell_that_may_not_restart_stops_loudly_when_a_scorer_dies() {
    let cell = "e2e-never";
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("never.toml");
    std::fs::write(&cfg, format!("cell = \"{cell}\"\n[supervisor]\nrestart = \"never\"\n")).unwrap();
    let child = Command::new(bin("grasp")).args(["up", "--config", cfg.to_str().unwrap()]).stderr(std::process::Stdio::piped()).spawn().unwrap();
    wait_for(120, "the cell", || orchestrator_live(cell));
    // The launcher may still be starting the scorer when the orchestrator is up (a loaded CI
    // run found none here).
    wait_for(60, "the cell's scorer", || !pids_of("cnn-scorer", cell).is_empty());
    let scorer = pids_of("cnn-scorer", cell);
    assert_eq!(scorer.len(), 1);
    kill(scorer[0], libc::SIGKILL);
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "grasp up must fail: {err}");
    assert!(err.contains("cnn-scorer s0") && err.contains("the cell was stopped"), "{err}");
    for b in ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"] {
        assert!(pids_of(b, cell).is_empty(), "{b} still running");
    }
}

#[test]
fn a_scorer_with_a_bad_configuration_is_not_restarted_and_the_cell_says_why() {
    // A file that is not a checkpoint: the scorer exits with code 2 (bad configuration).
    let d = tempfile::tempdir().unwrap();
    let model = d.path().join("not-a-model.gnet");
    std::fs::write(&model, b"garbage").unwrap();
    let cell = "e2e-badcfg";
    let out = Command::new(bin("grasp"))
        .args(["up", "--cell", cell, "--scorers", "1", "--model"])
        .arg(&model)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "the cell stops: {err}");
    assert!(err.contains("cnn-scorer") && err.contains("code 2") && err.contains("not restarted"), "{err}");
    assert!(!err.contains("starting a new scorer"), "a bad configuration is not retried: {err}");
    assert!(pids_of("swarm-orchestrator", cell).is_empty() && pids_of("cnn-scorer", cell).is_empty(), "nothing of the cell is left running");
}

/// A process killed while it created a topic's service leaves it "hanging in creation" (its
/// static config still in iceoryx2's locked, writable state), and every later open of the topic
/// failed: a restarted orchestrator then exited at once, again and again. Such a service is
/// simulated here with the files a killed camera-ingest left, put back in the locked state and
/// aged past iceoryx2's creation timeout; a new member must still open the topic.
#[test]
fn a_service_left_half_created_by_a_killed_process_does_not_block_the_topic() {
    use grasp_wire::{Transport, topics};
    let cell = "e2e-halfmade";
    let mut ingest = Command::new(bin("camera-ingest")).args(["--cell", cell]).spawn().unwrap();
    // Its node joins before it opens its topics: wait for both topics' service files (jobs in,
    // frames out), whatever the machine's speed.
    wait_for(30, "camera-ingest to join and open its two topics", || {
        Iceoryx::live_nodes(cell).unwrap().iter().any(|p| p.name == topics::ingest_node(0))
            && cell_files(cell).iter().filter(|f| f.ends_with(".service")).count() >= 2
    });
    kill(ingest.id() as i32, libc::SIGKILL);
    ingest.wait().unwrap();
    let services: Vec<String> = cell_files(cell).into_iter().filter(|f| f.ends_with(".service")).collect();
    assert!(!services.is_empty(), "camera-ingest left no service files");
    for f in &services {
        std::fs::set_permissions(f, std::os::unix::fs::PermissionsExt::from_mode(0o600)).unwrap();
        let file = std::fs::OpenOptions::new().write(true).open(f).unwrap();
        file.set_modified(std::time::SystemTime::now() - std::time::Duration::from_secs(10)).unwrap();
    }
    let node = Iceoryx::join(cell, "newcomer").unwrap();
    node.receiver::<grasp_wire::messages::JobHeader>(topics::JOBS, topics::JOBS_QOS).expect("the jobs topic opens despite the half-created service");
    node.sender::<grasp_wire::messages::FrameHeader>(topics::FRAMES, topics::FRAMES_QOS).expect("so does the frames topic");
}

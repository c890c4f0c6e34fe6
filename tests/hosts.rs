//! A cell across hosts over zenoh. The hosts are network namespaces on one switch (a head and
//! two scorer hosts, tests/common/hosts.rs); each runs `grasp up --role ...` for its part, and
//! `grasp run` on the head submits the job. The run equals `grasp eval` bit for bit; a scorer
//! host unplugged mid-run loses its batches to the other host and the results do not change;
//! plugged back in, it gets work again. Over mutual TLS the run equals eval too.

mod common;

use common::hosts::Hosts;
use common::*;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// A `grasp up` on one host, stopped (SIGINT, then reaped) on drop.
struct Launcher {
    child: Child,
    log: PathBuf,
}

impl Launcher {
    fn start(hosts: &Hosts, host: &str, config: &Path, role: &str, scorers: usize, log: PathBuf) -> Launcher {
        let f = std::fs::File::create(&log).unwrap();
        let child = hosts
            .command(host, &bin("grasp"))
            .args(["up", "--config", config.to_str().unwrap(), "--role", role, "--scorers", &scorers.to_string()])
            .stdout(Stdio::null())
            .stderr(f)
            .spawn()
            .unwrap();
        Launcher { child, log }
    }

    fn wait_up(&mut self) {
        let log = self.log.clone();
        wait_for(120, &format!("the launcher logging to {} to be up", log.display()), || {
            if let Ok(Some(s)) = self.child.try_wait() {
                panic!("launcher exited ({s}):\n{}", std::fs::read_to_string(&log).unwrap_or_default());
            }
            std::fs::read_to_string(&log).unwrap_or_default().contains(" up (")
        });
    }

    /// The pid of the launcher itself (`ip netns exec` execs it in place).
    fn pid(&self) -> i32 {
        self.child.id() as i32
    }
}

impl Drop for Launcher {
    fn drop(&mut self) {
        kill(self.pid(), libc::SIGINT);
        let _ = self.child.wait();
    }
}

fn parent_of(pid: i32) -> Option<i32> {
    let stat = std::fs::read_to_string(format!("/proc/{pid}/stat")).ok()?;
    stat.rsplit(')').next()?.split_whitespace().nth(1)?.parse().ok()
}

/// The cell config of configs/zenoh-local.toml with the head's address and a short lease.
fn cell_config(dir: &Path, cell: &str, head: &str) -> PathBuf {
    zenoh_local_config(
        &dir.join("cell.toml"),
        &[
            ("127.0.0.1:7447", format!("{head}:7447")),
            ("cell = \"zlocal\"", format!("cell = \"{cell}\"")),
            ("lease_ms = 10000", "lease_ms = 2000".into()),
            // One torch thread per scorer: these hosts share the test machine's cores.
            ("threads = 0", "threads = 1".into()),
            // Real hosts share no memory: these must not either (they share /dev/shm).
            ("shared_memory = true", "shared_memory = false".into()),
        ],
    )
}

fn run_on_head(hosts: &Hosts, config: &Path, data: &Path, run_dir: &Path, out: &Path) -> Command {
    let mut c = hosts.command("head", &bin("grasp"));
    c.args(["run", "--config", config.to_str().unwrap(), "--dataset", data.to_str().unwrap()]).args([
        "--out",
        run_dir.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
        "--quiet",
    ]);
    c
}

/// `grasp up` on hosts head, sa and sb (one scorer each), each logging to `<host>.log` in
/// `logs`, once all three are up.
fn head_and_two_scorer_hosts(hosts: &Hosts, config: &Path, logs: &Path) -> (Launcher, Launcher, Launcher) {
    let mut head = Launcher::start(hosts, "head", config, "head", 0, logs.join("head.log"));
    head.wait_up();
    let mut sa = Launcher::start(hosts, "sa", config, "scorers", 1, logs.join("sa.log"));
    let mut sb = Launcher::start(hosts, "sb", config, "scorers", 1, logs.join("sb.log"));
    sa.wait_up();
    sb.wait_up();
    (head, sa, sb)
}

#[test]
fn a_cell_across_hosts_equals_eval_and_survives_a_scorer_host_cut_off_mid_run() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 40, 4);
    let eval = eval_report(&data, &[], &d.path().join("eval.json"));
    let hosts = Hosts::new(&["head", "sa", "sb"]);
    let config = cell_config(d.path(), "hosts", &hosts.addr("head"));
    let (head, sa, sb) = head_and_two_scorer_hosts(&hosts, &config, d.path());

    // 1. Both scorer hosts work, and the grasps equal eval's.
    let (run_dir, out) = (d.path().join("run1"), d.path().join("run1.json"));
    ok(&run_on_head(&hosts, &config, &data, &run_dir, &out).output().unwrap());
    assert_same_detections(&eval, &json(&out));
    let s = json(&run_dir.join("run.json"));
    let by_scorer = s["batches_by_scorer"].as_object().unwrap().clone();
    assert_eq!(by_scorer.len(), 2, "both scorer hosts scored batches: {s}");
    // Latency is summed from each stage's own clock, never by comparing two hosts' wall
    // clocks: positive, and within the run's wall time (plus what ingest held the first frame).
    let wall_ms = s["wall_s"].as_f64().unwrap() * 1000.0;
    for im in json(&out)["per_image"].as_array().unwrap() {
        let ms = im["ms"].as_f64().unwrap();
        assert!(ms > 0.0 && ms < wall_ms + 1000.0, "latency {ms} ms of {} against a {wall_ms} ms run", im["image"]);
    }

    // 2. Host sa's cable is pulled mid-run: its batches go to sb, the results do not change.
    let victim = pids_of("cnn-scorer", "hosts").into_iter().find(|&p| parent_of(p) == Some(sa.pid())).expect("sa's scorer");
    let (run_dir, out) = (d.path().join("run2"), d.path().join("run2.json"));
    let mut run = run_on_head(&hosts, &config, &data, &run_dir, &out).spawn().unwrap();
    wait_for(120, "the run to start", || run_dir.join("job.json").exists());
    let t0 = cpu_ticks(victim);
    wait_for(120, "sa's scorer to be busy", || cpu_ticks(victim) >= t0 + 10);
    assert!(!run_dir.join("run.json").exists(), "the run ended before the cable could be pulled");
    hosts.link("sa", false);
    let status = run.wait().unwrap();
    assert!(status.success(), "the run failed after a scorer host was cut off: {status}");
    assert_same_detections(&eval, &json(&out));
    let s = json(&run_dir.join("run.json"));
    assert_eq!(s["scorers_lost"].as_array().unwrap().len(), 1, "the orchestrator noticed the lost host: {s}");
    let lost = s["scorers_lost"][0].as_str().unwrap().to_string();

    // 3. Plugged back in, sa's scorer rejoins (the orchestrator, which logs to the head's
    // launcher log, says so a second time) and gets work again.
    hosts.link("sa", true);
    let joins =
        |log: &Path| std::fs::read_to_string(log).unwrap_or_default().lines().filter(|l| l.contains("scorer joined") && l.contains(&lost)).count();
    wait_for(60, &format!("scorer {lost} to rejoin"), || joins(&head.log) >= 2);
    let (run_dir, out) = (d.path().join("run3"), d.path().join("run3.json"));
    ok(&run_on_head(&hosts, &config, &data, &run_dir, &out).output().unwrap());
    assert_same_detections(&eval, &json(&out));
    let s = json(&run_dir.join("run.json"));
    assert!(s["batches_by_scorer"].as_object().unwrap().contains_key(&lost), "scorer {lost} got no work after its link came back: {s}");
    drop((sa, sb, head));
}

/// The same cell over mutual TLS (grasp's own, in front of zenoh's TCP; the router's
/// certificate names the head's address): the grasps equal eval's on both scorer hosts.
#[test]
fn a_cell_across_hosts_over_mutual_tls_equals_eval() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 12, 3);
    let eval = eval_report(&data, &[], &d.path().join("eval.json"));
    let hosts = Hosts::new(&["head", "sa", "sb"]);
    let head_ip = hosts.addr("head");
    let config = cell_config(d.path(), "tlshosts", &head_ip);
    over_mutual_tls(&config, &head_ip, &head_ip, &format!("IP:{head_ip}"));
    let (head, sa, sb) = head_and_two_scorer_hosts(&hosts, &config, d.path());
    let (run_dir, out) = (d.path().join("run"), d.path().join("run.json"));
    ok(&run_on_head(&hosts, &config, &data, &run_dir, &out).output().unwrap());
    assert_same_detections(&eval, &json(&out));
    let s = json(&run_dir.join("run.json"));
    assert_eq!(s["batches_by_scorer"].as_object().unwrap().len(), 2, "both scorer hosts scored batches over TLS: {s}");
    drop((sa, sb, head));
}

/// Frames per camera in the run's results, read back by DuckDB.
fn frames_per_camera(run_dir: &Path) -> String {
    let python = python();
    let q = format!(
        "import duckdb; print(duckdb.sql(\"select camera, count(distinct frame) from read_parquet('{}/results*.parquet') group by camera order by camera\").fetchall())",
        run_dir.display()
    );
    python_script(&python, &q, &[]).trim().to_string()
}

#[test]
fn two_camera_hosts_are_searched_at_once_and_each_cameras_grasps_equal_eval_and_status_finds_every_member() {
    let d = tempfile::tempdir().unwrap();
    let (a, b) = (d.path().join("cam1"), d.path().join("cam2"));
    synth(&a, 6, 3);
    ok(&grasp(&["synth", "--out", b.to_str().unwrap(), "--images", "5", "--objects", "3", "--seed", "11"]));
    let (eval_a, eval_b) = (eval_report(&a, &[], &d.path().join("a.json")), eval_report(&b, &[], &d.path().join("b.json")));
    let hosts = Hosts::new(&["head", "ca", "cb", "sa", "sb"]);
    let config = cell_config(d.path(), "cams", &hosts.addr("head"));
    let mut head = Launcher::start(&hosts, "head", &config, "head", 0, d.path().join("head.log"));
    head.wait_up();
    let mut launchers = vec![head];
    for (host, cam, dir) in [("ca", "1", &a), ("cb", "2", &b)] {
        let log = d.path().join(format!("{host}.log"));
        let f = std::fs::File::create(&log).unwrap();
        let child = hosts
            .command(host, &bin("grasp"))
            .args(["up", "--config", config.to_str().unwrap(), "--role", "camera", "--camera", cam, "--source", dir.to_str().unwrap()])
            .stdout(Stdio::null())
            .stderr(f)
            .spawn()
            .unwrap();
        launchers.push(Launcher { child, log });
    }
    for host in ["sa", "sb"] {
        launchers.push(Launcher::start(&hosts, host, &config, "scorers", 1, d.path().join(format!("{host}.log"))));
    }
    for l in &mut launchers[1..] {
        l.wait_up();
    }
    let (run_dir, out) = (d.path().join("run"), d.path().join("run.json"));
    ok(&run_on_head(&hosts, &config, &a, &run_dir, &out).args(["--cameras", "1,2"]).output().unwrap());
    let run = json(&out);
    let per_image = run["per_image"].as_array().unwrap();
    assert_eq!(per_image.len(), 11, "both cameras' frames: {run}");
    // Frames are keyed by camera, then position: camera 1's first, then camera 2's.
    for (got, want) in per_image.iter().zip(eval_a["per_image"].as_array().unwrap().iter().chain(eval_b["per_image"].as_array().unwrap())) {
        assert_eq!(got["image"], want["image"]);
        assert_eq!(got["grasps"], want["grasps"], "grasps of {}", want["image"]);
    }
    assert_eq!(frames_per_camera(&run_dir), "[(1, 6), (2, 5)]");

    // `grasp status` from a scorer host lists every member on the host it runs on, with the
    // pid of a child of that host's launcher, and each camera's frames.
    let status = hosts.command("sa", &bin("grasp")).args(["status", "--config", config.to_str().unwrap(), "--json"]).output().unwrap();
    let s: serde_json::Value = serde_json::from_str(&ok(&status)).unwrap();
    let members = s["members"].as_array().unwrap();
    let on = |m: &serde_json::Value| (m["role"].as_str().unwrap().to_string(), m["host"].as_str().unwrap().to_string());
    let mut got: Vec<(String, String)> = members.iter().map(on).collect();
    got.sort();
    let mut want: Vec<(String, String)> = [
        ("camera-ingest", "ca"),
        ("camera-ingest", "cb"),
        ("camera-ingest", "head"),
        ("cnn-scorer", "sa"),
        ("cnn-scorer", "sb"),
        ("preprocess", "head"),
        ("swarm-orchestrator", "head"),
    ]
    .iter()
    .map(|(r, h)| (r.to_string(), h.to_string()))
    .collect();
    want.sort();
    assert_eq!(got, want, "{s:#}");
    let launcher_of = |host: &str| launchers[["head", "ca", "cb", "sa", "sb"].iter().position(|h| *h == host).unwrap()].pid();
    for m in members {
        let pid = m["pid"].as_i64().unwrap() as i32;
        let host = m["host"].as_str().unwrap();
        assert_eq!(parent_of(pid), Some(launcher_of(host)), "{m} is a child of {host}'s launcher");
        if m["role"] == "camera-ingest" {
            let id = m["id"].as_str().unwrap();
            assert_eq!(
                id,
                match host {
                    "ca" => "1",
                    "cb" => "2",
                    _ => "0",
                },
                "{m}"
            );
        }
        if m["role"] == "cnn-scorer" {
            assert!(m["id"].as_str().unwrap().starts_with(&format!("{host}-")), "a scorer's id starts with its host's name: {m}");
        }
    }
    let cameras = &s["work"]["cameras"];
    assert_eq!((cameras[0]["camera"].as_u64(), cameras[0]["frames_done"].as_u64()), (Some(1), Some(6)), "{s:#}");
    assert_eq!((cameras[1]["camera"].as_u64(), cameras[1]["frames_done"].as_u64()), (Some(2), Some(5)), "{s:#}");
    drop(launchers);
}

//! The image and docker-compose.yml for real. The image is built here (scripts/docker_image.sh:
//! a debootstrap base image, then the workspace's binaries and the libraries they load) and
//! detects in a container that sees only its data, as on the host. The compose cell comes up on
//! its private network (a head, four scorer containers of one service, a camera container), a
//! job run from the head equals `grasp eval`, scaling the scorers down to one mid-run changes
//! nothing, and the cell goes down leaving no container and no network behind. A machine
//! without a working Docker engine fails these tests with `docker info`'s message.

mod common;

use common::docker::*;
use common::*;
use std::process::{Command, Output};

/// `docker compose` for this test's project, with the variables docker-compose.yml reads.
struct Compose {
    project: String,
    env: Vec<(String, String)>,
}

/// Compose v2 (`docker compose`) where the plugin is installed, else v1 (`docker-compose`,
/// Debian's package).
fn compose_command() -> Command {
    let v2 = Command::new("docker").args(["compose", "version"]).output().is_ok_and(|o| o.status.success());
    if v2 {
        let mut c = Command::new("docker");
        c.arg("compose");
        c
    } else {
        Command::new("docker-compose")
    }
}

impl Compose {
    fn command(&self) -> Command {
        let mut c = compose_command();
        c.args(["-p", &self.project, "-f"]).arg(repo().join("docker-compose.yml")).current_dir(repo());
        for (k, v) in &self.env {
            c.env(k, v);
        }
        c
    }

    fn run(&self, args: &[&str]) -> Output {
        self.command().args(args).output().expect("run docker compose")
    }

    fn logs(&self, service: &str) -> String {
        let o = self.run(&["logs", "--no-color", service]);
        String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr)
    }
}

impl Drop for Compose {
    fn drop(&mut self) {
        let _ = self.run(&["down", "-v", "--remove-orphans", "-t", "10"]);
    }
}

/// The compose project's containers' names for `service`, running ones only.
fn containers(project: &str, service: &str) -> Vec<String> {
    let out = docker(&[
        "ps",
        "-q",
        "--filter",
        &format!("label=com.docker.compose.project={project}"),
        "--filter",
        &format!("label=com.docker.compose.service={service}"),
    ]);
    out.lines().map(str::to_string).collect()
}

#[test]
fn the_image_runs_without_the_setup_cache_and_detects_as_on_the_host() {
    docker_ready();
    build_image();
    // The libraries the binaries load all come from the image, none from the build host.
    let ldd = docker(&["run", "--rm", "--network", "none", "--entrypoint", "ldd", "grasp-pipeline:local", "/opt/grasp/bin/grasp"]);
    assert!(!ldd.contains("not found"), "a library is missing in the image:\n{ldd}");
    let torch = ldd.lines().find(|l| l.contains("libtorch_cpu.so")).unwrap_or_default();
    assert!(torch.contains("=> /opt/grasp/bin/../lib/"), "libtorch comes from the image's lib folder:\n{ldd}");
    assert!(!ldd.contains(".cache"), "a library resolves into a set-up cache:\n{ldd}");
    // Detection in a container that sees only its data and output folders.
    let d = tempfile::tempdir().unwrap();
    let (data, out, eval) = data_out_and_eval(d.path(), 6, 2);
    let (vd, vo) = (format!("{}:/data:ro", data.display()), format!("{}:/out", out.display()));
    docker(&[
        "run",
        "--rm",
        "--network",
        "none",
        "-v",
        &vd,
        "-v",
        &vo,
        "grasp-pipeline:local",
        "eval",
        "--dataset",
        "/data",
        "--quiet",
        "--json",
        "/out/eval.json",
    ]);
    assert_same_detections(&eval, &json(&out.join("eval.json")));
}

#[test]
fn the_compose_cell_scales_its_scorers_mid_job_and_equals_eval() {
    docker_ready();
    build_image();
    let d = tempfile::tempdir().unwrap();
    let (data, out, eval) = data_out_and_eval(d.path(), 40, 4);
    // Letters and digits only: compose v1 drops anything else from project names.
    let project = format!("grasptest{}", std::process::id());
    let compose = Compose {
        project: project.clone(),
        env: vec![("GRASP_DATA".into(), data.display().to_string()), ("GRASP_OUT".into(), out.display().to_string())],
    };
    let scale = |n: usize| {
        let t0 = std::time::Instant::now();
        ok(&compose.run(&["up", "-d", "--no-recreate", "--scale", &format!("scorer={n}")]));
        t0.elapsed()
    };
    scale(4);
    for s in ["head", "scorer", "camera"] {
        wait_for(180, &format!("compose service {s} to be up"), || {
            let logs = compose.logs(s);
            assert!(!logs.contains("error:"), "{s} failed:\n{logs}");
            logs.matches(" up (").count() >= if s == "scorer" { 4 } else { 1 }
        });
    }
    assert_eq!(containers(&project, "scorer").len(), 4, "--scale scorer=4 runs four scorer containers");
    // Every container's health check (`grasp status --expect ... --here`) passes.
    let all: Vec<String> = ["head", "scorer", "camera"].iter().flat_map(|s| containers(&project, s)).collect();
    wait_for(120, "every container to be healthy", || {
        all.iter().all(|c| docker(&["inspect", "--format", "{{.State.Health.Status}}", c]).trim() == "healthy")
    });
    // `grasp status` in the head sees every member, each on its own container's host.
    let status = ok(&compose.run(&["exec", "-T", "head", "grasp", "status", "--config", "configs/compose.toml", "--json"]));
    let st: serde_json::Value = serde_json::from_str(&status).unwrap();
    let members = st["members"].as_array().unwrap();
    let hosts = |role: &str| -> Vec<String> {
        let mut h: Vec<String> = members.iter().filter(|m| m["role"] == role).map(|m| m["host"].as_str().unwrap().to_string()).collect();
        h.sort();
        h
    };
    let short_ids = |service: &str| -> Vec<String> {
        let mut h: Vec<String> = containers(&project, service).iter().map(|c| c[..12].to_string()).collect();
        h.sort();
        h
    };
    assert_eq!(hosts("cnn-scorer"), short_ids("scorer"), "one scorer per scorer container: {st:#}");
    assert_eq!(hosts("swarm-orchestrator"), short_ids("head"), "{st:#}");
    let mut cameras: Vec<String> = members.iter().filter(|m| m["role"] == "camera-ingest").map(|m| m["id"].as_str().unwrap().to_string()).collect();
    cameras.sort();
    assert_eq!(cameras, ["0", "1"], "the head's camera and the camera container's: {st:#}");
    let job = |name: &str| {
        let mut c = compose.command();
        c.args(["exec", "-T", "head", "grasp", "run", "--config", "configs/compose.toml", "--cameras", "1", "--dataset", "/data"]).args([
            "--out",
            &format!("/out/{name}"),
            "--json",
            &format!("/out/{name}.json"),
            "--quiet",
        ]);
        c
    };

    // 1. A job through four scorer containers equals eval.
    ok(&job("run1").output().unwrap());
    assert_same_detections(&eval, &json(&out.join("run1.json")));
    let s = json(&out.join("run1/run.json"));
    assert_eq!(s["batches_by_scorer"].as_object().unwrap().len(), 4, "every scorer container worked: {s}");
    // The head's metrics (configs/compose.toml listens on the cell's network), fetched inside
    // the head with bash's /dev/tcp: camera 1's 40 frames, and a batch count per scorer.
    let fetch = "exec 3<>/dev/tcp/127.0.0.1/9464; printf 'GET /metrics HTTP/1.0\\r\\n\\r\\n' >&3; cat <&3";
    let metrics = ok(&compose.run(&["exec", "-T", "head", "bash", "-c", fetch]));
    assert!(metrics.contains("grasp_frames_done_total{camera=\"1\"} 40"), "{metrics}");
    assert_eq!(metrics.lines().filter(|l| l.starts_with("grasp_scorer_batches_total{")).count(), 4, "{metrics}");

    // 2. Scaled down to one scorer mid-run, once the first results are on disk. The camera
    // replays at 4 frames/s, so the run lasts 10 s whatever the CPU's speed: the scale-down
    // lands inside it.
    let mut run = job("run2").args(["--rate", "4"]).spawn().unwrap();
    wait_for(120, "the first results of run2", || {
        std::fs::read_dir(out.join("run2")).map(|r| r.flatten().any(|e| e.file_name().to_string_lossy().starts_with("results-"))).unwrap_or(false)
    });
    assert!(!out.join("run2/run.json").exists(), "run2 ended before its scorers could be scaled down");
    let took = scale(1);
    eprintln!("scaling the scorers from 4 to 1 mid-job took {:.1} s", took.as_secs_f64());
    assert_eq!(containers(&project, "scorer").len(), 1, "--scale scorer=1 leaves one scorer container");
    let status = run.wait().unwrap();
    assert!(status.success(), "run2 failed after its scorers were scaled down: {status}");
    assert_same_detections(&eval, &json(&out.join("run2.json")));
    let s = json(&out.join("run2/run.json"));
    assert_eq!(s["scorers_lost"].as_array().unwrap().len(), 3, "the orchestrator saw the three stopped scorers leave: {s}");
    eprintln!("batches sent again after the scale-down: {}", s["batches_resent"]);

    // 3. Down: no container and no network of the project is left.
    ok(&compose.run(&["down", "-v", "--remove-orphans", "-t", "10"]));
    let label = format!("label=com.docker.compose.project={project}");
    assert_eq!(docker(&["ps", "-aq", "--filter", &label]).trim(), "", "containers left behind");
    assert_eq!(docker(&["network", "ls", "-q", "--filter", &label]).trim(), "", "networks left behind");
}

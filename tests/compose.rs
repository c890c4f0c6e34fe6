//! docker-compose.yml for real: the images are built here (scripts/docker_image.sh: a
//! debootstrap base image, then the workspace's binaries), the compose cell comes up on its
//! private network (a head, two scorer containers, a camera container), a job run from the
//! head equals `grasp eval`, a scorer container stopped mid-run changes nothing, and the cell
//! goes down leaving no container and no network behind. A machine without a working Docker
//! engine fails this test with `docker info`'s message.

mod common;

use common::*;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().unwrap()
}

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

fn docker(args: &[&str]) -> String {
    ok(&Command::new("docker").args(args).output().expect("run docker"))
}

#[test]
fn the_compose_cell_runs_equals_eval_and_survives_a_stopped_scorer_container() {
    let info = Command::new("docker").arg("info").output().expect("the docker CLI is needed for this test");
    assert!(info.status.success(), "docker info failed (this test needs a running Docker engine): {}", String::from_utf8_lossy(&info.stderr));
    let o = Command::new("bash").arg(repo().join("scripts/docker_image.sh")).output().unwrap();
    ok(&o);
    let d = tempfile::tempdir().unwrap();
    let (data, out) = (d.path().join("data"), d.path().join("out"));
    synth(&data, 30, 4);
    std::fs::create_dir_all(&out).unwrap();
    let mut eval = eval_report(&data, &[], &d.path().join("eval.json"));
    // The image carries a copy of the shipped model (same bytes, so the job's fingerprint
    // check passes) under its own path.
    eval["scorer"] = "model:/opt/grasp/models/graspnet-default.gnet".into();
    let libtorch = repo().join(".libtorch").canonicalize().expect("the set-up cache's libtorch (.libtorch) for the containers to mount");
    let site = libtorch.parent().expect("libtorch sits in a site-packages folder").to_path_buf();
    // Letters and digits only: compose v1 drops anything else from project names.
    let project = format!("grasptest{}", std::process::id());
    let compose = Compose {
        project: project.clone(),
        env: vec![
            ("GRASP_TORCH_SITE".into(), site.display().to_string()),
            ("GRASP_DATA".into(), data.display().to_string()),
            ("GRASP_OUT".into(), out.display().to_string()),
        ],
    };
    ok(&compose.run(&["up", "-d"]));
    for s in ["head", "scorer1", "scorer2", "camera"] {
        wait_for(180, &format!("compose service {s} to be up"), || {
            let logs = compose.logs(s);
            assert!(!logs.contains("error:"), "{s} failed:\n{logs}");
            logs.contains(" up (")
        });
    }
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

    // 1. A job through the containers equals eval.
    ok(&job("run1").output().unwrap());
    assert_same_detections(&eval, &json(&out.join("run1.json")));
    let s = json(&out.join("run1/run.json"));
    assert_eq!(s["batches_by_scorer"].as_object().unwrap().len(), 2, "both scorer containers worked: {s}");

    // 2. A scorer container stopped mid-run (once the first results are on disk): same grasps.
    // The camera replays at 8 frames/s, so the run lasts a few seconds.
    let mut run = job("run2").args(["--rate", "8"]).spawn().unwrap();
    wait_for(120, "the first results of run2", || {
        std::fs::read_dir(out.join("run2")).map(|r| r.flatten().any(|e| e.file_name().to_string_lossy().starts_with("results-"))).unwrap_or(false)
    });
    assert!(!out.join("run2/run.json").exists(), "run2 ended before a scorer could be stopped");
    ok(&compose.run(&["stop", "-t", "5", "scorer1"]));
    let status = run.wait().unwrap();
    assert!(status.success(), "run2 failed after a scorer container was stopped: {status}");
    assert_same_detections(&eval, &json(&out.join("run2.json")));
    let s = json(&out.join("run2/run.json"));
    assert!(!s["scorers_lost"].as_array().unwrap().is_empty(), "the orchestrator noticed the stopped scorer: {s}");

    // 3. Down: no container and no network of the project is left.
    ok(&compose.run(&["down", "-v", "--remove-orphans", "-t", "10"]));
    let label = format!("label=com.docker.compose.project={project}");
    assert_eq!(docker(&["ps", "-aq", "--filter", &label]).trim(), "", "containers left behind");
    assert_eq!(docker(&["network", "ls", "-q", "--filter", &label]).trim(), "", "networks left behind");
}

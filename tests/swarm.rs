//! docker-compose.yml on Docker Swarm, for real, on a one-node swarm of this machine's daemon
//! (initialised here when the daemon is in none, and left again at the end): the stack deploys
//! from the local image without a registry, a job run from the head equals `grasp eval`,
//! `docker service scale` mid-job and a scorer task killed with `docker kill` change no grasp,
//! Swarm restarts the killed task, and `docker stack rm` leaves no container, network or volume.
//! A machine without a working Docker engine fails this test with `docker info`'s message.

mod common;

use common::docker::*;
use common::*;
use std::process::Command;

/// A deployed stack: removed on drop (whatever failed), and the swarm left if this test made it.
struct Stack {
    name: String,
    made_the_swarm: bool,
}

impl Stack {
    fn label(&self) -> String {
        format!("label=com.docker.stack.namespace={}", self.name)
    }

    /// Running containers of one of the stack's services.
    fn containers(&self, service: &str) -> Vec<String> {
        let svc = format!("label=com.docker.swarm.service.name={}_{service}", self.name);
        docker(&["ps", "-q", "--filter", &self.label(), "--filter", &svc]).lines().map(str::to_string).collect()
    }

    fn logs(&self, service: &str) -> String {
        let o = Command::new("docker").args(["service", "logs", "--raw", &format!("{}_{service}", self.name)]).output().unwrap();
        String::from_utf8_lossy(&o.stdout).to_string() + &String::from_utf8_lossy(&o.stderr)
    }

    /// Whether nothing of the stack is left: containers, networks, volumes.
    fn gone(&self) -> bool {
        let l = self.label();
        [docker(&["ps", "-aq", "--filter", &l]), docker(&["network", "ls", "-q", "--filter", &l]), docker(&["volume", "ls", "-q", "--filter", &l])]
            .iter()
            .all(|s| s.trim().is_empty())
    }
}

impl Drop for Stack {
    fn drop(&mut self) {
        let _ = Command::new("docker").args(["stack", "rm", &self.name]).output();
        let start = std::time::Instant::now();
        while !self.gone() && start.elapsed().as_secs() < 60 {
            std::thread::sleep(std::time::Duration::from_millis(500));
        }
        if self.made_the_swarm {
            let _ = Command::new("docker").args(["swarm", "leave", "--force"]).output();
        }
    }
}

#[test]
fn the_stack_deploys_scales_mid_job_survives_a_killed_task_and_leaves_nothing() {
    docker_ready();
    build_image();
    let state = docker(&["info", "--format", "{{.Swarm.LocalNodeState}}"]);
    let made_the_swarm = state.trim() != "active";
    if made_the_swarm {
        docker(&["swarm", "init", "--advertise-addr", "127.0.0.1"]);
    }
    let d = tempfile::tempdir().unwrap();
    let (data, out, eval) = data_out_and_eval(d.path(), 40, 4);
    let stack = Stack { name: format!("grasptest{}", std::process::id()), made_the_swarm };
    let deploy = Command::new("docker")
        .args(["stack", "deploy", "-c"])
        .arg(repo().join("docker-compose.yml"))
        .arg(&stack.name)
        .env("GRASP_DATA", &data)
        .env("GRASP_OUT", &out)
        .current_dir(repo())
        .output()
        .unwrap();
    ok(&deploy);
    for (s, n) in [("head", 1), ("scorer", 2), ("camera", 1)] {
        wait_for(240, &format!("{n} task(s) of {s} up"), || stack.logs(s).matches(" up (").count() >= n);
    }
    let head = stack.containers("head").pop().expect("the head's container runs");
    let job = |name: &str| {
        let mut c = Command::new("docker");
        c.args(["exec", &head, "grasp", "run", "--config", "configs/compose.toml", "--cameras", "1", "--dataset", "/data", "--quiet"]).args([
            "--out",
            &format!("/out/{name}"),
            "--json",
            &format!("/out/{name}.json"),
        ]);
        c
    };

    // 1. A job run from the head equals eval.
    ok(&job("run1").output().unwrap());
    assert_same_detections(&eval, &json(&out.join("run1.json")));
    assert_eq!(json(&out.join("run1/run.json"))["batches_by_scorer"].as_object().unwrap().len(), 2, "both scorer tasks worked");

    // 2. Mid-job (the camera replays at 4 frames/s, so the run lasts 10 s): two more scorers,
    // then one scorer task killed. The grasps do not change.
    let mut run = job("run2").args(["--rate", "4"]).spawn().unwrap();
    wait_for(120, "the first results of run2", || {
        std::fs::read_dir(out.join("run2")).map(|r| r.flatten().any(|e| e.file_name().to_string_lossy().starts_with("results-"))).unwrap_or(false)
    });
    assert!(!out.join("run2/run.json").exists(), "run2 ended before the scorers could be scaled");
    docker(&["service", "scale", "--detach", &format!("{}_scorer=4", stack.name)]);
    let victim = stack.containers("scorer").first().cloned().expect("a scorer task runs");
    docker(&["kill", &victim]);
    let status = run.wait().unwrap();
    assert!(status.success(), "run2 failed after scaling and a killed scorer task: {status}");
    assert_same_detections(&eval, &json(&out.join("run2.json")));
    let s = json(&out.join("run2/run.json"));
    assert!(!s["scorers_lost"].as_array().unwrap().is_empty(), "the orchestrator saw the killed scorer go: {s}");

    // 3. Swarm replaces the killed task: four scorer tasks run, none of them the killed one.
    wait_for(120, "four scorer tasks running again", || {
        let c = stack.containers("scorer");
        c.len() == 4 && !c.contains(&victim)
    });
    // ... and `grasp status` in the head lists the four, each on its task's container, and
    // counts the killed one as gone; every task's health check passes.
    let mut st = serde_json::Value::Null;
    wait_for(120, "grasp status to list four scorers", || {
        let out = Command::new("docker").args(["exec", &head, "grasp", "status", "--config", "configs/compose.toml", "--json"]).output().unwrap();
        st = serde_json::from_slice(&out.stdout).unwrap_or_default();
        st["members"].as_array().is_some_and(|m| m.iter().filter(|m| m["role"] == "cnn-scorer").count() == 4)
    });
    let mut hosts: Vec<String> =
        st["members"].as_array().unwrap().iter().filter(|m| m["role"] == "cnn-scorer").map(|m| m["host"].as_str().unwrap().to_string()).collect();
    hosts.sort();
    let mut tasks: Vec<String> = stack.containers("scorer").iter().map(|c| c[..12].to_string()).collect();
    tasks.sort();
    assert_eq!(hosts, tasks, "{st:#}");
    assert!(st["work"]["membership"]["left"].as_u64().unwrap() >= 1, "the killed scorer left: {st:#}");
    let all: Vec<String> = ["head", "scorer", "camera"].iter().flat_map(|s| stack.containers(s)).collect();
    wait_for(120, "every task to be healthy", || {
        all.iter().all(|c| docker(&["inspect", "--format", "{{.State.Health.Status}}", c]).trim() == "healthy")
    });

    // 4. stack rm leaves nothing.
    docker(&["stack", "rm", &stack.name]);
    wait_for(120, "the stack's containers, networks and volumes to go", || stack.gone());
}

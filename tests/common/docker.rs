//! What the Docker tests (compose.rs, swarm.rs) share: the engine check, the image build, the
//! docker CLI, and the synthetic data with the host's `grasp eval` report to compare against.

use super::{eval_report, ok, synth};
use std::path::{Path, PathBuf};
use std::process::Command;

/// The checkout's root (docker-compose.yml, scripts/).
pub fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..").canonicalize().unwrap()
}

/// `docker ARGS`' stdout, or a failed test showing its output.
pub fn docker(args: &[&str]) -> String {
    ok(&Command::new("docker").args(args).output().expect("run docker"))
}

/// Fails the test with `docker info`'s message where no Docker engine runs.
pub fn docker_ready() {
    let info = Command::new("docker").arg("info").output().expect("the docker CLI is needed for this test");
    assert!(info.status.success(), "docker info failed (this test needs a running Docker engine): {}", String::from_utf8_lossy(&info.stderr));
}

/// grasp-pipeline:local from this checkout (scripts/docker_image.sh), built once per test
/// process: the tests run in parallel threads, and one build's context would be another's.
pub fn build_image() {
    static BUILT: std::sync::OnceLock<()> = std::sync::OnceLock::new();
    BUILT.get_or_init(|| {
        ok(&Command::new("bash").arg(repo().join("scripts/docker_image.sh")).output().unwrap());
    });
}

/// `images` synthetic images of `objects` objects in `dir/data`, an empty `dir/out`, and the
/// host's eval report on them, its scorer named as the image's copy of the shipped model (same
/// bytes, so a job's fingerprint check passes).
pub fn data_out_and_eval(dir: &Path, images: usize, objects: usize) -> (PathBuf, PathBuf, serde_json::Value) {
    let (data, out) = (dir.join("data"), dir.join("out"));
    synth(&data, images, objects);
    std::fs::create_dir_all(&out).unwrap();
    let mut eval = eval_report(&data, &[], &dir.join("eval.json"));
    eval["scorer"] = "model:/opt/grasp/models/graspnet-default.gnet".into();
    (data, out, eval)
}

//! Shared helpers: locating the built binaries and the data handed to the project.

#![allow(dead_code)]

use std::path::PathBuf;
use std::process::{Command, Output};

/// A binary of the workspace, built by the same `cargo test` run (target/<profile>/NAME).
pub fn bin(name: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("test executable path");
    let dir = exe.parent().and_then(|d| d.parent()).expect("target/<profile>/deps/..");
    let p = dir.join(name);
    assert!(p.is_file(), "{} is not built (run `cargo build --release --workspace` first)", p.display());
    p
}

pub fn grasp(args: &[&str]) -> Output {
    Command::new(bin("grasp")).args(args).env("NO_COLOR", "1").output().expect("run grasp")
}

pub fn ok(out: &Output) -> String {
    assert!(out.status.success(), "exit {:?}\nstdout:\n{}\nstderr:\n{}", out.status, String::from_utf8_lossy(&out.stdout), String::from_utf8_lossy(&out.stderr));
    String::from_utf8_lossy(&out.stdout).to_string()
}

/// `../shared/datasets` beside the repository, when present.
pub fn shared_datasets() -> Option<PathBuf> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared/datasets");
    if p.join("cornell-sample").is_dir() { Some(p) } else {
        eprintln!("skipping: {} not present", p.display());
        None
    }
}

pub fn synth(dir: &std::path::Path, images: usize, objects: usize) {
    ok(&grasp(&["synth", "--out", dir.to_str().unwrap(), "--images", &images.to_string(), "--objects", &objects.to_string(), "--seed", "5"]));
}

pub fn json(path: &std::path::Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))).unwrap()
}

//! `grasp bench detector`: the default in-process detector over a dataset (`grasp eval`, run as
//! a child process so start-up is outside the figure), optionally beside another `grasp`
//! binary, alternating the two so that a noisy shared machine affects both alike. Prints wall
//! ms per image (1000 / images per second), images/s, evaluations per image, accuracy, the
//! precision used and where the time went. Figures are printed, never asserted.

use anyhow::{Context, Result};
use std::path::{Path, PathBuf};
use std::process::Command;

/// One `grasp eval` run's figures.
struct Figures {
    images_per_second: f64,
    evaluations: f64,
    top1: f64,
    topk: f64,
    engine: Option<serde_json::Value>,
}

fn eval_once(bin: &Path, dataset: &Path, extra: &[String], out: &Path) -> Result<Figures> {
    let status = Command::new(bin)
        .arg("eval")
        .arg("--dataset")
        .arg(dataset)
        .args(["--quiet", "--json"])
        .arg(out)
        .args(extra)
        .stdout(std::process::Stdio::null())
        .status()
        .with_context(|| format!("cannot run {}", bin.display()))?;
    anyhow::ensure!(status.success(), "{} eval failed ({status})", bin.display());
    let v: serde_json::Value = serde_json::from_slice(&std::fs::read(out).with_context(|| format!("cannot read {}", out.display()))?)?;
    let f = |k: &str| v[k].as_f64().with_context(|| format!("{}: report has no {k}", out.display()));
    Ok(Figures {
        images_per_second: f("images_per_second")?,
        evaluations: f("evaluations_per_image_mean")?,
        top1: f("accuracy_top1")?,
        topk: f("accuracy_topk")?,
        engine: v.get("engine").cloned().filter(|e| !e.is_null()),
    })
}

fn row(label: &str, round: usize, f: &Figures) {
    let (precision, share) = match &f.engine {
        Some(e) => (e["precision"].as_str().unwrap_or("-").to_string(), format!("{:.1}%", 100.0 * e["forward_share"].as_f64().unwrap_or(0.0))),
        None => ("-".into(), "-".into()),
    };
    println!(
        "{label:<10} {round:>5} {:>12.2} {:>9.2} {:>10.1} {:>7.1}% {:>7.1}% {:>9} {:>9}",
        1000.0 / f.images_per_second,
        f.images_per_second,
        f.evaluations,
        100.0 * f.top1,
        100.0 * f.topk,
        precision,
        share
    );
}

/// Where one image's wall time went, from an eval report's engine section: each stage's
/// seconds summed over the workers, divided by the workers (they run side by side) and the
/// images; `other` is the rest of the wall time (a worker waiting for its next image, the
/// last images finishing on fewer workers), so the parts add up to the wall time.
fn split(images: f64, f: &Figures) -> String {
    let Some(e) = &f.engine else { return "-".into() };
    let t = &e["timing"];
    let workers = e["workers"].as_f64().unwrap_or(1.0).max(1.0);
    let ms = |k: &str| 1e3 * t[k].as_f64().unwrap_or(0.0) / workers / images;
    let stages = ["decode_s", "preprocess_s", "cut_s", "pso_s", "forward_s"].map(ms);
    let wall = 1000.0 / f.images_per_second;
    format!(
        "decode {:.2} + preprocess {:.2} + patch cutting {:.2} + PSO step {:.2} + forward pass {:.2} + other {:.2} = {wall:.2} wall ms ({workers} workers side by side)",
        stages[0],
        stages[1],
        stages[2],
        stages[3],
        stages[4],
        wall - stages.iter().sum::<f64>(),
    )
}

/// The forward pass against the CPU's ceiling: FLOP per image (evaluations x FLOP per patch)
/// and the GFLOP/s achieved while it ran, beside the f32 peak of the cores it ran on.
fn roofline(images: f64, f: &Figures) -> String {
    let Some(e) = &f.engine else { return "-".into() };
    let (Some(per_patch), Some(forward_s)) = (e["flop_per_patch"].as_f64(), e["timing"]["forward_s"].as_f64()) else {
        return "no CNN (oracle scorer)".into();
    };
    let workers = e["workers"].as_f64().unwrap_or(1.0).max(1.0);
    let per_image = f.evaluations * per_patch;
    let achieved = per_image * images * workers / forward_s.max(1e-9) / 1e9;
    let peak = e["peak_f32_gflops"].as_f64();
    format!(
        "{:.2} MFLOP per patch x {:.0} evaluations = {:.2} GFLOP per image; forward pass at {achieved:.0} GFLOP/s ({}, {})",
        per_patch / 1e6,
        f.evaluations,
        per_image / 1e9,
        e["precision"].as_str().unwrap_or("-"),
        peak.map_or("no f32 peak known for this CPU".into(), |p| format!(
            "{:.0}% of the f32 peak of {p:.0} GFLOP/s from vector width and clock",
            100.0 * achieved / p
        )),
    )
}

pub fn run(dataset: PathBuf, baseline: Option<PathBuf>, rounds: usize, extra: &[String]) -> Result<()> {
    let images = grasp_data::Dataset::open(&dataset)?.samples.len() as f64;
    let me = std::env::current_exe().context("cannot locate this grasp binary")?;
    let dir = tempfile::tempdir()?;
    println!("cpu: {} (bf16 units: {})", grasp_model::cpu::cpu_model(), grasp_model::cpu::native_bf16().unwrap_or("none"));
    println!("dataset: {} ({images} images); this binary: {}", dataset.display(), me.display());
    if let Some(b) = &baseline {
        anyhow::ensure!(b.is_file(), "baseline binary {} does not exist", b.display());
        println!("baseline: {} (its own defaults; alternating with this binary)", b.display());
    }
    println!(
        "{:<10} {:>5} {:>12} {:>9} {:>10} {:>8} {:>8} {:>9} {:>9}",
        "binary", "round", "wall ms/img", "images/s", "evals/img", "top-1", "top-5", "precision", "fwd share"
    );
    let (mut ours, mut theirs) = (Vec::new(), Vec::new());
    for r in 0..rounds.max(1) {
        if let Some(b) = &baseline {
            let f = eval_once(b, &dataset, &[], &dir.path().join("baseline.json"))?;
            row("baseline", r, &f);
            theirs.push(f);
        }
        let f = eval_once(&me, &dataset, extra, &dir.path().join("ours.json"))?;
        row("this", r, &f);
        ours.push(f);
    }
    let median = |v: &[Figures]| crate::median(&mut v.iter().map(|f| 1000.0 / f.images_per_second).collect::<Vec<f64>>());
    let m = median(&ours);
    println!("this binary: median {m:.2} wall ms per image");
    if let Some(f) = ours.last() {
        println!("time split per image (last round): {}", split(images, f));
        println!("roofline (last round): {}", roofline(images, f));
    }
    if !theirs.is_empty() {
        let b = median(&theirs);
        println!("baseline: median {b:.2} wall ms per image; this / baseline = {:.3} ({:.2}x faster)", m / b, b / m);
    }
    Ok(())
}

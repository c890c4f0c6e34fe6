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

/// Per-image milliseconds of each stage, from an eval report's engine section.
fn split(images: f64, e: &serde_json::Value) -> String {
    let t = &e["timing"];
    let ms = |k: &str| 1e3 * t[k].as_f64().unwrap_or(0.0) / images;
    format!(
        "decode {:.2} ms, preprocess {:.2} ms, patch cutting {:.2} ms, PSO step {:.2} ms, forward pass {:.2} ms (summed over {} workers; forward share {:.1}%)",
        ms("decode_s"),
        ms("preprocess_s"),
        ms("cut_s"),
        ms("pso_s"),
        ms("forward_s"),
        e["workers"],
        100.0 * e["forward_share"].as_f64().unwrap_or(0.0)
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
    let median = |v: &[Figures]| {
        let mut x: Vec<f64> = v.iter().map(|f| 1000.0 / f.images_per_second).collect();
        x.sort_by(f64::total_cmp);
        x[x.len() / 2]
    };
    let m = median(&ours);
    println!("this binary: median {m:.2} wall ms per image");
    if let Some(e) = ours.last().and_then(|f| f.engine.as_ref()) {
        println!("time split per image (last round): {}", split(images, e));
    }
    if !theirs.is_empty() {
        let b = median(&theirs);
        println!("baseline: median {b:.2} wall ms per image; this / baseline = {:.3} ({:.2}x faster)", m / b, b / m);
    }
    Ok(())
}

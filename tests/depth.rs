//! RG-D models end to end: a checkpoint that reads depth trains and evaluates on a dataset with
//! `pcdNNNNd.tiff`, fails naming the image where depth is missing, and runs through the
//! pipeline (camera-ingest sends depth, preprocess puts it in place of blue) with the same
//! grasps as `grasp eval`.

mod common;

use common::*;
use std::path::Path;

fn train_rgd(data: &Path, model: &Path) -> std::process::Output {
    let (data, model) = (data.to_str().unwrap(), model.to_str().unwrap());
    grasp(&[
        "train",
        "--dataset",
        data,
        "--out",
        model,
        "--epochs",
        "2",
        "--width",
        "0.25",
        "--input",
        "rgd",
        "--hard-negative-rounds",
        "0",
        "--quiet",
    ])
}

fn eval(data: &Path, model: &Path, out: &Path) -> serde_json::Value {
    eval_report(data, &["--model", model.to_str().unwrap(), "--swarm-size", "16", "--max-iter", "3"], out)
}

#[test]
fn an_rgd_model_records_its_input_and_needs_depth_for_every_image() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 6, 3);
    let model = d.path().join("rgd.gnet");
    ok(&train_rgd(&data, &model));
    let info = ok(&grasp(&["model", "--model", model.to_str().unwrap()]));
    assert!(info.contains("\"input\": \"rgd\""), "the checkpoint records its input channels:\n{info}");

    let r = eval(&data, &model, &d.path().join("all.json"));
    assert_eq!(r["images"], 6, "{r}");

    // One image loses its depth: eval names it and still judges the other five; training
    // refuses the dataset, naming the image.
    std::fs::remove_file(data.join("pcd0102d.tiff")).unwrap();
    let r = eval(&data, &model, &d.path().join("five.json"));
    assert_eq!(r["images"], 5, "{r}");
    let skipped = r["skipped"].to_string();
    assert!(skipped.contains("pcd0102") && skipped.contains("depth"), "{skipped}");
    let out = train_rgd(&data, &d.path().join("again.gnet"));
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("pcd0102") && err.contains("d.tiff"), "{err}");
}

#[test]
fn the_pipeline_carries_depth_and_equals_eval_for_an_rgd_model() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 6, 3);
    let model = d.path().join("rgd.gnet");
    ok(&train_rgd(&data, &model));
    let e = eval(&data, &model, &d.path().join("eval.json"));
    let run_dir = d.path().join("run");
    let out = d.path().join("run.json");
    ok(&grasp(&[
        "run",
        "--cell",
        "e2e-rgd",
        "--model",
        model.to_str().unwrap(),
        "--dataset",
        data.to_str().unwrap(),
        "--swarm-size",
        "16",
        "--max-iter",
        "3",
        "--scorers",
        "1",
        "--out",
        run_dir.to_str().unwrap(),
        "--json",
        out.to_str().unwrap(),
        "--quiet",
    ]));
    let run = json(&out);
    assert_same_detections(&e, &run);
    // Frames without depth would fail in preprocess ("no depth map"), and blue instead of
    // heights would change the scores: equal grasps show depth went through the cell.
    assert_eq!(run["images"], 6, "{run}");
}

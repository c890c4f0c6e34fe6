//! The `grasp` CLI end to end on synthetic Cornell-layout data: real files, real processes.

mod common;
use common::{grasp, json, ok, synth};

const CONTRACT_KEYS: [&str; 9] = [
    "images",
    "accuracy_top1",
    "accuracy_topk",
    "accuracy_top1_iou20",
    "ms_per_image_mean",
    "ms_per_image_p95",
    "evaluations_per_image_mean",
    "images_per_second",
    "per_image",
];

#[test]
fn eval_with_the_oracle_finds_grasps_and_honours_the_report_contract() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 6, 3);
    let report = d.path().join("r.json");
    let annotated = d.path().join("ann");
    let out = ok(&grasp(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--scorer",
        "oracle",
        "--top-k",
        "3",
        "--seed",
        "2",
        "--json",
        report.to_str().unwrap(),
        "--annotate",
        annotated.to_str().unwrap(),
        "--quiet",
    ]));
    assert!(out.contains("top-1 accuracy (IoU > 0.25)"), "table printed: {out}");
    let r = json(&report);
    for k in CONTRACT_KEYS {
        assert!(r.get(k).is_some(), "report lacks {k}");
    }
    assert_eq!(r["images"], 6);
    assert!(r["accuracy_top1"].as_f64().unwrap() >= 5.0 / 6.0, "oracle top-1 {}", r["accuracy_top1"]);
    assert!(r["evaluations_per_image_mean"].as_f64().unwrap() > 0.0);
    let img = &r["per_image"][0];
    for k in ["image", "top1", "topk", "best_iou", "best_angle_err_deg"] {
        assert!(img.get(k).is_some(), "per_image lacks {k}");
    }
    assert!(img["grasps"].as_array().unwrap().len() <= 3);
    let png = std::fs::read(annotated.join("pcd0100.png")).unwrap();
    assert_eq!(&png[..8], b"\x89PNG\r\n\x1a\n");
}

#[test]
fn images_searched_together_give_the_grasps_they_give_one_by_one() {
    // The shipped CNN in f32 (a patch's score does not depend on what shares its forward pass):
    // one worker searching one image at a time against two workers with five images each.
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 12, 4);
    let run = |name: &str, engine: &[&str]| {
        let p = d.path().join(name);
        let mut args = vec!["eval", "--dataset", data.to_str().unwrap(), "--precision", "f32", "--json", p.to_str().unwrap(), "--quiet"];
        args.extend_from_slice(engine);
        ok(&grasp(&args));
        json(&p)
    };
    let one = run("one.json", &["--workers", "1", "--in-flight", "1"]);
    let many = run("many.json", &["--workers", "2", "--in-flight", "5"]);
    assert_eq!(one["engine"]["workers"], 1);
    assert_eq!(many["engine"]["workers"], 2);
    assert_eq!(many["engine"]["in_flight_per_worker"], 5);
    assert_eq!(one["images"], 12);
    common::assert_same_detections(&one, &many);
    let t = &many["engine"]["timing"];
    assert!(t["forward_s"].as_f64().unwrap() > 0.0 && t["cut_s"].as_f64().unwrap() > 0.0 && t["decode_s"].as_f64().unwrap() > 0.0, "time split: {t}");
}

#[test]
fn bench_detector_prints_both_binaries_side_by_side_with_the_time_split() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 4, 2);
    let me = common::bin("grasp");
    let out = ok(&grasp(&["bench", "detector", "--dataset", data.to_str().unwrap(), "--rounds", "2", "--baseline", me.to_str().unwrap()]));
    assert!(out.contains("cpu: "), "{out}");
    assert_eq!(out.lines().filter(|l| l.starts_with("baseline  ")).count(), 2, "{out}");
    assert_eq!(out.lines().filter(|l| l.starts_with("this  ")).count(), 2, "{out}");
    assert!(out.contains("this / baseline = "), "{out}");
    for stage in ["decode", "preprocess", "patch cutting", "PSO step", "forward pass"] {
        assert!(out.contains(stage), "time split lacks {stage}: {out}");
    }
}

#[test]
fn same_seed_same_grasps_other_seed_other_grasps() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 2, 2);
    let run = |seed: &str, name: &str| {
        let p = d.path().join(name);
        ok(&grasp(&["eval", "--dataset", data.to_str().unwrap(), "--scorer", "oracle", "--seed", seed, "--json", p.to_str().unwrap(), "--quiet"]));
        json(&p)["per_image"].as_array().unwrap().iter().map(|i| i["grasps"].clone()).collect::<Vec<_>>()
    };
    assert_eq!(run("1", "a.json"), run("1", "b.json"));
    assert_ne!(run("1", "a.json"), run("2", "c.json"));
}

#[test]
fn corrupt_and_truncated_images_are_reported_and_the_rest_goes_on() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 4, 2);
    std::fs::write(data.join("pcd0101r.png"), b"definitely not a png").unwrap();
    let full = std::fs::read(data.join("pcd0102r.png")).unwrap();
    std::fs::write(data.join("pcd0102r.png"), &full[..full.len() / 3]).unwrap();
    std::fs::write(data.join("pcd0103cpos.txt"), "1 2 \r\n3 4 \r\nfive 6 \r\n7 8\r\n").unwrap();
    let report = d.path().join("r.json");
    let out = grasp(&["eval", "--dataset", data.to_str().unwrap(), "--scorer", "oracle", "--json", report.to_str().unwrap(), "--quiet"]);
    ok(&out);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(stderr.contains("pcd0101r.png") && stderr.contains("pcd0102r.png"), "warnings name the files: {stderr}");
    assert!(stderr.contains("pcd0103cpos.txt:3"), "a bad label file is named with its line: {stderr}");
    let r = json(&report);
    assert_eq!(r["images"], 1, "only pcd0100 is intact");
    let skipped: Vec<&str> = r["skipped"].as_array().unwrap().iter().map(|s| s["image"].as_str().unwrap()).collect();
    assert_eq!(skipped, ["pcd0101", "pcd0102", "pcd0103"]);
    assert_eq!(r["per_image"][0]["image"], "pcd0100");
}

#[test]
fn detect_writes_grasps_in_original_pixels_and_a_png() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 2, 1);
    let out_dir = d.path().join("det");
    let j = d.path().join("det.json");
    let img = data.join("pcd0100r.png");
    ok(&grasp(&[
        "detect",
        img.to_str().unwrap(),
        "--scorer",
        "oracle",
        "--top-k",
        "2",
        "--out",
        out_dir.to_str().unwrap(),
        "--json",
        j.to_str().unwrap(),
    ]));
    let doc = json(&j);
    let first = &doc[0];
    assert_eq!(first["width"], 640);
    let g = &first["grasps"][0];
    let (x, y) = (g["x"].as_f64().unwrap(), g["y"].as_f64().unwrap());
    assert!((0.0..640.0).contains(&x) && (0.0..480.0).contains(&y));
    assert!(g["w"].as_f64().unwrap() > 10.0, "opening in original pixels");
    assert!(std::path::Path::new(first["annotated"].as_str().unwrap()).is_file());
}

#[test]
fn bad_input_gives_clear_errors_and_nonzero_exit() {
    let d = tempfile::tempdir().unwrap();
    let cfg = d.path().join("bad.toml");
    std::fs::write(&cfg, "[pso]\nswarm_size = \"many\"\n").unwrap();
    let data = d.path().join("data");
    synth(&data, 1, 1);
    let out = grasp(&["eval", "--dataset", data.to_str().unwrap(), "--scorer", "oracle", "--config", cfg.to_str().unwrap()]);
    assert!(!out.status.success());
    let e = String::from_utf8_lossy(&out.stderr);
    assert!(e.contains("bad.toml") && e.contains("swarm_size"), "{e}");
    let out = grasp(&["eval", "--dataset", "/no/such/dataset", "--scorer", "oracle"]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("/no/such/dataset"));
    let preds = d.path().join("p.jsonl");
    std::fs::write(&preds, "{\"image\": \"pcd0100\", \"grasps\": []}\n{oops\n").unwrap();
    let out = grasp(&["eval", "--dataset", data.to_str().unwrap(), "--predictions", preds.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("p.jsonl:2"), "{}", String::from_utf8_lossy(&out.stderr));
    let bad_model = d.path().join("m.gnet");
    std::fs::write(&bad_model, b"GRASPNET\x01garbage").unwrap();
    let out = grasp(&["eval", "--dataset", data.to_str().unwrap(), "--model", bad_model.to_str().unwrap()]);
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("corrupt"), "{}", String::from_utf8_lossy(&out.stderr));
}

#[test]
fn train_then_eval_with_the_checkpoint() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 6, 3);
    let model = d.path().join("m.gnet");
    let out = ok(&grasp(&[
        "train",
        "--dataset",
        data.to_str().unwrap(),
        "--out",
        model.to_str().unwrap(),
        "--epochs",
        "2",
        "--width",
        "0.25",
        "--folds",
        "3",
        "--fold",
        "0",
        "--quiet",
    ]));
    assert!(out.contains("wrote") && model.is_file(), "{out}");
    let report = d.path().join("r.json");
    ok(&grasp(&[
        "eval",
        "--dataset",
        data.to_str().unwrap(),
        "--model",
        model.to_str().unwrap(),
        "--folds",
        "3",
        "--fold",
        "0",
        "--swarm-size",
        "16",
        "--max-iter",
        "3",
        "--json",
        report.to_str().unwrap(),
        "--quiet",
    ]));
    let r = json(&report);
    assert_eq!(r["scorer"].as_str().unwrap(), format!("model:{}", model.display()));
    assert!(r["images"].as_u64().unwrap() >= 1 && r["images"].as_u64().unwrap() < 6, "held-out fold only");

    // The same checkpoint twice is an ensemble whose mean is each score itself: the same grasps.
    let twice = format!("{0},{0}", model.display());
    let ensemble = d.path().join("e.json");
    let eval = |models: &str, out: &std::path::Path| {
        let (m, o) = (models.to_string(), out.to_str().unwrap().to_string());
        let args = ["eval", "--dataset", data.to_str().unwrap(), "--model", &m, "--folds", "3", "--fold", "0", "--swarm-size", "16"];
        grasp(&[&args[..], &["--max-iter", "3", "--json", &o, "--quiet"]].concat())
    };
    ok(&eval(&twice, &ensemble));
    let e = json(&ensemble);
    assert_eq!(e["scorer"].as_str().unwrap(), format!("model:{0}+{0}", model.display()));
    let grasps = |r: &serde_json::Value| r["per_image"].as_array().unwrap().iter().map(|i| i["grasps"].clone()).collect::<Vec<_>>();
    assert!(!grasps(&r).is_empty());
    assert_eq!(grasps(&e), grasps(&r), "an ensemble of one network twice changed the grasps");
    let missing = eval(&format!("{},/no/such/model.gnet", model.display()), &ensemble);
    assert!(!missing.status.success() && String::from_utf8_lossy(&missing.stderr).contains("/no/such/model.gnet"), "{missing:?}");
}

#[test]
fn the_shipped_model_is_the_default_scorer() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 1, 1);
    let j = d.path().join("det.json");
    let img = data.join("pcd0100r.png");
    // No --model and no --scorer: the CNN with models/graspnet-default.gnet.
    ok(&grasp(&[
        "detect",
        img.to_str().unwrap(),
        "--swarm-size",
        "16",
        "--max-iter",
        "3",
        "--out",
        d.path().join("o").to_str().unwrap(),
        "--json",
        j.to_str().unwrap(),
    ]));
    let doc = json(&j);
    let grasps = doc[0]["grasps"].as_array().unwrap();
    assert!(!grasps.is_empty());
    let s = grasps[0]["score"].as_f64().unwrap();
    assert!((0.0..=1.0).contains(&s), "a CNN probability: {s}");
    assert!(grasps.windows(2).all(|w| w[0]["score"].as_f64() >= w[1]["score"].as_f64()), "best first");
}

#[test]
fn label_centred_eval_runs_and_differs_from_image_centred() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 2, 1);
    let run = |center: &str| {
        let p = d.path().join(format!("{center}.json"));
        ok(&grasp(&[
            "eval",
            "--dataset",
            data.to_str().unwrap(),
            "--scorer",
            "oracle",
            "--center",
            center,
            "--swarm-size",
            "16",
            "--max-iter",
            "4",
            "--json",
            p.to_str().unwrap(),
            "--quiet",
        ]));
        json(&p)
    };
    let (a, b) = (run("image"), run("labels"));
    assert_eq!(a["config"]["center"], "image");
    assert_eq!(b["config"]["center"], "labels");
    assert_eq!(b["images"], 2);
    assert_ne!(a["per_image"][0]["grasps"], b["per_image"][0]["grasps"], "another crop, another search");
}

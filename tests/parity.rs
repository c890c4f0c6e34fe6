//! Metric parity with the reference (GR-ConvNet) evaluation: the CLI judges the reference's
//! own predictions exactly as its evaluation code did, image by image and grasp by grasp.

mod common;
use common::{bin, shared_datasets};
use std::process::Command;

#[test]
fn reproduces_every_reference_verdict() {
    let root = shared_datasets();
    let preds = root.join("parity/grconvnet_predictions_sample.jsonl");
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("parity.json");
    let out = Command::new(bin("grasp"))
        .args(["eval", "--dataset"])
        .arg(root.join("cornell-sample"))
        .arg("--predictions")
        .arg(&preds)
        .args(["--top-k", "5", "--json"])
        .arg(&json)
        .output()
        .unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let report: serde_json::Value = serde_json::from_slice(&std::fs::read(&json).unwrap()).unwrap();
    let mine: std::collections::HashMap<String, &serde_json::Value> =
        report["per_image"].as_array().unwrap().iter().map(|p| (p["image"].as_str().unwrap().to_string(), p)).collect();
    let (mut images, mut grasps) = (0, 0);
    for line in std::fs::read_to_string(&preds).unwrap().lines() {
        let r: serde_json::Value = serde_json::from_str(line).unwrap();
        let id = r["image"].as_str().unwrap();
        let m = mine[id];
        assert_eq!(m["top1"], r["top1"], "{id} top-1");
        assert_eq!(m["topk"], r["top5"], "{id} top-5");
        for (i, g) in r["grasps"].as_array().unwrap().iter().enumerate() {
            let (want, got) = (g["iou"].as_f64().unwrap(), m["ious"][i].as_f64().unwrap());
            assert!((want - got).abs() < 1e-9, "{id} grasp {i}: iou {got} vs reference {want}");
            grasps += 1;
        }
        images += 1;
    }
    assert_eq!(images, 66);
    assert!(grasps > 66);
    assert_eq!(report["images"], 66);
    assert!((report["accuracy_top1"].as_f64().unwrap() - 55.0 / 66.0).abs() < 1e-12);
    assert!((report["accuracy_topk"].as_f64().unwrap() - 59.0 / 66.0).abs() < 1e-12);
}

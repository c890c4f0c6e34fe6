//! The precision the CPU picks: bf16 and int8 reach the same top-1 verdict as f32 on the real
//! sample, `--precision auto` picks bf16 exactly where the CPU has bf16 units and int8 on
//! other x86 CPUs, and int8 needs a calibrated model.

mod common;
use common::{grasp, json, ok, shared_datasets};

/// Top-1 verdicts of `precision` that equal f32's on the 66 sample images (shipped model),
/// with the swarm kept at full size: which particles a shrinking swarm keeps turns on small
/// score differences, and a different cut redraws the rest of the path like another PSO seed
/// does (int8 with shrinking agrees on 55-65 of 66 over seeds 0-3), so the comparison would
/// measure the search's sensitivity, not the scorer's precision. For the same reason the search
/// runs its full 15 iterations, not the default 11: a shorter search ends less converged, and
/// the swarm's path moves the verdict as much as the scores do (BENCHMARKS.md, "The detector and
/// the cell on an AVX2-only CPU: 11 search iterations").
fn top1_agreement_with_f32(precision: &str) -> usize {
    let data = shared_datasets().join("cornell-sample");
    let d = tempfile::tempdir().unwrap();
    let run = |precision: &str| {
        let p = d.path().join(format!("{precision}.json"));
        let args = [
            "eval",
            "--dataset",
            data.to_str().unwrap(),
            "--precision",
            precision,
            "--shrink-after",
            "0",
            "--max-iter",
            "15",
            "--json",
            p.to_str().unwrap(),
            "--quiet",
        ];
        ok(&grasp(&args));
        json(&p)
    };
    let (a, b) = (run("f32"), run(precision));
    assert_eq!(a["engine"]["precision"], "f32");
    assert_eq!(b["engine"]["precision"], precision);
    let (pa, pb) = (a["per_image"].as_array().unwrap(), b["per_image"].as_array().unwrap());
    assert_eq!(pa.len(), 66);
    assert_eq!(pb.len(), 66);
    pa.iter()
        .zip(pb)
        .filter(|(x, y)| {
            assert_eq!(x["image"], y["image"]);
            x["top1"] == y["top1"]
        })
        .count()
}

#[test]
fn bf16_and_f32_agree_on_top1_for_at_least_95_percent_of_the_sample() {
    let same = top1_agreement_with_f32("bf16");
    assert!(same as f64 >= 0.95 * 66.0, "bf16 and f32 top-1 verdicts agree on {same} of 66 images");
}

/// A score that moves at all redraws a swarm's path, like another PSO seed (f32 with seed 1
/// agrees with seed 0 on 47 of 66); int8's scores stay close enough that most paths do not.
#[test]
fn int8_and_f32_agree_on_top1_for_at_least_95_percent_of_the_sample() {
    let same = top1_agreement_with_f32("int8");
    assert!(same as f64 >= 0.95 * 66.0, "int8 and f32 top-1 verdicts agree on {same} of 66 images");
}

#[test]
fn int8_needs_a_calibrated_model_and_grasp_calibrate_adds_one() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    common::synth(&data, 4, 2);
    let model = d.path().join("m.gnet");
    ok(&grasp(&["train", "--dataset", data.to_str().unwrap(), "--out", model.to_str().unwrap(), "--epochs", "1", "--width", "0.25", "--quiet"]));
    let meta: serde_json::Value = serde_json::from_str(&ok(&grasp(&["model", "--model", model.to_str().unwrap()]))).unwrap();
    let scales = meta["int8"]["output_scales"].as_array().expect("training calibrates the model it writes");
    assert_eq!(scales.len(), 8, "one scale per convolution: {meta}");
    assert!(scales.iter().all(|s| s.as_f64().unwrap() > 0.0), "{scales:?}");
    assert_eq!(meta["int8"]["images"], 4);
    // The same model without its calibration (as models from before int8 are).
    let mut bare = meta.clone();
    bare.as_object_mut().unwrap().remove("int8");
    let uncalibrated = d.path().join("bare.gnet");
    let bytes = std::fs::read(&model).unwrap();
    let (_, weights) = grasp_data::container::split(&bytes).unwrap();
    std::fs::write(&uncalibrated, grasp_data::container::encode(&serde_json::to_vec(&bare).unwrap(), weights)).unwrap();
    let run = |m: &std::path::Path, precision: &str| {
        let p = d.path().join("r.json");
        let out = grasp(&[
            "eval",
            "--dataset",
            data.to_str().unwrap(),
            "--model",
            m.to_str().unwrap(),
            "--precision",
            precision,
            "--json",
            p.to_str().unwrap(),
            "--quiet",
        ]);
        (out, p)
    };
    let (out, _) = run(&uncalibrated, "int8");
    assert!(!out.status.success(), "int8 without a calibration must fail");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("bare.gnet") && err.contains("grasp calibrate"), "the error names the model and the fix: {err}");
    // auto falls back to f32 there (on a CPU without bf16 units).
    let (out, p) = run(&uncalibrated, "auto");
    ok(&out);
    let want = if json(&p)["engine"]["bf16_units"].is_null() { "f32" } else { "bf16" };
    assert_eq!(json(&p)["engine"]["precision"], want);
    // grasp calibrate measures the scales again, on the images the model lists as its own.
    let out = ok(&grasp(&["calibrate", "--model", uncalibrated.to_str().unwrap(), "--dataset", data.to_str().unwrap()]));
    assert!(out.contains("from 384 patches of 4 images"), "{out}");
    let (out, p) = run(&uncalibrated, "int8");
    ok(&out);
    assert_eq!(json(&p)["engine"]["precision"], "int8");
    let again: serde_json::Value = serde_json::from_str(&ok(&grasp(&["model", "--model", uncalibrated.to_str().unwrap()]))).unwrap();
    assert_eq!(again["int8"], meta["int8"], "same images, same seed: the same scales");
}

#[test]
fn auto_precision_is_bf16_exactly_where_the_cpu_has_bf16_units_and_int8_on_other_x86() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    common::synth(&data, 3, 2);
    let p = d.path().join("auto.json");
    ok(&grasp(&["eval", "--dataset", data.to_str().unwrap(), "--json", p.to_str().unwrap(), "--quiet"]));
    let e = &json(&p)["engine"];
    let units = e["bf16_units"].as_str();
    let x86 = cfg!(target_arch = "x86_64");
    let want = match units {
        Some(_) => "bf16",
        None if x86 => "int8",
        None => "f32",
    };
    assert_eq!(e["precision"], want, "engine (the shipped model is calibrated): {e}");
    assert!(!e["cpu"].as_str().unwrap().is_empty(), "the report names the CPU");
    let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap();
    let listed = flags.contains(" amx_bf16") || flags.contains(" avx512_bf16");
    assert_eq!(units.is_some(), listed, "bf16 units {units:?} against /proc/cpuinfo");
}

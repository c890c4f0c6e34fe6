//! The precision the CPU picks: bf16 and f32 reach the same top-1 verdict on the real sample,
//! and `--precision auto` picks bf16 exactly where the CPU has bf16 units.

mod common;
use common::{grasp, json, ok, shared_datasets};

#[test]
fn bf16_and_f32_agree_on_top1_for_at_least_95_percent_of_the_sample() {
    let data = shared_datasets().join("cornell-sample");
    let d = tempfile::tempdir().unwrap();
    let run = |precision: &str| {
        let p = d.path().join(format!("{precision}.json"));
        ok(&grasp(&["eval", "--dataset", data.to_str().unwrap(), "--precision", precision, "--json", p.to_str().unwrap(), "--quiet"]));
        json(&p)
    };
    let (a, b) = (run("f32"), run("bf16"));
    assert_eq!(a["engine"]["precision"], "f32");
    assert_eq!(b["engine"]["precision"], "bf16");
    let (pa, pb) = (a["per_image"].as_array().unwrap(), b["per_image"].as_array().unwrap());
    assert_eq!(pa.len(), 66);
    assert_eq!(pb.len(), 66);
    let same = pa.iter().zip(pb).filter(|(x, y)| {
        assert_eq!(x["image"], y["image"]);
        x["top1"] == y["top1"]
    });
    let same = same.count();
    assert!(same as f64 >= 0.95 * 66.0, "bf16 and f32 top-1 verdicts agree on {same} of 66 images");
}

#[test]
fn auto_precision_is_bf16_exactly_where_the_cpu_has_bf16_units() {
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    common::synth(&data, 3, 2);
    let p = d.path().join("auto.json");
    ok(&grasp(&["eval", "--dataset", data.to_str().unwrap(), "--json", p.to_str().unwrap(), "--quiet"]));
    let e = &json(&p)["engine"];
    let units = e["bf16_units"].as_str();
    assert_eq!(e["precision"], if units.is_some() { "bf16" } else { "f32" }, "engine: {e}");
    assert!(!e["cpu"].as_str().unwrap().is_empty(), "the report names the CPU");
    let flags = std::fs::read_to_string("/proc/cpuinfo").unwrap();
    let listed = flags.contains(" amx_bf16") || flags.contains(" avx512_bf16");
    assert_eq!(units.is_some(), listed, "bf16 units {units:?} against /proc/cpuinfo");
}

//! The DuckDB, polars and pyarrow one-liners of docs/sweeps.md, run as written on a real run and a real
//! sweep, each output checked against what grasp itself reported.

mod common;

use common::{grasp, json, ok, python, synth};
use std::process::Command;

/// The commands between the readers markers of docs/sweeps.md, in order.
fn one_liners() -> Vec<String> {
    let readme = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/../docs/sweeps.md")).unwrap();
    let start = readme.find("<!-- readers:begin -->").expect("docs/sweeps.md has no <!-- readers:begin --> block");
    let end = readme.find("<!-- readers:end -->").expect("docs/sweeps.md has no <!-- readers:end --> marker");
    readme[start..end].lines().filter(|l| l.starts_with("python ")).map(str::to_string).collect()
}

fn floats(s: &str) -> Vec<f64> {
    s.split(|c: char| !(c.is_ascii_digit() || c == '.' || c == '-' || c == 'e')).filter_map(|t| t.parse().ok()).collect()
}

#[test]
fn the_documented_one_liners_read_runs_and_sweeps() {
    let python = python();
    let d = tempfile::tempdir().unwrap();
    let data = d.path().join("data");
    synth(&data, 5, 2);
    let (run, sweep) = (d.path().join("run"), d.path().join("sweep"));
    let (run_json, sweep_json) = (d.path().join("run.json"), d.path().join("sweep.json"));
    let small = ["--swarm-size", "12", "--dataset", data.to_str().unwrap(), "--quiet"];
    let mut args = vec!["run", "--cell", "e2e-readers", "--max-iter", "3", "--out", run.to_str().unwrap(), "--json", run_json.to_str().unwrap()];
    args.extend(small);
    ok(&grasp(&args));
    let mut args = vec![
        "sweep",
        "--cell",
        "e2e-readers",
        "--w",
        "0.5,0.9",
        "--iterations",
        "3",
        "--out",
        sweep.to_str().unwrap(),
        "--json",
        sweep_json.to_str().unwrap(),
    ];
    args.extend(small);
    ok(&grasp(&args));
    let run_top1 = json(&run_json)["accuracy_top1"].as_f64().unwrap();
    let trials = json(&sweep_json);
    let trials = trials.as_array().unwrap();
    let best = trials.iter().map(|t| t["accuracy_top1"].as_f64().unwrap()).fold(f64::MIN, f64::max);

    let lines = one_liners();
    assert_eq!(lines.len(), 7, "the readers block of docs/sweeps.md changed: {lines:#?}");
    let outputs: Vec<String> = lines
        .iter()
        .map(|l| {
            let cmd = l.replace("RUN_DIR", run.to_str().unwrap()).replace("SWEEP_DIR", sweep.to_str().unwrap());
            let cmd = format!("'{python}' {}", cmd.strip_prefix("python ").unwrap());
            ok(&Command::new("sh").arg("-c").arg(&cmd).output().unwrap()).trim().to_string()
        })
        .collect();
    for (i, o) in outputs[..3].iter().enumerate() {
        assert!((o.parse::<f64>().unwrap_or(f64::NAN) - run_top1).abs() < 1e-9, "run one-liner {i}: {o} vs {run_top1}");
    }
    for (i, o) in outputs[3..6].iter().enumerate() {
        assert!((o.parse::<f64>().unwrap_or(f64::NAN) - best).abs() < 1e-9, "sweep one-liner {i}: {o} vs {best}");
    }
    // (trial, w, top-1) per trial.
    let joined = floats(&outputs[6]);
    assert_eq!(joined.len(), 3 * trials.len(), "{}", outputs[6]);
    for (t, row) in trials.iter().zip(joined.chunks(3)) {
        assert_eq!(row[0], t["trial"].as_f64().unwrap());
        assert_eq!(row[1], t["w"].as_f64().unwrap());
        assert!((row[2] - t["accuracy_top1"].as_f64().unwrap()).abs() < 1e-9, "{}", outputs[6]);
    }
}

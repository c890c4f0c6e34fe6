//! A sweep's report: accuracy over each varied setting, a w x c1 heat map, and ms per image
//! against accuracy with the Pareto front; then the trials as a table.

use crate::report_cmd::{Report, pct};
use anyhow::Result;
use grasp_report::plot::{self, BLUE_, ORANGE_, Series};
use grasp_store::trials::{COMPLETE, TrialRow};
use std::path::Path;

/// A setting's value in a row, by its column name.
fn value(r: &TrialRow, name: &str) -> f64 {
    match name {
        "w" => r.w,
        "c1" => r.c1,
        "c2" => r.c2,
        "swarm_size" => f64::from(r.swarm_size),
        "iterations" => f64::from(r.iterations),
        "prob" => r.prob,
        _ => r.init_threshold,
    }
}

/// The settings the sweep varied (from sweep.json), else every one that differs across rows.
fn varied(dir: &Path, rows: &[TrialRow]) -> Vec<String> {
    let from_plan = std::fs::read_to_string(dir.join(crate::sweep_trials::PLAN_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v.get("space")?.as_object().map(|m| m.keys().cloned().collect::<Vec<_>>()));
    let all = ["w", "c1", "c2", "swarm_size", "iterations", "prob", "init_threshold"];
    let mut names =
        from_plan.unwrap_or_else(|| all.iter().filter(|n| rows.iter().any(|r| value(r, n) != value(&rows[0], n))).map(|n| n.to_string()).collect());
    names.sort_by_key(|n| all.iter().position(|a| a == n));
    names
}

/// A setting's value to 4 decimals, without trailing zeros.
fn short(v: f64) -> String {
    format!("{v:.4}").trim_end_matches('0').trim_end_matches('.').to_string()
}

pub fn sweep_report(dir: &Path, r: &mut Report) -> Result<()> {
    let rows = grasp_store::read_trials(dir)?;
    let done: Vec<&TrialRow> = rows.iter().filter(|t| t.state == COMPLETE && t.accuracy_top1.is_some()).collect();
    let names = varied(dir, &rows);
    let best = done.iter().max_by(|a, b| a.objective.unwrap_or(f64::MIN).total_cmp(&b.objective.unwrap_or(f64::MIN)));
    r.page.figures(&[
        ("trials".into(), format!("{} ({} complete)", rows.len(), done.len())),
        ("settings varied".into(), names.join(", ")),
        (
            "best trial".into(),
            best.map_or("-".into(), |b| {
                format!(
                    "{} (top-1 {}, top-k {}, {})",
                    b.trial,
                    pct(b.accuracy_top1),
                    pct(b.accuracy_topk),
                    names.iter().map(|n| format!("{n}={}", short(value(b, n)))).collect::<Vec<_>>().join(" ")
                )
            }),
        ),
    ]);
    if done.is_empty() {
        r.page.paragraph("No trial has completed yet: nothing to plot.");
        return Ok(());
    }
    r.page.heading("Accuracy over each setting");
    for n in &names {
        let s = |label: &str, get: fn(&TrialRow) -> Option<f64>, colour| Series {
            label: label.into(),
            points: done.iter().filter_map(|t| Some((value(t, n), 100.0 * get(t)?))).collect(),
            colour,
        };
        let series = [s("top-1", |t| t.accuracy_top1, BLUE_), s("top-k", |t| t.accuracy_topk, ORANGE_)];
        r.picture(
            &format!("accuracy-{n}.png"),
            plot::scatter(&format!("Accuracy against {n}"), n, "accuracy (%)", &series, Some(-2.0..102.0)),
            &format!("Top-1 (blue) and top-k (orange) accuracy of each complete trial against its {n}. The other settings vary too, so a trend here mixes their effects."),
        )?;
    }
    r.page.heading("w x c1");
    let cells: Vec<(f64, f64, f64)> = done.iter().filter_map(|t| Some((t.w, t.c1, t.accuracy_top1?))).collect();
    r.picture(
        "heatmap-w-c1.png",
        plot::heatmap("Mean top-1 accuracy over w and c1", "w (inertia)", "c1 (cognitive)", &cells),
        "Mean top-1 accuracy of the trials in each (w, c1) cell, with the number of trials in brackets; grey cells had none. Few distinct values get a cell each, more are binned six ways.",
    )?;
    r.page.heading("Speed against accuracy");
    let pts: Vec<(f64, f64)> = done.iter().filter_map(|t| Some((t.ms_per_image_mean?, 100.0 * t.accuracy_top1?))).collect();
    let front = grasp_sweep::pareto_front(&pts);
    r.picture(
        "pareto.png",
        plot::pareto("ms per image against top-1 accuracy", "top-1 accuracy (%)", &pts, &front),
        "Each complete trial's mean compute per image (preprocessing plus scoring, whatever else ran beside it) against its top-1 accuracy. Red: the Pareto front, the trials that no other trial beats on both.",
    )?;
    r.page.heading("Trials");
    let header: Vec<String> = ["trial", "state"]
        .iter()
        .map(|s| s.to_string())
        .chain(names.iter().cloned())
        .chain(["top-1", "top-k", "ms/image", "evals/image", "s"].iter().map(|s| s.to_string()))
        .collect();
    let table: Vec<Vec<String>> = rows
        .iter()
        .map(|t| {
            let mut c = vec![t.trial.to_string(), t.state.clone()];
            c.extend(names.iter().map(|n| short(value(t, n))));
            c.push(pct(t.accuracy_top1));
            c.push(pct(t.accuracy_topk));
            c.push(t.ms_per_image_mean.map_or("-".into(), |v| format!("{v:.1}")));
            c.push(t.evaluations_per_image_mean.map_or("-".into(), |v| format!("{v:.0}")));
            c.push(t.duration_s.map_or("-".into(), |v| format!("{v:.1}")));
            c
        })
        .collect();
    r.page.table(&header, &table);
    Ok(())
}

//! A sweep's report: accuracy over each varied setting, a w x c1 heat map, and ms per image
//! against accuracy with the Pareto front; then the trials as a table.

use crate::page::{Report, pct};
use crate::plot::{self, BLUE_, ORANGE_, Series};
use anyhow::Result;
use grasp_store::trials::{COMPLETE, TrialRow};
use grasp_sweep::Param;
use std::path::Path;

/// The settings the sweep varied (from sweep.json), else every one that differs across rows.
fn varied(dir: &Path, rows: &[TrialRow]) -> Vec<Param> {
    let from_plan = std::fs::read_to_string(dir.join(grasp_store::trials::PLAN_FILE))
        .ok()
        .and_then(|t| serde_json::from_str::<serde_json::Value>(&t).ok())
        .and_then(|v| v.get("space")?.as_object().map(|m| m.keys().filter_map(|k| Param::from_name(k)).collect::<Vec<_>>()));
    let mut params = from_plan.unwrap_or_else(|| Param::ALL.into_iter().filter(|&p| rows.iter().any(|r| r.value(p) != rows[0].value(p))).collect());
    params.sort();
    params
}

pub fn sweep_report(dir: &Path, r: &mut Report) -> Result<()> {
    let rows = grasp_store::read_trials(dir)?;
    let done: Vec<&TrialRow> = rows.iter().filter(|t| t.state == COMPLETE && t.accuracy_top1.is_some()).collect();
    let params = varied(dir, &rows);
    let best = done.iter().max_by(|a, b| a.objective.unwrap_or(f64::MIN).total_cmp(&b.objective.unwrap_or(f64::MIN)));
    r.page.figures(&[
        ("trials".into(), format!("{} ({} complete)", rows.len(), done.len())),
        ("settings varied".into(), params.iter().map(|p| p.name()).collect::<Vec<_>>().join(", ")),
        (
            "best trial".into(),
            best.map_or("-".into(), |b| {
                format!(
                    "{} (top-1 {}, top-k {}, {})",
                    b.trial,
                    pct(b.accuracy_top1),
                    pct(b.accuracy_topk),
                    params.iter().map(|&p| format!("{}={}", p.name(), p.format(b.value(p)))).collect::<Vec<_>>().join(" ")
                )
            }),
        ),
    ]);
    if done.is_empty() {
        r.page.paragraph("No trial has completed yet: nothing to plot.");
        return Ok(());
    }
    r.page.heading("Accuracy over each setting");
    for &p in &params {
        let n = p.name();
        let s = |label: &str, get: fn(&TrialRow) -> Option<f64>, colour| Series {
            label: label.into(),
            points: done.iter().filter_map(|t| Some((t.value(p), 100.0 * get(t)?))).collect(),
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
        .chain(params.iter().map(|p| p.name().to_string()))
        .chain(["top-1", "top-k", "ms/image", "evals/image", "s"].iter().map(|s| s.to_string()))
        .collect();
    let table: Vec<Vec<String>> = rows
        .iter()
        .map(|t| {
            let mut c = vec![t.trial.to_string(), t.state.clone()];
            c.extend(params.iter().map(|&p| p.format(t.value(p))));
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

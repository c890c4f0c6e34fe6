//! A run's report: how the swarms' global best rose, the score distributions of hits and
//! misses, and a contact sheet of the worst frames, zoomed and annotated.

use crate::annotate::{Tile, contact_sheet, zoomed};
use crate::page::{Report, pct, summary};
use crate::plot::{self, GREEN_, RED_, Series};
use anyhow::{Context, Result};
use grasp_store::ResultRow;
use std::collections::BTreeMap;
use std::path::Path;

/// Curves shown faintly on the convergence plot (all of them go into the mean).
const CURVES_SHOWN: usize = 80;
const TILE: usize = 220;

pub fn run_report(dir: &Path, worst: usize, r: &mut Report) -> Result<()> {
    let rows = grasp_store::read_results(dir)?;
    let top: Vec<&ResultRow> = rows.iter().filter(|x| x.rank == Some(0)).collect();
    let judged: Vec<&&ResultRow> = top.iter().filter(|x| x.top1.is_some()).collect();
    let hits = judged.iter().filter(|x| x.top1 == Some(true)).count();
    let frac = |n: usize| (!judged.is_empty()).then(|| n as f64 / judged.len() as f64);
    let s = summary(dir);
    r.page.figures(&[
        ("frames".into(), format!("{} with grasps, {} failed", top.len(), rows.iter().filter(|x| x.error.is_some()).count())),
        ("top-1 accuracy (IoU > 0.25)".into(), pct(frac(hits))),
        ("top-k accuracy (IoU > 0.25)".into(), pct(frac(judged.iter().filter(|x| x.topk == Some(true)).count()))),
        ("evaluations per frame".into(), format!("{:.0}", top.iter().map(|x| f64::from(x.evaluations)).sum::<f64>() / top.len().max(1) as f64)),
        (
            "detector".into(),
            s.as_ref().map_or("- (no run.json: the run has not ended)".into(), |s| serde_json::to_string(&s.detector.pso).unwrap_or_default()),
        ),
    ]);

    r.page.heading("Convergence");
    let batches = grasp_store::read_batch_bests(dir)?;
    let mut curves: BTreeMap<u64, Vec<f64>> = BTreeMap::new();
    for b in &batches {
        let c = curves.entry(b.frame).or_default();
        // A new initial swarm restarts the search: its best is what counts from then on.
        let prev = if b.phase == "init" { f64::NEG_INFINITY } else { c.last().copied().unwrap_or(f64::NEG_INFINITY) };
        c.push(prev.max(f64::from(b.best)));
    }
    if curves.is_empty() {
        r.page.paragraph("No candidates table (the run was made with --no-candidates): no convergence plot.");
    } else {
        let all: Vec<Vec<f64>> = curves.into_values().collect();
        let shown: Vec<Vec<f64>> = all.iter().take(CURVES_SHOWN).cloned().collect();
        let curves_plot = plot::convergence(&format!("Global best per swarm iteration ({} frames)", all.len()), &shown);
        r.picture(
            "convergence.png",
            curves_plot,
            "Each frame's global best score after each scored batch of its swarm (faint; initial swarms first), and their mean (bold). A frame that stopped early keeps its final best in the mean.",
        )?;
    }

    r.page.heading("Scores of hits and misses");
    let score_of = |want: bool| Series {
        label: if want { "top-1 hit".into() } else { "top-1 miss".into() },
        points: judged.iter().filter(|x| x.top1 == Some(want)).filter_map(|x| Some((f64::from(x.score?), 0.0))).collect(),
        colour: if want { GREEN_ } else { RED_ },
    };
    r.picture(
        "scores.png",
        plot::histogram("Top-1 score of frames whose best grasp hit or missed", "score of the returned grasp", &[score_of(true), score_of(false)], 20),
        "How confident the scorer was in each frame's returned grasp, split by whether it matched a label (IoU > 0.25 within 30 degrees). Overlap means the score cannot tell a good grasp from a bad one there.",
    )?;

    r.page.heading("Worst frames");
    match worst_sheet(dir, &rows, &top, worst) {
        Ok(Some(img)) => r.picture(
            "worst.png",
            Ok(img),
            "The frames whose best grasp missed by the most (lowest best IoU over their returned grasps), zoomed to the object: labels in green, the returned grasp in red, the other returned grasps in orange; the blue sides are where the gripper opens.",
        )?,
        Ok(None) => r.page.paragraph("Every judged frame's best grasp hit: no worst frames to show."),
        Err(e) => r.page.paragraph(&format!("No contact sheet: {e:#}")),
    }
    Ok(())
}

/// Up to `n` missed frames, least overlap first, as a contact sheet.
fn worst_sheet(dir: &Path, all: &[ResultRow], top: &[&ResultRow], n: usize) -> Result<Option<grasp_core::RgbImage>> {
    let mut missed: Vec<&&ResultRow> = top.iter().filter(|x| x.top1 == Some(false)).collect();
    if missed.is_empty() || n == 0 {
        return Ok(None);
    }
    missed.sort_by(|a, b| a.best_iou.unwrap_or(0.0).total_cmp(&b.best_iou.unwrap_or(0.0)).then(a.frame.cmp(&b.frame)));
    let job_file = dir.join(grasp_store::JOB_FILE);
    let text = std::fs::read_to_string(&job_file).with_context(|| format!("cannot read {}", job_file.display()))?;
    let job: grasp_wire::job::JobSpec = serde_json::from_str(&text).with_context(|| format!("{} is not a job", job_file.display()))?;
    let data = grasp_data::Dataset::open(Path::new(&job.source)).map_err(|e| anyhow::anyhow!("the run's dataset: {e}"))?;
    let mut tiles = Vec::new();
    for m in missed.into_iter().take(n) {
        let sample = data.get(&m.image).ok_or_else(|| anyhow::anyhow!("{} is not in {}", m.image, job.source))?.load()?;
        let preds: Vec<grasp_core::Rectangle> = all
            .iter()
            .filter(|x| x.frame == m.frame && x.rank.is_some())
            .filter_map(|x| x.grasp.map(|g| grasp_core::Grasp { x: g[0], y: g[1], theta: g[2], h: g[3], w: g[4] }.rectangle()))
            .collect();
        tiles.push(Tile {
            image: zoomed(&sample.image, &sample.positives, &preds, TILE),
            caption: format!("{}  best IoU {:.2}  score {:.2}", m.image, m.best_iou.unwrap_or(0.0), m.score.unwrap_or(f32::NAN)),
        });
    }
    let sheet = contact_sheet(&format!("The {} worst frames", tiles.len()), &tiles, 3).map_err(|e| anyhow::anyhow!(e))?;
    Ok(Some(sheet))
}

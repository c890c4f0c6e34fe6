//! The `grasp eval` report: a JSON document other tools depend on (keys listed in the issue
//! contract) and the same summary as a readable table.

use grasp_core::config::DetectorConfig;
use grasp_core::detect::Detected;
use grasp_core::outcome::{FrameOutcome, RunSummary};
use serde::Serialize;

#[derive(Debug, Clone, Serialize)]
pub struct PerImage {
    pub image: String,
    /// top1, topk, top1_iou20, topk_iou20, best_iou, best_angle_err_deg (null without a
    /// prediction) and ious (gated IoU of each judged prediction, best first), inline.
    #[serde(flatten)]
    pub verdict: grasp_core::outcome::Verdict,
    pub ms: Option<f64>,
    pub evaluations: Option<usize>,
    pub iterations: Option<usize>,
    /// Best first, original pixels.
    pub grasps: Vec<Detected>,
}

#[derive(Debug, Clone, Serialize)]
pub struct Skipped {
    pub image: String,
    pub error: String,
}

#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    pub dataset: String,
    /// "oracle", "model:<file>" or "predictions:<file>".
    pub scorer: String,
    pub top_k: usize,
    pub images: usize,
    pub accuracy_top1: f64,
    pub accuracy_topk: f64,
    pub accuracy_top1_iou20: f64,
    pub accuracy_topk_iou20: f64,
    pub ms_per_image_mean: Option<f64>,
    pub ms_per_image_p95: Option<f64>,
    pub evaluations_per_image_mean: Option<f64>,
    pub iterations_per_image_mean: Option<f64>,
    /// Wall clock from the first image in to the last result out, start-up excluded.
    pub images_per_second: Option<f64>,
    pub skipped: Vec<Skipped>,
    /// The detector configuration (absent when judging external predictions).
    pub config: Option<serde_json::Value>,
    /// How the in-process detector ran: CPU, precision, workers and where the time went
    /// (absent for external predictions and for pipeline runs).
    pub engine: Option<EngineReport>,
    pub per_image: Vec<PerImage>,
}

/// The machine side of an in-process evaluation: every figure names the CPU it ran on.
#[derive(Debug, Clone, Serialize)]
pub struct EngineReport {
    pub cpu: String,
    /// bf16 units found at start (`amx-bf16`, `avx512-bf16`) or null.
    pub bf16_units: Option<&'static str>,
    /// Inference precision that ran (null for the oracle).
    pub precision: Option<String>,
    pub workers: usize,
    pub torch_threads_per_worker: usize,
    pub in_flight_per_worker: usize,
    /// Seconds summed over the workers, per stage.
    pub timing: grasp_core::search::StageTimes,
    /// Share of the detector's time in the forward pass.
    pub forward_share: f64,
    /// The CNN's FLOP per scored patch (test-time flips count twice; null for the oracle).
    pub flop_per_patch: Option<f64>,
    /// The f32 peak of the cores the workers ran on, from vector width and clock.
    pub peak_f32_gflops: Option<f64>,
}

impl EngineReport {
    pub fn new(
        precision: Option<grasp_model::Precision>,
        workers: usize,
        threads: usize,
        in_flight: usize,
        timing: grasp_core::search::StageTimes,
        flop_per_patch: Option<f64>,
    ) -> Self {
        let cores = (workers * threads).min(std::thread::available_parallelism().map_or(1, |n| n.get()));
        EngineReport {
            cpu: grasp_model::cpu::cpu_model(),
            bf16_units: grasp_model::cpu::native_bf16(),
            precision: precision.map(|p| p.to_string()),
            workers,
            torch_threads_per_worker: threads,
            in_flight_per_worker: in_flight,
            forward_share: share(&timing),
            timing,
            flop_per_patch,
            peak_f32_gflops: grasp_model::cpu::peak_f32_gflops(cores),
        }
    }
}

fn share(t: &grasp_core::search::StageTimes) -> f64 {
    if t.total_s() > 0.0 { t.forward_s / t.total_s() } else { 0.0 }
}

fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Nearest-rank 95th percentile.
pub fn p95(v: &[f64]) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let rank = ((0.95 * s.len() as f64).ceil() as usize).clamp(1, s.len());
    Some(s[rank - 1])
}

impl EvalReport {
    /// Aggregates per-image results. `wall_s` is the wall clock of the whole loop.
    pub fn new(
        dataset: String,
        scorer: String,
        top_k: usize,
        per_image: Vec<PerImage>,
        skipped: Vec<Skipped>,
        wall_s: Option<f64>,
        config: Option<serde_json::Value>,
    ) -> Self {
        let n = per_image.len();
        let frac = |f: fn(&PerImage) -> bool| if n == 0 { 0.0 } else { per_image.iter().filter(|p| f(p)).count() as f64 / n as f64 };
        let ms: Vec<f64> = per_image.iter().filter_map(|p| p.ms).collect();
        let evals: Vec<f64> = per_image.iter().filter_map(|p| p.evaluations.map(|e| e as f64)).collect();
        let iters: Vec<f64> = per_image.iter().filter_map(|p| p.iterations.map(|e| e as f64)).collect();
        EvalReport {
            dataset,
            scorer,
            top_k,
            images: n,
            accuracy_top1: frac(|p| p.verdict.top1),
            accuracy_topk: frac(|p| p.verdict.topk),
            accuracy_top1_iou20: frac(|p| p.verdict.top1_iou20),
            accuracy_topk_iou20: frac(|p| p.verdict.topk_iou20),
            ms_per_image_mean: mean(&ms),
            ms_per_image_p95: p95(&ms),
            evaluations_per_image_mean: mean(&evals),
            iterations_per_image_mean: mean(&iters),
            images_per_second: wall_s.filter(|&s| s > 0.0 && n > 0).map(|s| n as f64 / s),
            skipped,
            config,
            engine: None,
            per_image,
        }
    }

    /// The report of a run through a cell, from its frame outcomes (in frame order): the same
    /// figures `grasp eval` gives in-process, with each frame's ingest-to-result latency as its
    /// ms. A frame without labels (a plain image folder) counts as done and is not judged.
    pub fn of_run(
        dataset: String,
        model: &std::path::Path,
        summary: &RunSummary,
        outcomes: Vec<FrameOutcome>,
        det: &DetectorConfig,
    ) -> anyhow::Result<Self> {
        let mut rows = Vec::new();
        let mut skipped = Vec::new();
        for o in outcomes {
            match (o.error, o.verdict) {
                (Some(e), _) => skipped.push(Skipped { image: o.image, error: e }),
                (None, Some(verdict)) => rows.push(PerImage {
                    image: o.image,
                    verdict,
                    ms: Some(o.latency_ms),
                    evaluations: Some(o.evaluations),
                    iterations: Some(o.iterations),
                    grasps: o.grasps,
                }),
                (None, None) => {}
            }
        }
        let config = Some(serde_json::to_value(det)?);
        Ok(EvalReport::new(dataset, format!("model:{}", model.display()), det.pso.top_k, rows, skipped, Some(summary.wall_s), config))
    }

    /// One report from several (the folds of a cross-validation): per-image rows concatenated,
    /// figures recomputed, wall clocks added.
    pub fn pooled(parts: Vec<EvalReport>, scorer: String, config: Option<serde_json::Value>) -> Self {
        let dataset = parts.first().map(|p| p.dataset.clone()).unwrap_or_default();
        let top_k = parts.first().map_or(1, |p| p.top_k);
        let wall: f64 = parts.iter().filter_map(|p| p.images_per_second.map(|ips| p.images as f64 / ips)).sum();
        let (mut rows, mut skipped) = (Vec::new(), Vec::new());
        let mut engine: Option<EngineReport> = None;
        for p in parts {
            rows.extend(p.per_image);
            skipped.extend(p.skipped);
            match (&mut engine, p.engine) {
                (Some(e), Some(pe)) => {
                    e.timing.add(&pe.timing);
                    e.forward_share = share(&e.timing);
                }
                (e @ None, pe) => *e = pe,
                _ => {}
            }
        }
        let mut r = EvalReport::new(dataset, scorer, top_k, rows, skipped, Some(wall), config);
        r.engine = engine;
        r
    }

    /// The summary as a table.
    pub fn table(&self) -> String {
        let pct = |v: f64| format!("{:.1}%", 100.0 * v);
        let opt = |v: Option<f64>, d: usize| v.map_or("-".to_string(), |x| format!("{x:.d$}"));
        let k = self.top_k;
        let rows: Vec<(String, String)> = vec![
            ("dataset".into(), self.dataset.clone()),
            ("scorer".into(), self.scorer.clone()),
            ("images".into(), format!("{} ({} skipped)", self.images, self.skipped.len())),
            ("top-1 accuracy (IoU > 0.25)".into(), pct(self.accuracy_top1)),
            (format!("top-{k} accuracy (IoU > 0.25)"), pct(self.accuracy_topk)),
            ("top-1 accuracy (IoU > 0.20)".into(), pct(self.accuracy_top1_iou20)),
            (format!("top-{k} accuracy (IoU > 0.20)"), pct(self.accuracy_topk_iou20)),
            ("ms per image (mean)".into(), opt(self.ms_per_image_mean, 2)),
            ("ms per image (p95)".into(), opt(self.ms_per_image_p95, 2)),
            ("evaluations per image".into(), opt(self.evaluations_per_image_mean, 1)),
            ("images per second".into(), opt(self.images_per_second, 2)),
            ("wall ms per image (1000 / images per second)".into(), opt(self.images_per_second.map(|v| 1000.0 / v), 2)),
        ];
        let mut rows = rows;
        if let Some(e) = &self.engine {
            let t = &e.timing;
            rows.push(("cpu".into(), format!("{} (bf16 units: {})", e.cpu, e.bf16_units.unwrap_or("none"))));
            rows.push((
                "precision, workers x torch threads, in flight".into(),
                format!("{}, {} x {}, {}", e.precision.as_deref().unwrap_or("-"), e.workers, e.torch_threads_per_worker, e.in_flight_per_worker),
            ));
            let pc = |v: f64| if t.total_s() > 0.0 { format!("{:.1}%", 100.0 * v / t.total_s()) } else { "-".into() };
            rows.push((
                "time: decode / preprocess / cut / forward / pso".into(),
                format!("{} / {} / {} / {} / {}", pc(t.decode_s), pc(t.preprocess_s), pc(t.cut_s), pc(t.forward_s), pc(t.pso_s)),
            ));
        }
        let wk = rows.iter().map(|r| r.0.len()).max().unwrap_or(0);
        let mut s = String::new();
        for (key, v) in rows {
            s.push_str(&format!("  {key:<wk$}  {v}\n"));
        }
        for sk in &self.skipped {
            s.push_str(&format!("  skipped {}: {}\n", sk.image, sk.error));
        }
        s
    }
}

/// Writes the report as pretty JSON.
pub fn write_json(r: &EvalReport, path: &std::path::Path) -> anyhow::Result<()> {
    use anyhow::Context;
    if let Some(d) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(d).with_context(|| format!("cannot create {}", d.display()))?;
    }
    std::fs::write(path, serde_json::to_string_pretty(r)? + "\n").with_context(|| format!("cannot write {}", path.display()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn p95_is_nearest_rank() {
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(p95(&v), Some(19.0));
        assert_eq!(p95(&[3.0]), Some(3.0));
        assert_eq!(p95(&[]), None);
    }
}

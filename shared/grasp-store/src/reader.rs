//! Reads a run back (for `grasp run`'s report and for tests).

use arrow_array::{Array, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::reader::{FileReader, SerializedFileReader};
use std::path::Path;

use crate::error::StoreError;

fn err(path: &Path, e: impl std::fmt::Display) -> StoreError {
    StoreError::Io { path: path.to_path_buf(), message: e.to_string() }
}

/// One row of the results table (geometry in original pixels).
#[derive(Debug, Clone, PartialEq)]
pub struct ResultRow {
    pub run_id: u64,
    pub frame: u64,
    pub image: String,
    pub path: String,
    pub rank: Option<u32>,
    pub grasp: Option<[f64; 5]>,
    pub score: Option<f32>,
    pub iterations: u32,
    pub evaluations: u32,
    pub top1: Option<bool>,
    pub topk: Option<bool>,
    pub error: Option<String>,
    pub camera: u32,
    pub converged: bool,
    pub latency_ms: f64,
    pub compute_ms: f64,
    pub top1_iou20: Option<bool>,
    pub topk_iou20: Option<bool>,
    pub best_iou: Option<f64>,
    pub iou: Option<f64>,
    pub best_angle_err_deg: Option<f64>,
}

fn batches(path: &Path) -> Result<Vec<RecordBatch>, StoreError> {
    let f = std::fs::File::open(path).map_err(|e| err(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| err(path, e))?.build().map_err(|e| err(path, e))?;
    reader.map(|b| b.map_err(|e| err(path, e))).collect()
}

pub(crate) fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T, StoreError> {
    b.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<T>()).ok_or_else(|| err(path, format!("column {name} missing or of another type")))
}

/// Every row of the results parts of the run in `dir`, in part order.
pub fn read_results(dir: &Path) -> Result<Vec<ResultRow>, StoreError> {
    let mut rows = Vec::new();
    for (_, path) in crate::parts::list_parts(dir, crate::RESULTS)? {
        rows.extend(read_results_part(&path)?);
    }
    Ok(rows)
}

/// The frames (seq) with results on disk in `dir`.
pub fn frames_in_results(dir: &Path) -> Result<std::collections::BTreeSet<u64>, StoreError> {
    let mut frames = std::collections::BTreeSet::new();
    for (_, path) in crate::parts::list_parts(dir, crate::RESULTS)? {
        for b in batches(&path)? {
            frames.extend(col::<UInt64Array>(&b, "frame", &path)?.values().iter().copied());
        }
    }
    Ok(frames)
}

/// One scored batch of a frame's swarm, as the candidates table has it.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoredBatch {
    pub frame: u64,
    pub phase: String,
    pub iteration: u32,
    pub best: f32,
}

/// The best score of each scored batch of the run in `dir`, in the order the swarms ran them
/// (each frame's batches are consecutive rows of one iteration).
pub fn read_batch_bests(dir: &Path) -> Result<Vec<ScoredBatch>, StoreError> {
    let mut out: Vec<ScoredBatch> = Vec::new();
    for (_, path) in crate::parts::list_parts(dir, crate::CANDIDATES)? {
        for b in batches(&path)? {
            let (frame, phase) = (col::<UInt64Array>(&b, "frame", &path)?, col::<StringArray>(&b, "phase", &path)?);
            let (iter, score) = (col::<UInt32Array>(&b, "iteration", &path)?, col::<Float32Array>(&b, "score", &path)?);
            for i in 0..b.num_rows() {
                let (f, p, it, s) = (frame.value(i), phase.value(i), iter.value(i), score.value(i));
                match out.last_mut() {
                    Some(last) if last.frame == f && last.iteration == it && last.phase == p => last.best = last.best.max(s),
                    _ => out.push(ScoredBatch { frame: f, phase: p.to_string(), iteration: it, best: s }),
                }
            }
        }
    }
    Ok(out)
}

fn read_results_part(path: &Path) -> Result<Vec<ResultRow>, StoreError> {
    let mut rows = Vec::new();
    for b in batches(path)? {
        let run = col::<UInt64Array>(&b, "run_id", path)?;
        let frame = col::<UInt64Array>(&b, "frame", path)?;
        let image = col::<StringArray>(&b, "image", path)?;
        let source = col::<StringArray>(&b, "path", path)?;
        let rank = col::<UInt32Array>(&b, "rank", path)?;
        let g: Vec<&Float64Array> = ["x", "y", "theta", "h", "w"].iter().map(|n| col::<Float64Array>(&b, n, path)).collect::<Result<_, _>>()?;
        let score = col::<Float32Array>(&b, "score", path)?;
        let iters = col::<UInt32Array>(&b, "iterations", path)?;
        let evals = col::<UInt32Array>(&b, "evaluations", path)?;
        let top1 = col::<BooleanArray>(&b, "top1", path)?;
        let topk = col::<BooleanArray>(&b, "topk", path)?;
        let error = col::<StringArray>(&b, "error", path)?;
        let camera = col::<UInt32Array>(&b, "camera", path)?;
        let converged = col::<BooleanArray>(&b, "converged", path)?;
        let latency = col::<Float64Array>(&b, "latency_ms", path)?;
        let compute = col::<Float64Array>(&b, "compute_ms", path)?;
        let top1_20 = col::<BooleanArray>(&b, "top1_iou20", path)?;
        let topk_20 = col::<BooleanArray>(&b, "topk_iou20", path)?;
        let best_iou = col::<Float64Array>(&b, "best_iou", path)?;
        let iou = col::<Float64Array>(&b, "iou", path)?;
        let angle = col::<Float64Array>(&b, "best_angle_err_deg", path)?;
        let opt_b = |a: &BooleanArray, i: usize| (!a.is_null(i)).then(|| a.value(i));
        let opt_f = |a: &Float64Array, i: usize| (!a.is_null(i)).then(|| a.value(i));
        for i in 0..b.num_rows() {
            rows.push(ResultRow {
                run_id: run.value(i),
                frame: frame.value(i),
                image: image.value(i).to_string(),
                path: source.value(i).to_string(),
                rank: (!rank.is_null(i)).then(|| rank.value(i)),
                grasp: (!g[0].is_null(i)).then(|| [0, 1, 2, 3, 4].map(|k| g[k].value(i))),
                score: (!score.is_null(i)).then(|| score.value(i)),
                iterations: iters.value(i),
                evaluations: evals.value(i),
                top1: opt_b(top1, i),
                topk: opt_b(topk, i),
                error: (!error.is_null(i)).then(|| error.value(i).to_string()),
                camera: camera.value(i),
                converged: converged.value(i),
                latency_ms: latency.value(i),
                compute_ms: compute.value(i),
                top1_iou20: opt_b(top1_20, i),
                topk_iou20: opt_b(topk_20, i),
                best_iou: opt_f(best_iou, i),
                iou: opt_f(iou, i),
                best_angle_err_deg: opt_f(angle, i),
            });
        }
    }
    Ok(rows)
}

/// The frames of the run in `dir` as the orchestrator reported them (grasps best first, the
/// verdict where the frame had labels), in frame order: a resumed run's report covers the
/// frames of its earlier attempts with these.
pub fn read_outcomes(dir: &Path) -> Result<Vec<grasp_core::outcome::FrameOutcome>, StoreError> {
    use grasp_core::detect::Detected;
    use grasp_core::outcome::{FrameOutcome, Verdict};
    let mut by_frame: std::collections::BTreeMap<u64, Vec<ResultRow>> = Default::default();
    for r in read_results(dir)? {
        by_frame.entry(r.frame).or_default().push(r);
    }
    let mut out = Vec::with_capacity(by_frame.len());
    for (seq, mut rows) in by_frame {
        rows.sort_by_key(|r| r.rank);
        let first = &rows[0];
        let verdict = match (first.top1, first.topk, first.top1_iou20, first.topk_iou20, first.best_iou) {
            (Some(top1), Some(topk), Some(top1_iou20), Some(topk_iou20), Some(best_iou)) => Some(Verdict {
                top1,
                topk,
                top1_iou20,
                topk_iou20,
                best_iou,
                best_angle_err_deg: first.best_angle_err_deg,
                ious: rows.iter().filter_map(|r| r.iou).collect(),
            }),
            _ => None,
        };
        let grasps = rows
            .iter()
            .filter_map(|r| Some((r.grasp?, r.score?)))
            .map(|([x, y, theta, h, w], score)| Detected { x, y, theta, h, w, score })
            .collect();
        out.push(FrameOutcome {
            seq,
            image: first.image.clone(),
            path: first.path.clone(),
            camera: first.camera,
            grasps,
            iterations: first.iterations as usize,
            evaluations: first.evaluations as usize,
            converged: first.converged,
            latency_ms: first.latency_ms,
            compute_ms: first.compute_ms,
            verdict,
            error: first.error.clone(),
        });
    }
    Ok(out)
}

/// The footer's key-value metadata.
pub fn read_kv_metadata(path: &Path) -> Result<Vec<(String, String)>, StoreError> {
    let f = std::fs::File::open(path).map_err(|e| err(path, e))?;
    let r = SerializedFileReader::new(f).map_err(|e| err(path, e))?;
    Ok(r.metadata()
        .file_metadata()
        .key_value_metadata()
        .map(|kv| kv.iter().map(|k| (k.key.clone(), k.value.clone().unwrap_or_default())).collect())
        .unwrap_or_default())
}

/// Rows, row groups and part files of one table of the run in `dir`, from the footers.
pub fn count_table(dir: &Path, table: &str) -> Result<(u64, usize, usize), StoreError> {
    let parts = crate::parts::list_parts(dir, table)?;
    let (mut rows, mut groups) = (0, 0);
    for (_, p) in &parts {
        let (r, g) = count_rows(p)?;
        rows += r;
        groups += g;
    }
    Ok((rows, groups, parts.len()))
}

/// Rows and row groups of a Parquet file, from its footer.
pub fn count_rows(path: &Path) -> Result<(u64, usize), StoreError> {
    let f = std::fs::File::open(path).map_err(|e| err(path, e))?;
    let r = SerializedFileReader::new(f).map_err(|e| err(path, e))?;
    let m = r.metadata();
    Ok((m.file_metadata().num_rows() as u64, m.num_row_groups()))
}

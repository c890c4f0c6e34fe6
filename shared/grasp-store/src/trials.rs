//! A sweep on disk: `SWEEP_DIR/trials.parquet`, one row per trial, rewritten whole (under a
//! temporary name, fsynced, renamed) each time a trial starts or ends, so a reader or a killed
//! sweep only ever sees a complete file. It is also what a resumed sweep continues from.

use crate::error::{StoreError, io_err};
use crate::faults::NoFaults;
use crate::parts::write_parquet;
use arrow_array::{Array, ArrayRef, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use arrow_schema::{DataType, Field, Schema};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use std::path::Path;
use std::sync::Arc;

pub const TRIALS_FILE: &str = "trials.parquet";
/// A sweep directory's plan: its space, objective and search (written by the sweep, read by
/// its resume and its report).
pub const PLAN_FILE: &str = "sweep.json";

/// A trial's state.
pub const COMPLETE: &str = "complete";
pub const FAILED: &str = "failed";
pub const RUNNING: &str = "running";

/// One trial: its settings, its figures once it finished, and where its run is.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct TrialRow {
    pub trial: u32,
    pub state: String,
    pub w: f64,
    pub c1: f64,
    pub c2: f64,
    pub swarm_size: u32,
    pub iterations: u32,
    pub prob: f64,
    pub init_threshold: f64,
    pub seed: u64,
    pub accuracy_top1: Option<f64>,
    pub accuracy_topk: Option<f64>,
    pub ms_per_image_mean: Option<f64>,
    pub images_per_second: Option<f64>,
    pub evaluations_per_image_mean: Option<f64>,
    /// The sweep's objective for this trial (higher is better).
    pub objective: Option<f64>,
    pub duration_s: Option<f64>,
    pub run_dir: String,
    pub error: Option<String>,
}

impl TrialRow {
    /// One setting's value in this row (its column of trials.parquet).
    pub fn value(&self, p: grasp_sweep::Param) -> f64 {
        // prob and init_threshold are f32 in the detector and widened exactly into the row, so a
        // resumed trial gets back the values it ran with.
        match p {
            grasp_sweep::Param::W => self.w,
            grasp_sweep::Param::C1 => self.c1,
            grasp_sweep::Param::C2 => self.c2,
            grasp_sweep::Param::SwarmSize => f64::from(self.swarm_size),
            grasp_sweep::Param::Iterations => f64::from(self.iterations),
            grasp_sweep::Param::Prob => self.prob,
            grasp_sweep::Param::InitThreshold => self.init_threshold,
        }
    }
}

fn schema() -> Arc<Schema> {
    let f64c = |n: &str, null| Field::new(n, DataType::Float64, null);
    Arc::new(Schema::new(vec![
        Field::new("trial", DataType::UInt32, false),
        Field::new("state", DataType::Utf8, false),
        f64c("w", false),
        f64c("c1", false),
        f64c("c2", false),
        Field::new("swarm_size", DataType::UInt32, false),
        Field::new("iterations", DataType::UInt32, false),
        f64c("prob", false),
        f64c("init_threshold", false),
        Field::new("seed", DataType::UInt64, false),
        f64c("accuracy_top1", true),
        f64c("accuracy_topk", true),
        f64c("ms_per_image_mean", true),
        f64c("images_per_second", true),
        f64c("evaluations_per_image_mean", true),
        f64c("objective", true),
        f64c("duration_s", true),
        Field::new("run_dir", DataType::Utf8, false),
        Field::new("error", DataType::Utf8, true),
    ]))
}

/// Replaces `dir/trials.parquet` with `rows`.
pub fn write_trials(dir: &Path, rows: &[TrialRow]) -> Result<(), StoreError> {
    let path = dir.join(TRIALS_FILE);
    let f64s = |g: fn(&TrialRow) -> f64| Arc::new(Float64Array::from_iter_values(rows.iter().map(g))) as ArrayRef;
    let opt = |g: fn(&TrialRow) -> Option<f64>| Arc::new(rows.iter().map(g).collect::<Float64Array>()) as ArrayRef;
    let u32s = |g: fn(&TrialRow) -> u32| Arc::new(UInt32Array::from_iter_values(rows.iter().map(g))) as ArrayRef;
    let cols: Vec<ArrayRef> = vec![
        u32s(|r| r.trial),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.state.as_str()))),
        f64s(|r| r.w),
        f64s(|r| r.c1),
        f64s(|r| r.c2),
        u32s(|r| r.swarm_size),
        u32s(|r| r.iterations),
        f64s(|r| r.prob),
        f64s(|r| r.init_threshold),
        Arc::new(UInt64Array::from_iter_values(rows.iter().map(|r| r.seed))),
        opt(|r| r.accuracy_top1),
        opt(|r| r.accuracy_topk),
        opt(|r| r.ms_per_image_mean),
        opt(|r| r.images_per_second),
        opt(|r| r.evaluations_per_image_mean),
        opt(|r| r.objective),
        opt(|r| r.duration_s),
        Arc::new(StringArray::from_iter_values(rows.iter().map(|r| r.run_dir.as_str()))),
        Arc::new(rows.iter().map(|r| r.error.as_deref()).collect::<StringArray>()),
    ];
    let batch = RecordBatch::try_new(schema(), cols).map_err(|e| io_err(&path, e))?;
    write_parquet(dir, TRIALS_FILE, &batch, None, &mut NoFaults).map(|_| ())
}

/// The rows of `dir/trials.parquet` (none when the sweep has not started).
pub fn read_trials(dir: &Path) -> Result<Vec<TrialRow>, StoreError> {
    let path = dir.join(TRIALS_FILE);
    if !path.exists() {
        return Ok(Vec::new());
    }
    let e = |x: &dyn std::fmt::Display| io_err(&path, x);
    let f = std::fs::File::open(&path).map_err(|x| e(&x))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(f).map_err(|x| e(&x))?.build().map_err(|x| e(&x))?;
    let mut rows = Vec::new();
    for b in reader {
        let b = b.map_err(|x| e(&x))?;
        rows.extend(batch_rows(&b).map_err(|x| e(&x))?);
    }
    Ok(rows)
}

fn batch_rows(b: &RecordBatch) -> Result<Vec<TrialRow>, String> {
    fn col<'a, T: 'static>(b: &'a RecordBatch, n: &str) -> Result<&'a T, String> {
        b.column_by_name(n).and_then(|c| c.as_any().downcast_ref::<T>()).ok_or_else(|| format!("column {n} is missing or of another type"))
    }
    let f = |n| col::<Float64Array>(b, n);
    let u = |n| col::<UInt32Array>(b, n);
    let s = |n| col::<StringArray>(b, n);
    let opt = |a: &Float64Array, i: usize| (!a.is_null(i)).then(|| a.value(i));
    let (trial, state, w, c1, c2, swarm, iters, prob, init) =
        (u("trial")?, s("state")?, f("w")?, f("c1")?, f("c2")?, u("swarm_size")?, u("iterations")?, f("prob")?, f("init_threshold")?);
    let seed = col::<UInt64Array>(b, "seed")?;
    let (top1, topk, ms, ips, evals, obj, dur) = (
        f("accuracy_top1")?,
        f("accuracy_topk")?,
        f("ms_per_image_mean")?,
        f("images_per_second")?,
        f("evaluations_per_image_mean")?,
        f("objective")?,
        f("duration_s")?,
    );
    let (run_dir, error) = (s("run_dir")?, s("error")?);
    Ok((0..b.num_rows())
        .map(|i| TrialRow {
            trial: trial.value(i),
            state: state.value(i).to_string(),
            w: w.value(i),
            c1: c1.value(i),
            c2: c2.value(i),
            swarm_size: swarm.value(i),
            iterations: iters.value(i),
            prob: prob.value(i),
            init_threshold: init.value(i),
            seed: seed.value(i),
            accuracy_top1: opt(top1, i),
            accuracy_topk: opt(topk, i),
            ms_per_image_mean: opt(ms, i),
            images_per_second: opt(ips, i),
            evaluations_per_image_mean: opt(evals, i),
            objective: opt(obj, i),
            duration_s: opt(dur, i),
            run_dir: run_dir.value(i).to_string(),
            error: (!error.is_null(i)).then(|| error.value(i).to_string()),
        })
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn trials_round_trip_with_nulls() {
        let dir = tempfile::tempdir().unwrap();
        assert!(read_trials(dir.path()).unwrap().is_empty());
        let done = TrialRow {
            trial: 0,
            state: COMPLETE.into(),
            w: 0.61,
            c1: 1.2,
            c2: 1.5,
            swarm_size: 48,
            iterations: 15,
            prob: 1.01,
            init_threshold: 0.7,
            seed: 5,
            accuracy_top1: Some(0.75),
            accuracy_topk: Some(0.9),
            ms_per_image_mean: Some(81.5),
            images_per_second: Some(12.0),
            evaluations_per_image_mean: Some(800.0),
            objective: Some(0.75),
            duration_s: Some(6.5),
            run_dir: "/x/trial-0000".into(),
            error: None,
        };
        let running = TrialRow { trial: 1, state: RUNNING.into(), accuracy_top1: None, objective: None, error: Some("x".into()), ..done.clone() };
        write_trials(dir.path(), &[done.clone(), running.clone()]).unwrap();
        assert_eq!(read_trials(dir.path()).unwrap(), vec![done, running]);
        assert!(!dir.path().join(".trials.parquet.tmp").exists());
    }
}

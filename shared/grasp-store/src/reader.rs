//! Reads a run back (for `grasp run`'s report and for tests).

use arrow_array::{Array, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::reader::{FileReader, SerializedFileReader};
use std::path::Path;

use crate::writer::StoreError;

fn err(path: &Path, e: impl std::fmt::Display) -> StoreError {
    StoreError::Io { path: path.to_path_buf(), message: e.to_string() }
}

/// One row of results.parquet (geometry in original pixels).
#[derive(Debug, Clone, PartialEq)]
pub struct ResultRow {
    pub run_id: u64,
    pub frame: u64,
    pub image: String,
    pub rank: Option<u32>,
    pub grasp: Option<[f64; 5]>,
    pub score: Option<f32>,
    pub iterations: u32,
    pub evaluations: u32,
    pub top1: Option<bool>,
    pub topk: Option<bool>,
    pub error: Option<String>,
}

fn batches(path: &Path) -> Result<Vec<RecordBatch>, StoreError> {
    let f = std::fs::File::open(path).map_err(|e| err(path, e))?;
    let reader = ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| err(path, e))?.build().map_err(|e| err(path, e))?;
    reader.map(|b| b.map_err(|e| err(path, e))).collect()
}

fn col<'a, T: 'static>(b: &'a RecordBatch, name: &str, path: &Path) -> Result<&'a T, StoreError> {
    b.column_by_name(name).and_then(|c| c.as_any().downcast_ref::<T>()).ok_or_else(|| err(path, format!("column {name} missing or of another type")))
}

pub fn read_results(path: &Path) -> Result<Vec<ResultRow>, StoreError> {
    let mut rows = Vec::new();
    for b in batches(path)? {
        let run = col::<UInt64Array>(&b, "run_id", path)?;
        let frame = col::<UInt64Array>(&b, "frame", path)?;
        let image = col::<StringArray>(&b, "image", path)?;
        let rank = col::<UInt32Array>(&b, "rank", path)?;
        let g: Vec<&Float64Array> = ["x", "y", "theta", "h", "w"].iter().map(|n| col::<Float64Array>(&b, n, path)).collect::<Result<_, _>>()?;
        let score = col::<Float32Array>(&b, "score", path)?;
        let iters = col::<UInt32Array>(&b, "iterations", path)?;
        let evals = col::<UInt32Array>(&b, "evaluations", path)?;
        let top1 = col::<BooleanArray>(&b, "top1", path)?;
        let topk = col::<BooleanArray>(&b, "topk", path)?;
        let error = col::<StringArray>(&b, "error", path)?;
        let opt_b = |a: &BooleanArray, i: usize| (!a.is_null(i)).then(|| a.value(i));
        for i in 0..b.num_rows() {
            rows.push(ResultRow {
                run_id: run.value(i),
                frame: frame.value(i),
                image: image.value(i).to_string(),
                rank: (!rank.is_null(i)).then(|| rank.value(i)),
                grasp: (!g[0].is_null(i)).then(|| [0, 1, 2, 3, 4].map(|k| g[k].value(i))),
                score: (!score.is_null(i)).then(|| score.value(i)),
                iterations: iters.value(i),
                evaluations: evals.value(i),
                top1: opt_b(top1, i),
                topk: opt_b(topk, i),
                error: (!error.is_null(i)).then(|| error.value(i).to_string()),
            });
        }
    }
    Ok(rows)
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

/// Rows and row groups of a Parquet file, from its footer.
pub fn count_rows(path: &Path) -> Result<(u64, usize), StoreError> {
    let f = std::fs::File::open(path).map_err(|e| err(path, e))?;
    let r = SerializedFileReader::new(f).map_err(|e| err(path, e))?;
    let m = r.metadata();
    Ok((m.file_metadata().num_rows() as u64, m.num_row_groups()))
}

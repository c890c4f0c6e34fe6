//! Writes a run while it happens: rows are buffered per table and written as one row group
//! (then flushed to the file) whenever a group is full, so a long run keeps little in memory
//! and a crash loses at most the rows of the current groups.

use crate::schema;
use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
use grasp_core::Grasp;
use grasp_core::outcome::FrameOutcome;
use parquet::arrow::ArrowWriter;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use std::fs::File;
use std::path::{Path, PathBuf};
use std::sync::Arc;

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> StoreError {
    StoreError::Io { path: path.to_path_buf(), message: e.to_string() }
}

/// What every row of a run shares, and the run's configuration as key-value metadata.
#[derive(Debug, Clone)]
pub struct RunMeta {
    pub run: u64,
    pub w: f64,
    pub c1: f64,
    pub c2: f64,
    pub swarm_size: u32,
    /// Written into both files' footers (e.g. "grasp.config" -> the detector config as JSON).
    pub kv: Vec<(String, String)>,
}

/// One scored batch of one frame's swarm.
pub struct CandidateBatch<'a> {
    pub frame: u64,
    pub image: &'a str,
    pub camera: u32,
    pub iteration: u32,
    pub phase: &'static str,
    pub particles: &'a [Grasp],
    pub scores: &'a [f32],
    /// The particle that became the swarm's best in this batch, if one did.
    pub new_best: Option<usize>,
}

#[derive(Default)]
struct CandidateRows {
    frame: Vec<u64>,
    /// Per row, an index into `images`: a batch's rows share one name instead of one String
    /// each.
    image: Vec<u32>,
    images: Vec<String>,
    camera: Vec<u32>,
    iteration: Vec<u32>,
    phase: Vec<&'static str>,
    particle: Vec<u32>,
    g: [Vec<f32>; 5],
    score: Vec<f32>,
    best: Vec<bool>,
}

#[derive(Default)]
struct ResultRows {
    frame: Vec<u64>,
    image: Vec<String>,
    path: Vec<String>,
    camera: Vec<u32>,
    rank: Vec<Option<u32>>,
    g: [Vec<Option<f64>>; 5],
    score: Vec<Option<f32>>,
    iterations: Vec<u32>,
    evaluations: Vec<u32>,
    converged: Vec<bool>,
    latency_ms: Vec<f64>,
    compute_ms: Vec<f64>,
    verdict: [Vec<Option<bool>>; 4],
    best_iou: Vec<Option<f64>>,
    error: Vec<Option<String>>,
}

pub struct RunWriter {
    dir: PathBuf,
    meta: RunMeta,
    candidates: Option<ArrowWriter<File>>,
    results: ArrowWriter<File>,
    cand: CandidateRows,
    res: ResultRows,
    cand_group: usize,
    res_group: usize,
    candidate_rows: u64,
}

fn properties(meta: &RunMeta, group: usize) -> WriterProperties {
    let kv = meta.kv.iter().map(|(k, v)| KeyValue::new(k.clone(), v.clone())).collect();
    WriterProperties::builder()
        .set_compression(Compression::ZSTD(ZstdLevel::try_new(3).expect("valid zstd level")))
        .set_max_row_group_row_count(Some(group))
        .set_key_value_metadata(Some(kv))
        .set_created_by(format!("grasp-pipeline {}", env!("CARGO_PKG_VERSION")))
        .build()
}

fn open(path: &Path, schema: Arc<arrow_schema::Schema>, props: WriterProperties) -> Result<ArrowWriter<File>, StoreError> {
    let f = File::create(path).map_err(|e| io_err(path, e))?;
    ArrowWriter::try_new(f, schema, Some(props)).map_err(|e| io_err(path, e))
}

impl RunWriter {
    /// Creates `dir` (and parents) and both files. `log_candidates = false` skips the
    /// candidates table (results only).
    pub fn create(dir: &Path, meta: RunMeta, cand_group: usize, res_group: usize, log_candidates: bool) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        let candidates =
            if log_candidates { Some(open(&dir.join(crate::CANDIDATES_FILE), schema::candidates(), properties(&meta, cand_group))?) } else { None };
        let results = open(&dir.join(crate::RESULTS_FILE), schema::results(), properties(&meta, res_group))?;
        Ok(RunWriter {
            dir: dir.to_path_buf(),
            meta,
            candidates,
            results,
            cand: CandidateRows::default(),
            res: ResultRows::default(),
            cand_group,
            res_group,
            candidate_rows: 0,
        })
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn candidate_rows(&self) -> u64 {
        self.candidate_rows
    }

    pub fn add_candidates(&mut self, b: &CandidateBatch<'_>) -> Result<(), StoreError> {
        if self.candidates.is_none() {
            return Ok(());
        }
        let c = &mut self.cand;
        if c.images.last().is_none_or(|l| l != b.image) {
            c.images.push(b.image.to_string());
        }
        let image = (c.images.len() - 1) as u32;
        for (i, (g, &s)) in b.particles.iter().zip(b.scores).enumerate() {
            c.frame.push(b.frame);
            c.image.push(image);
            c.camera.push(b.camera);
            c.iteration.push(b.iteration);
            c.phase.push(b.phase);
            c.particle.push(i as u32);
            for (col, v) in c.g.iter_mut().zip([g.x, g.y, g.theta, g.h, g.w]) {
                col.push(v as f32);
            }
            c.score.push(s);
            c.best.push(b.new_best == Some(i));
        }
        self.candidate_rows += b.particles.len() as u64;
        if self.cand.frame.len() >= self.cand_group {
            self.write_candidates()?;
        }
        Ok(())
    }

    pub fn add_result(&mut self, o: &FrameOutcome) -> Result<(), StoreError> {
        let r = &mut self.res;
        let rows: Vec<Option<(usize, &grasp_core::detect::Detected)>> =
            if o.grasps.is_empty() { vec![None] } else { o.grasps.iter().enumerate().map(Some).collect() };
        for row in rows {
            r.frame.push(o.seq);
            r.image.push(o.image.clone());
            r.path.push(o.path.clone());
            r.camera.push(o.camera);
            r.rank.push(row.map(|(i, _)| i as u32));
            let vals = row.map(|(_, d)| [d.x, d.y, d.theta, d.h, d.w]);
            for (k, col) in r.g.iter_mut().enumerate() {
                col.push(vals.map(|v| v[k]));
            }
            r.score.push(row.map(|(_, d)| d.score));
            r.iterations.push(o.iterations as u32);
            r.evaluations.push(o.evaluations as u32);
            r.converged.push(o.converged);
            r.latency_ms.push(o.latency_ms);
            r.compute_ms.push(o.compute_ms);
            let v = o.verdict.as_ref();
            let flags = v.map(|v| [v.top1, v.topk, v.top1_iou20, v.topk_iou20]);
            for (k, col) in r.verdict.iter_mut().enumerate() {
                col.push(flags.map(|f| f[k]));
            }
            r.best_iou.push(v.map(|v| v.best_iou));
            r.error.push(o.error.clone());
        }
        if self.res.frame.len() >= self.res_group {
            self.write_results()?;
        }
        Ok(())
    }

    fn write_candidates(&mut self) -> Result<(), StoreError> {
        let Some(w) = self.candidates.as_mut() else { return Ok(()) };
        let c = std::mem::take(&mut self.cand);
        if c.frame.is_empty() {
            return Ok(());
        }
        let n = c.frame.len();
        let [gx, gy, gt, gh, gw] = c.g;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(vec![self.meta.run; n])),
            Arc::new(UInt64Array::from(c.frame)),
            Arc::new(StringArray::from_iter_values(c.image.iter().map(|&i| c.images[i as usize].as_str()))),
            Arc::new(UInt32Array::from(c.camera)),
            Arc::new(UInt32Array::from(c.iteration)),
            Arc::new(StringArray::from(c.phase)),
            Arc::new(UInt32Array::from(c.particle)),
            Arc::new(Float32Array::from(gx)),
            Arc::new(Float32Array::from(gy)),
            Arc::new(Float32Array::from(gt)),
            Arc::new(Float32Array::from(gh)),
            Arc::new(Float32Array::from(gw)),
            Arc::new(Float32Array::from(c.score)),
            Arc::new(BooleanArray::from(c.best)),
        ];
        write_group(w, schema::candidates(), cols, &self.dir.join(crate::CANDIDATES_FILE))
    }

    fn write_results(&mut self) -> Result<(), StoreError> {
        let r = std::mem::take(&mut self.res);
        if r.frame.is_empty() {
            return Ok(());
        }
        let n = r.frame.len();
        let [gx, gy, gt, gh, gw] = r.g;
        let [t1, tk, t1_20, tk_20] = r.verdict;
        let m = &self.meta;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(vec![m.run; n])),
            Arc::new(UInt64Array::from(r.frame)),
            Arc::new(StringArray::from(r.image)),
            Arc::new(StringArray::from(r.path)),
            Arc::new(UInt32Array::from(r.camera)),
            Arc::new(UInt32Array::from(r.rank)),
            Arc::new(Float64Array::from(gx)),
            Arc::new(Float64Array::from(gy)),
            Arc::new(Float64Array::from(gt)),
            Arc::new(Float64Array::from(gh)),
            Arc::new(Float64Array::from(gw)),
            Arc::new(Float32Array::from(r.score)),
            Arc::new(UInt32Array::from(r.iterations)),
            Arc::new(UInt32Array::from(r.evaluations)),
            Arc::new(BooleanArray::from(r.converged)),
            Arc::new(Float64Array::from(r.latency_ms)),
            Arc::new(Float64Array::from(r.compute_ms)),
            Arc::new(BooleanArray::from(t1)),
            Arc::new(BooleanArray::from(tk)),
            Arc::new(BooleanArray::from(t1_20)),
            Arc::new(BooleanArray::from(tk_20)),
            Arc::new(Float64Array::from(r.best_iou)),
            Arc::new(StringArray::from(r.error)),
            Arc::new(Float64Array::from(vec![m.w; n])),
            Arc::new(Float64Array::from(vec![m.c1; n])),
            Arc::new(Float64Array::from(vec![m.c2; n])),
            Arc::new(UInt32Array::from(vec![m.swarm_size; n])),
        ];
        write_group(&mut self.results, schema::results(), cols, &self.dir.join(crate::RESULTS_FILE))
    }

    /// Writes what is buffered and closes both files. Returns the bytes of candidates.parquet
    /// (0 without candidates). The summary is written separately ([`write_summary`]) since it
    /// reports these bytes.
    pub fn finish(mut self) -> Result<u64, StoreError> {
        self.write_candidates()?;
        self.write_results()?;
        let mut cand_bytes = 0;
        if let Some(w) = self.candidates.take() {
            let path = self.dir.join(crate::CANDIDATES_FILE);
            w.close().map_err(|e| io_err(&path, e))?;
            cand_bytes = std::fs::metadata(&path).map_err(|e| io_err(&path, e))?.len();
        }
        let path = self.dir.join(crate::RESULTS_FILE);
        self.results.close().map_err(|e| io_err(&path, e))?;
        Ok(cand_bytes)
    }
}

/// Writes the columns as one row group and flushes it: the rows reach the file now instead of
/// waiting for close().
fn write_group(w: &mut ArrowWriter<File>, schema: Arc<arrow_schema::Schema>, cols: Vec<ArrayRef>, path: &Path) -> Result<(), StoreError> {
    let batch = RecordBatch::try_new(schema, cols).map_err(|e| io_err(path, e))?;
    w.write(&batch).map_err(|e| io_err(path, e))?;
    w.flush().map_err(|e| io_err(path, e))
}

/// Writes `dir/run.json` through a temporary file, so readers never see half a summary.
pub fn write_summary(dir: &Path, summary: &impl serde::Serialize) -> Result<(), StoreError> {
    let path = dir.join(crate::SUMMARY_FILE);
    let tmp = dir.join(".run.json.tmp");
    let text = serde_json::to_string_pretty(summary).map_err(|e| io_err(&path, e))?;
    std::fs::write(&tmp, text + "\n").map_err(|e| io_err(&tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| io_err(&path, e))
}

//! Writes a run while it happens, crash-safe. A frame's candidates are held until the frame's
//! result arrives; then both join the buffers of their tables, and the buffers are written as
//! a pair of parts (`candidates-K`, then `results-K`, see [`crate::parts`]) whenever a group is
//! full or `flush_every` has passed. So every frame in a results part has all its candidates in
//! the candidates part of the same number, a crash loses only frames that were in flight or
//! finished since the last flush, and [`RunWriter::resume`] knows exactly which frames are done:
//! those in the results parts (a candidates part whose results part never landed is removed).

use crate::parts::{list_parts, stale_temporaries, sync_dir, write_part};
use crate::schema;
use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, StringArray, UInt32Array, UInt64Array};
use grasp_core::Grasp;
use grasp_core::outcome::FrameOutcome;
use parquet::basic::{Compression, ZstdLevel};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: {message}")]
    Io { path: PathBuf, message: String },
}

pub(crate) fn io_err(path: &Path, e: impl std::fmt::Display) -> StoreError {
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
    iou: Vec<Option<f64>>,
    best_angle: Vec<Option<f64>>,
    error: Vec<Option<String>>,
}

/// When buffered rows are written as parts.
#[derive(Debug, Clone, Copy)]
pub struct Flush {
    /// Candidate rows per row group; a full group is written at once.
    pub candidate_group: usize,
    /// Result rows per row group; a full group is written at once.
    pub result_group: usize,
    /// Finished frames wait at most this long before they are written.
    pub every: Duration,
}

pub struct RunWriter {
    dir: PathBuf,
    meta: RunMeta,
    log_candidates: bool,
    flush: Flush,
    /// Candidates of frames still being searched, by frame.
    searching: HashMap<u64, CandidateRows>,
    cand: CandidateRows,
    res: ResultRows,
    next_part: u32,
    last_flush: Instant,
    candidate_rows: u64,
    candidate_bytes: u64,
    /// Frames whose results are on disk (from earlier attempts and this one).
    done: BTreeSet<u64>,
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

impl RunWriter {
    /// Creates `dir` (and parents) for a new run; parts of an earlier run there are removed.
    /// `log_candidates = false` skips the candidates table (results only).
    pub fn create(dir: &Path, meta: RunMeta, flush: Flush, log_candidates: bool) -> Result<Self, StoreError> {
        std::fs::create_dir_all(dir).map_err(|e| io_err(dir, e))?;
        let mut old: Vec<PathBuf> = stale_temporaries(dir)?;
        for table in [crate::CANDIDATES, crate::RESULTS] {
            old.extend(list_parts(dir, table)?.into_iter().map(|(_, p)| p));
        }
        old.push(dir.join(crate::SUMMARY_FILE));
        remove_all(dir, &old)?;
        Ok(Self::new(dir, meta, flush, log_candidates, 0, BTreeSet::new()))
    }

    /// Opens the run in `dir` to continue it: new parts are numbered after the existing ones,
    /// and a candidates part without its results part (the process died between the two) is
    /// removed, so that the frames of [`RunWriter::done`] are exactly those on disk.
    pub fn resume(dir: &Path, meta: RunMeta, flush: Flush, log_candidates: bool) -> Result<Self, StoreError> {
        let results = list_parts(dir, crate::RESULTS)?;
        let have: BTreeSet<u32> = results.iter().map(|(n, _)| *n).collect();
        let mut orphans = stale_temporaries(dir)?;
        orphans.extend(list_parts(dir, crate::CANDIDATES)?.into_iter().filter(|(n, _)| !have.contains(n)).map(|(_, p)| p));
        orphans.push(dir.join(crate::SUMMARY_FILE));
        remove_all(dir, &orphans)?;
        let done = crate::reader::frames_in_results(dir)?;
        let next = results.last().map_or(0, |(n, _)| n + 1);
        Ok(Self::new(dir, meta, flush, log_candidates, next, done))
    }

    fn new(dir: &Path, meta: RunMeta, flush: Flush, log_candidates: bool, next_part: u32, done: BTreeSet<u64>) -> Self {
        RunWriter {
            dir: dir.to_path_buf(),
            meta,
            log_candidates,
            flush,
            searching: HashMap::new(),
            cand: CandidateRows::default(),
            res: ResultRows::default(),
            next_part,
            last_flush: Instant::now(),
            candidate_rows: 0,
            candidate_bytes: 0,
            done,
        }
    }

    /// Frames whose results are on disk.
    pub fn done(&self) -> &BTreeSet<u64> {
        &self.done
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    pub fn candidate_rows(&self) -> u64 {
        self.candidate_rows
    }

    /// Holds one scored batch until its frame's result arrives.
    pub fn add_candidates(&mut self, b: &CandidateBatch<'_>) {
        if !self.log_candidates {
            return;
        }
        let c = self.searching.entry(b.frame).or_default();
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
    }

    /// Records a frame's result; its held candidates join the candidates buffer. Writes both
    /// tables' parts when a group is full or the flush interval has passed.
    pub fn add_result(&mut self, o: &FrameOutcome) -> Result<(), StoreError> {
        if let Some(c) = self.searching.remove(&o.seq) {
            self.candidate_rows += c.frame.len() as u64;
            self.cand.append(c);
        }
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
            r.iou.push(v.zip(row).and_then(|(v, (i, _))| v.ious.get(i).copied()));
            r.best_angle.push(v.and_then(|v| v.best_angle_err_deg));
            r.error.push(o.error.clone());
        }
        self.done.insert(o.seq);
        let f = &self.flush;
        if self.res.frame.len() >= f.result_group || self.cand.frame.len() >= f.candidate_group || self.last_flush.elapsed() >= f.every {
            self.write_parts()?;
        }
        Ok(())
    }

    /// Writes the buffered rows as the next pair of parts: candidates first, so a results part
    /// on disk always has its candidates part.
    fn write_parts(&mut self) -> Result<(), StoreError> {
        self.last_flush = Instant::now();
        if self.res.frame.is_empty() {
            return Ok(());
        }
        let n = self.next_part;
        self.write_candidates(n)?;
        self.write_results(n)?;
        self.next_part += 1;
        Ok(())
    }

    fn write_candidates(&mut self, part: u32) -> Result<(), StoreError> {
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
        let props = properties(&self.meta, self.flush.candidate_group);
        self.candidate_bytes += write_part(&self.dir, crate::CANDIDATES, part, schema::candidates(), cols, props)?;
        Ok(())
    }

    fn write_results(&mut self, part: u32) -> Result<(), StoreError> {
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
            Arc::new(Float64Array::from(r.iou)),
            Arc::new(Float64Array::from(r.best_angle)),
            Arc::new(StringArray::from(r.error)),
            Arc::new(Float64Array::from(vec![m.w; n])),
            Arc::new(Float64Array::from(vec![m.c1; n])),
            Arc::new(Float64Array::from(vec![m.c2; n])),
            Arc::new(UInt32Array::from(vec![m.swarm_size; n])),
        ];
        write_part(&self.dir, crate::RESULTS, part, schema::results(), cols, properties(m, self.flush.result_group))?;
        Ok(())
    }

    /// Writes what is buffered. Returns the bytes of this attempt's candidates parts. The
    /// summary is written separately ([`write_summary`]) since it reports these bytes.
    /// Candidates of frames that never got a result are dropped with them.
    pub fn finish(mut self) -> Result<u64, StoreError> {
        self.write_parts()?;
        Ok(self.candidate_bytes)
    }
}

impl CandidateRows {
    /// Moves `other`'s rows after these.
    fn append(&mut self, other: CandidateRows) {
        let base = self.images.len() as u32;
        self.frame.extend(other.frame);
        self.image.extend(other.image.into_iter().map(|i| i + base));
        self.images.extend(other.images);
        self.camera.extend(other.camera);
        self.iteration.extend(other.iteration);
        self.phase.extend(other.phase);
        self.particle.extend(other.particle);
        for (a, b) in self.g.iter_mut().zip(other.g) {
            a.extend(b);
        }
        self.score.extend(other.score);
        self.best.extend(other.best);
    }
}

fn remove_all(dir: &Path, paths: &[PathBuf]) -> Result<(), StoreError> {
    for p in paths {
        match std::fs::remove_file(p) {
            Ok(()) => {}
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => return Err(io_err(p, e)),
        }
    }
    sync_dir(dir)
}

/// Writes `dir/run.json` through a temporary file, so readers never see half a summary.
pub fn write_summary(dir: &Path, summary: &impl serde::Serialize) -> Result<(), StoreError> {
    write_json(dir, crate::SUMMARY_FILE, summary)
}

/// Writes `dir/name` as pretty JSON through a fsynced temporary file and a rename.
pub fn write_json(dir: &Path, name: &str, value: &impl serde::Serialize) -> Result<(), StoreError> {
    let path = dir.join(name);
    let tmp = dir.join(format!(".{name}.tmp"));
    let summary = value;
    let text = serde_json::to_string_pretty(summary).map_err(|e| io_err(&path, e))?;
    let mut f = std::fs::File::create(&tmp).map_err(|e| io_err(&tmp, e))?;
    std::io::Write::write_all(&mut f, (text + "\n").as_bytes()).and_then(|()| f.sync_all()).map_err(|e| io_err(&tmp, e))?;
    std::fs::rename(&tmp, &path).map_err(|e| io_err(&path, e))?;
    sync_dir(dir)
}

//! Writes a run while it happens, crash-safe. A frame's candidates are held until the frame's
//! result arrives; then both join the buffers of their tables, and the buffers are written as
//! a pair of parts (`candidates-K`, then `results-K`, see [`crate::parts`]) whenever a group is
//! full or `flush_every` has passed. So every frame in a results part has all its candidates in
//! the candidates part of the same number, a crash loses only frames that were in flight or
//! finished since the last flush, and [`RunWriter::resume`] knows exactly which frames are done:
//! those in the results parts whose candidates are all in the part of the same number
//! ([`crate::check`] verifies this, and repairs a run where it does not hold).
//!
//! A part write that fails (a full disk, an I/O error) keeps every buffered row: the writer
//! retries the same part number with the same rows and any that arrived since, so a results
//! part on disk never lacks a frame's candidates and no later part claims rows an earlier,
//! failed one may have left behind.

use crate::faults::{Faults, NoFaults};
use crate::parts::{list_parts, stale_temporaries, sync_dir, write_part};
use crate::schema;
use arrow_array::{ArrayRef, BooleanArray, Float32Array, Float64Array, RecordBatch, StringArray, UInt32Array, UInt64Array};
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
    /// The number the next pair of parts gets; a failed write retries the same number.
    next_part: u32,
    last_flush: Instant,
    /// Candidate rows and bytes of this attempt's parts on disk.
    candidate_rows: u64,
    candidate_bytes: u64,
    /// Frames whose rows are on disk (from earlier attempts and this one).
    on_disk: BTreeSet<u64>,
    /// Finished frames whose rows are buffered, not yet on disk.
    held: BTreeSet<u64>,
    /// The last part write failed: writes wait for an explicit [`RunWriter::flush`].
    failing: bool,
    /// Frames with rows on disk that [`RunWriter::resume`] found incomplete and removed.
    repaired: BTreeSet<u64>,
    faults: Box<dyn Faults>,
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
    /// and whatever the run's check ([`crate::check::check_run`]) finds incomplete is removed
    /// (a candidates part without its results part, results without all their candidates,
    /// candidates of frames without results, a frame's second copy), so that the frames of
    /// [`RunWriter::on_disk`] are exactly those whose rows are all on disk.
    pub fn resume(dir: &Path, meta: RunMeta, flush: Flush, log_candidates: bool) -> Result<Self, StoreError> {
        remove_all(dir, &stale_temporaries(dir)?)?;
        let check = crate::check::check_run(dir, log_candidates)?;
        crate::check::repair_run(dir, &check)?;
        remove_all(dir, &[dir.join(crate::SUMMARY_FILE)])?;
        let next = list_parts(dir, crate::RESULTS)?.last().map_or(0, |(n, _)| n + 1);
        let mut w = Self::new(dir, meta, flush, log_candidates, next, check.complete);
        w.repaired = check.incomplete;
        Ok(w)
    }

    fn new(dir: &Path, meta: RunMeta, flush: Flush, log_candidates: bool, next_part: u32, on_disk: BTreeSet<u64>) -> Self {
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
            on_disk,
            held: BTreeSet::new(),
            failing: false,
            repaired: BTreeSet::new(),
            faults: Box::new(NoFaults),
        }
    }

    /// Makes the file operations of later part writes ask `faults` first (tests).
    pub fn inject_faults(&mut self, faults: Box<dyn Faults>) {
        self.faults = faults;
    }

    /// Frames whose rows are all on disk (earlier attempts' and this one's).
    pub fn on_disk(&self) -> &BTreeSet<u64> {
        &self.on_disk
    }

    /// Whether frame `seq` has finished, in this attempt or an earlier one: its rows are on
    /// disk or buffered for the next part.
    pub fn is_finished(&self, seq: u64) -> bool {
        self.on_disk.contains(&seq) || self.held.contains(&seq)
    }

    /// Finished frames whose rows are not on disk yet.
    pub fn unwritten(&self) -> &BTreeSet<u64> {
        &self.held
    }

    /// Whether the last part write failed (and its rows wait for [`RunWriter::flush`]).
    pub fn is_failing(&self) -> bool {
        self.failing
    }

    /// Frames a resume found with incomplete rows on disk and removed, to be searched again.
    pub fn repaired(&self) -> &BTreeSet<u64> {
        &self.repaired
    }

    pub fn dir(&self) -> &Path {
        &self.dir
    }

    /// Candidate rows this attempt has on disk.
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
    /// tables' parts when a group is full or the flush interval has passed, unless the last
    /// write failed: then only [`RunWriter::flush`] writes. An error leaves every row buffered.
    pub fn add_result(&mut self, o: &FrameOutcome) -> Result<(), StoreError> {
        if let Some(c) = self.searching.remove(&o.seq) {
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
        self.held.insert(o.seq);
        let f = &self.flush;
        let due = self.res.frame.len() >= f.result_group || self.cand.frame.len() >= f.candidate_group || self.last_flush.elapsed() >= f.every;
        if due && !self.failing {
            self.flush()?;
        }
        Ok(())
    }

    /// Writes the buffered rows as the next pair of parts: candidates first, so a results part
    /// on disk always has its candidates part. On success the rows leave the buffers and their
    /// frames count as on disk; on failure they stay, and the next call writes the same part
    /// number again with them (and any rows added since), replacing whatever the failed
    /// attempt left under that number.
    pub fn flush(&mut self) -> Result<(), StoreError> {
        self.last_flush = Instant::now();
        if self.res.frame.is_empty() {
            self.failing = false;
            return Ok(());
        }
        let n = self.next_part;
        match self.write_pair(n) {
            Ok(bytes) => {
                self.candidate_bytes += bytes;
                self.candidate_rows += self.cand.frame.len() as u64;
                self.cand = CandidateRows::default();
                self.res = ResultRows::default();
                self.on_disk.append(&mut self.held);
                self.next_part += 1;
                self.failing = false;
                Ok(())
            }
            Err(e) => {
                self.failing = true;
                Err(e)
            }
        }
    }

    /// Part `n` of both tables; the candidates part's bytes.
    fn write_pair(&mut self, n: u32) -> Result<u64, StoreError> {
        let mut bytes = 0;
        if !self.cand.frame.is_empty() {
            let batch = self.candidates_batch(n)?;
            let props = properties(&self.meta, self.flush.candidate_group);
            bytes = write_part(&self.dir, crate::CANDIDATES, n, &batch, props, self.faults.as_mut())?;
        }
        let batch = self.results_batch(n)?;
        let props = properties(&self.meta, self.flush.result_group);
        write_part(&self.dir, crate::RESULTS, n, &batch, props, self.faults.as_mut())?;
        Ok(bytes)
    }

    /// The buffered candidates as one batch (copied: the rows stay buffered until the pair
    /// is on disk).
    fn candidates_batch(&self, part: u32) -> Result<RecordBatch, StoreError> {
        let c = &self.cand;
        let n = c.frame.len();
        let f32s = |v: &Vec<f32>| Arc::new(Float32Array::from(v.clone())) as ArrayRef;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(vec![self.meta.run; n])),
            Arc::new(UInt64Array::from(c.frame.clone())),
            Arc::new(StringArray::from_iter_values(c.image.iter().map(|&i| c.images[i as usize].as_str()))),
            Arc::new(UInt32Array::from(c.camera.clone())),
            Arc::new(UInt32Array::from(c.iteration.clone())),
            Arc::new(StringArray::from(c.phase.clone())),
            Arc::new(UInt32Array::from(c.particle.clone())),
            f32s(&c.g[0]),
            f32s(&c.g[1]),
            f32s(&c.g[2]),
            f32s(&c.g[3]),
            f32s(&c.g[4]),
            f32s(&c.score),
            Arc::new(BooleanArray::from(c.best.clone())),
        ];
        let path = self.dir.join(crate::parts::part_name(crate::CANDIDATES, part));
        RecordBatch::try_new(schema::candidates(), cols).map_err(|e| io_err(&path, e))
    }

    /// The buffered results as one batch (copied, like the candidates).
    fn results_batch(&self, part: u32) -> Result<RecordBatch, StoreError> {
        let r = &self.res;
        let n = r.frame.len();
        let m = &self.meta;
        let f64s = |v: &Vec<Option<f64>>| Arc::new(Float64Array::from(v.clone())) as ArrayRef;
        let flags = |v: &Vec<Option<bool>>| Arc::new(BooleanArray::from(v.clone())) as ArrayRef;
        let cols: Vec<ArrayRef> = vec![
            Arc::new(UInt64Array::from(vec![m.run; n])),
            Arc::new(UInt64Array::from(r.frame.clone())),
            Arc::new(StringArray::from(r.image.clone())),
            Arc::new(StringArray::from(r.path.clone())),
            Arc::new(UInt32Array::from(r.camera.clone())),
            Arc::new(UInt32Array::from(r.rank.clone())),
            f64s(&r.g[0]),
            f64s(&r.g[1]),
            f64s(&r.g[2]),
            f64s(&r.g[3]),
            f64s(&r.g[4]),
            Arc::new(Float32Array::from(r.score.clone())),
            Arc::new(UInt32Array::from(r.iterations.clone())),
            Arc::new(UInt32Array::from(r.evaluations.clone())),
            Arc::new(BooleanArray::from(r.converged.clone())),
            Arc::new(Float64Array::from(r.latency_ms.clone())),
            Arc::new(Float64Array::from(r.compute_ms.clone())),
            flags(&r.verdict[0]),
            flags(&r.verdict[1]),
            flags(&r.verdict[2]),
            flags(&r.verdict[3]),
            f64s(&r.best_iou),
            f64s(&r.iou),
            f64s(&r.best_angle),
            Arc::new(StringArray::from(r.error.clone())),
            Arc::new(Float64Array::from(vec![m.w; n])),
            Arc::new(Float64Array::from(vec![m.c1; n])),
            Arc::new(Float64Array::from(vec![m.c2; n])),
            Arc::new(UInt32Array::from(vec![m.swarm_size; n])),
        ];
        let path = self.dir.join(crate::parts::part_name(crate::RESULTS, part));
        RecordBatch::try_new(schema::results(), cols).map_err(|e| io_err(&path, e))
    }

    /// Writes what is buffered. Returns the bytes of this attempt's candidates parts. The
    /// summary is written separately ([`write_summary`]) since it reports these bytes.
    /// Candidates of frames that never got a result are dropped with them.
    pub fn finish(mut self) -> Result<u64, StoreError> {
        self.flush()?;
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

/// Writes `dir/name` as pretty JSON through a fsynced temporary file and a rename. A failed
/// write removes its temporary file and leaves `dir/name` as it was.
pub fn write_json(dir: &Path, name: &str, value: &impl serde::Serialize) -> Result<(), StoreError> {
    let path = dir.join(name);
    let tmp = dir.join(format!(".{name}.tmp"));
    let text = serde_json::to_string_pretty(value).map_err(|e| io_err(&path, e))?;
    let written = std::fs::File::create(&tmp).and_then(|mut f| {
        std::io::Write::write_all(&mut f, (text + "\n").as_bytes())?;
        f.sync_all()
    });
    if let Err(e) = written {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(&tmp, e));
    }
    if let Err(e) = std::fs::rename(&tmp, &path) {
        let _ = std::fs::remove_file(&tmp);
        return Err(io_err(&path, e));
    }
    sync_dir(dir)
}

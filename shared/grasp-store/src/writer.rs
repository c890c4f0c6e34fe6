//! Writes a run while it happens, crash-safe. A frame's candidates are held until the frame's
//! result arrives; then both join the buffers of their tables, and the buffers are written as
//! a pair of parts (`candidates-K`, then `results-K`, see [`crate::parts`]) whenever a group is
//! full or `flush_every` has passed, by a thread of their own ([`crate::part_writer`]), so a
//! slow disk does not hold up the swarms. So every frame in a results part has all its candidates in
//! the candidates part of the same number, a crash loses only frames that were in flight or
//! finished since the last flush, and [`RunWriter::resume`] knows exactly which frames are done:
//! those in the results parts whose candidates are all in the part of the same number
//! ([`crate::check`] verifies this, and repairs a run where it does not hold).
//!
//! A part write that fails (a full disk, an I/O error) keeps every buffered row: the writer
//! writes the same part number again, with the failed pair's rows (or the first half of its
//! frames, when its results part cannot be on disk), before any rows that arrived since. So a
//! results part on disk never lacks a frame's candidates, and no later part claims rows an
//! earlier, failed one may have left behind.

pub use crate::error::StoreError;
pub(crate) use crate::error::io_err;
use crate::faults::{Faults, NoFaults};
pub use crate::inputs::{CandidateBatch, Flush, RunMeta};
use crate::part_writer::{Encoding, Pair, PartWriter, Written};
use crate::parts::{list_parts, stale_temporaries, sync_dir};
use crate::reserve::Reserve;
use crate::rows::{CandidateRows, ResultRows};
use grasp_core::outcome::FrameOutcome;
use std::collections::{BTreeSet, HashMap};
use std::path::{Path, PathBuf};
use std::time::Instant;

pub struct RunWriter {
    dir: PathBuf,
    meta: RunMeta,
    log_candidates: bool,
    flush: Flush,
    /// Candidates of frames still being searched, by frame.
    searching: HashMap<u64, CandidateRows>,
    /// Finished frames' rows waiting for the next pair of parts, and those frames.
    cand: CandidateRows,
    res: ResultRows,
    queued: BTreeSet<u64>,
    /// Frames of the pair being written.
    writing: BTreeSet<u64>,
    /// A pair whose write failed, to be written again under the same number before any other.
    retry: Option<Pair>,
    /// The number the next pair of parts gets; a failed write retries the same number.
    next_part: u32,
    last_flush: Instant,
    /// Candidate rows and bytes of this attempt's parts on disk.
    candidate_rows: u64,
    candidate_bytes: u64,
    /// Frames whose rows are on disk (from earlier attempts and this one).
    on_disk: BTreeSet<u64>,
    /// The last part write failed: only a forced [`RunWriter::tick`] or [`RunWriter::flush`]
    /// writes again.
    failing: bool,
    /// Frames with rows on disk that [`RunWriter::resume`] found incomplete and removed.
    repaired: BTreeSet<u64>,
    /// Handed to the part writer thread when it starts (at the first write).
    faults: Option<Box<dyn Faults>>,
    parts: Option<PartWriter>,
    /// Room kept for the run's summary ([`crate::reserve`]).
    reserve: Reserve,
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
            queued: BTreeSet::new(),
            writing: BTreeSet::new(),
            retry: None,
            next_part,
            last_flush: Instant::now(),
            candidate_rows: 0,
            candidate_bytes: 0,
            on_disk,
            failing: false,
            repaired: BTreeSet::new(),
            faults: None,
            parts: None,
            reserve: Reserve::take(dir),
        }
    }

    /// Makes the file operations of the part writes ask `faults` first (tests); before the
    /// first write only.
    pub fn inject_faults(&mut self, faults: Box<dyn Faults>) {
        assert!(self.parts.is_none(), "faults are injected before the first part write");
        self.faults = Some(faults);
    }

    /// Frames whose rows are all on disk (earlier attempts' and this one's).
    pub fn on_disk(&self) -> &BTreeSet<u64> {
        &self.on_disk
    }

    /// Whether frame `seq` has finished, in this attempt or an earlier one: its rows are on
    /// disk, being written or waiting for the next part.
    pub fn is_finished(&self, seq: u64) -> bool {
        self.on_disk.contains(&seq)
            || self.queued.contains(&seq)
            || self.writing.contains(&seq)
            || self.retry.as_ref().is_some_and(|p| p.frames.contains(&seq))
    }

    /// Finished frames whose rows are not on disk yet (waiting, or being written).
    pub fn unwritten(&self) -> usize {
        self.queued.len() + self.writing.len() + self.retry.as_ref().map_or(0, |p| p.frames.len())
    }

    /// Whether the last part write failed (and its rows wait for a retry).
    pub fn is_failing(&self) -> bool {
        self.failing
    }

    /// Whether a pair of parts is being written.
    pub fn is_writing(&self) -> bool {
        self.parts.as_ref().is_some_and(PartWriter::is_busy)
    }

    /// Whether every finished frame's rows are on disk.
    pub fn is_idle(&self) -> bool {
        !self.is_writing() && self.res.len() == 0 && self.retry.is_none()
    }

    fn has_rows(&self) -> bool {
        self.res.len() > 0 || self.retry.is_some()
    }

    /// Whether a full part waits while the one before it is still being written (a slow disk)
    /// or has failed: the caller should take no new frames meanwhile, which bounds the rows
    /// held in memory to about two parts plus the frames in flight.
    pub fn is_backlogged(&self) -> bool {
        (self.is_writing() || self.failing) && (self.res.len() >= self.flush.result_group || self.cand.len() >= self.flush.candidate_group)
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
        if self.log_candidates {
            self.searching.entry(b.frame).or_default().push(b);
        }
    }

    /// Records a frame's result; its held candidates join the candidates buffer. A pair of
    /// parts is started (in the background) when a group is full or the flush interval has
    /// passed, unless the last write failed. An error is that of a write that failed since
    /// the last call: its rows are buffered again, for the retry.
    pub fn add_result(&mut self, o: &FrameOutcome) -> Result<(), StoreError> {
        if let Some(c) = self.searching.remove(&o.seq) {
            self.cand.append(c);
        }
        self.res.push(o);
        self.queued.insert(o.seq);
        self.tick(false)
    }

    /// Collects the pair whose write ended, and starts the next when it is due (or, with
    /// `force`, whenever rows wait, a failed write's among them: the retry). Returns the error
    /// of a write that failed; its pair is kept, to be written again under the same part
    /// number before anything else, replacing whatever the failed attempt left there.
    pub fn tick(&mut self, force: bool) -> Result<(), StoreError> {
        if let Some(w) = self.parts.as_mut().and_then(|p| p.finished(false)) {
            self.apply(w)?;
        }
        let f = &self.flush;
        let due = self.res.len() >= f.result_group || self.cand.len() >= f.candidate_group || self.last_flush.elapsed() >= f.every;
        if !self.is_writing() && self.has_rows() && (force || (due && !self.failing)) {
            self.start()?;
        }
        Ok(())
    }

    /// Waits until every finished frame's rows are on disk, or a write fails.
    pub fn flush(&mut self) -> Result<(), StoreError> {
        self.wait()?;
        while self.has_rows() {
            self.start()?;
            self.wait()?;
        }
        self.failing = false;
        Ok(())
    }

    /// Waits for the pair being written, if one is.
    pub fn wait(&mut self) -> Result<(), StoreError> {
        match self.parts.as_mut().and_then(|p| p.finished(true)) {
            Some(w) => self.apply(w),
            None => Ok(()),
        }
    }

    /// Hands the next pair to the part writer: a failed one again, else the waiting rows.
    fn start(&mut self) -> Result<(), StoreError> {
        if self.parts.is_none() {
            let enc = Encoding { meta: self.meta.clone(), candidate_group: self.flush.candidate_group, result_group: self.flush.result_group };
            let faults = self.faults.take().unwrap_or_else(|| Box::new(NoFaults));
            self.parts = Some(PartWriter::spawn(self.dir.clone(), enc, faults)?);
        }
        self.last_flush = Instant::now();
        let pair = match self.retry.take() {
            Some(p) => p,
            None => {
                let frames = std::mem::take(&mut self.queued);
                Pair { n: self.next_part, cand: std::mem::take(&mut self.cand), res: std::mem::take(&mut self.res), frames, pinned: false }
            }
        };
        self.writing = pair.frames.clone();
        self.parts.as_mut().expect("started above").start(pair);
        Ok(())
    }

    /// A pair's write ended: its frames are on disk, or it is kept to be written again. A
    /// failed pair whose results part cannot have reached the disk is halved first: on a
    /// nearly full disk the retries then write what fits instead of failing whole, and its
    /// later frames go back in front of the rows that came since. One whose results part may
    /// be visible is retried as it is.
    fn apply(&mut self, w: Written) -> Result<(), StoreError> {
        self.writing.clear();
        match w {
            Written::Ok { mut frames, bytes, rows } => {
                self.on_disk.append(&mut frames);
                self.candidate_bytes += bytes;
                self.candidate_rows += rows;
                self.next_part += 1;
                self.failing = false;
                Ok(())
            }
            Written::Failed { mut pair, error, results_visible } => {
                pair.pinned |= results_visible;
                if !pair.pinned && pair.frames.len() > 1 {
                    let (mut cand, mut res, mut frames) = pair.split_half();
                    cand.append(std::mem::take(&mut self.cand));
                    res.append(std::mem::take(&mut self.res));
                    frames.append(&mut self.queued);
                    (self.cand, self.res, self.queued) = (cand, res, frames);
                }
                self.retry = Some(*pair);
                self.failing = true;
                Err(error)
            }
        }
    }

    /// Writes what is buffered, waiting for it. Returns the bytes of this attempt's candidates
    /// parts. The summary is written separately ([`write_summary`]) since it reports these
    /// bytes. Candidates of frames that never got a result are dropped with them.
    pub fn finish(mut self) -> Result<u64, StoreError> {
        self.flush()?;
        self.reserve.release();
        Ok(self.candidate_bytes)
    }

    /// Frees the room kept for the summary: call it before writing the summary of a run that
    /// ends without [`RunWriter::finish`] (its writes failed).
    pub fn release_reserve(&mut self) {
        self.reserve.release();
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

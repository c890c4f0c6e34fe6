//! The thread that writes a run's parts: encoding (zstd), writing and the fsyncs happen there,
//! so a slow disk holds up the rows waiting for it, not the swarms. One pair of parts is in
//! flight at a time, in part order; its rows travel with it and come back when the write
//! fails, so the writer can retry them (see [`crate::writer`]).

use crate::error::{StoreError, io_err};
use crate::faults::Faults;
use crate::inputs::RunMeta;
use crate::parts::{part_name, part_properties, write_part};
use crate::rows::{CandidateRows, ResultRows};
use parquet::file::metadata::KeyValue;
use parquet::file::properties::WriterProperties;
use std::collections::BTreeSet;
use std::path::PathBuf;
use std::sync::mpsc;

/// The rows of one pair of parts: part `n` of both tables, frames in the order they finished
/// (each frame's rows are contiguous in both tables).
pub(crate) struct Pair {
    pub n: u32,
    pub cand: CandidateRows,
    pub res: ResultRows,
    pub frames: BTreeSet<u64>,
    /// A failed write of this very pair may have left its results part visible: it must be
    /// written again as it is, never with fewer frames (their results would lack candidates).
    pub pinned: bool,
}

impl Pair {
    /// Splits off the frames after the first half (by finish order), to go to later parts:
    /// this pair keeps at least one frame.
    pub(crate) fn split_half(&mut self) -> (CandidateRows, ResultRows, BTreeSet<u64>) {
        let mut seen = BTreeSet::new();
        let keep = self.frames.len().div_ceil(2);
        let mut at = self.res.len();
        for (i, f) in self.res.frames().iter().enumerate() {
            if !seen.contains(f) && seen.len() == keep {
                at = i;
                break;
            }
            seen.insert(*f);
        }
        let cand_at = self.cand.frames().iter().position(|f| !seen.contains(f)).unwrap_or(self.cand.len());
        let rest_frames = self.frames.iter().copied().filter(|f| !seen.contains(f)).collect();
        self.frames = seen;
        (self.cand.split_off(cand_at), self.res.split_off(at), rest_frames)
    }
}

/// How a pair's write ended.
pub(crate) enum Written {
    /// Both parts are on disk: the candidates part's bytes and rows.
    Ok { frames: BTreeSet<u64>, bytes: u64, rows: u64 },
    /// Not both: the rows, to write again. `results_visible`: the results part is on disk
    /// under its name (the directory's fsync failed after its rename).
    Failed { pair: Box<Pair>, error: StoreError, results_visible: bool },
}

pub(crate) struct PartWriter {
    jobs: Option<mpsc::Sender<Pair>>,
    done: mpsc::Receiver<Written>,
    thread: Option<std::thread::JoinHandle<()>>,
    busy: bool,
}

/// How each table's part is encoded.
pub(crate) struct Encoding {
    pub meta: RunMeta,
    pub candidate_group: usize,
    pub result_group: usize,
}

impl PartWriter {
    pub(crate) fn spawn(dir: PathBuf, enc: Encoding, mut faults: Box<dyn Faults>) -> Result<Self, StoreError> {
        let (jobs, rx) = mpsc::channel::<Pair>();
        let (tx, done) = mpsc::channel();
        let name = format!("parts-{}", enc.meta.run);
        let thread = std::thread::Builder::new()
            .name(name)
            .spawn(move || {
                for pair in rx {
                    let written = match write_pair(&dir, &enc, &pair, faults.as_mut()) {
                        Ok(bytes) => Written::Ok { bytes, rows: pair.cand.len() as u64, frames: pair.frames },
                        Err(error) => {
                            let results_visible = dir.join(part_name(crate::RESULTS, pair.n)).exists();
                            Written::Failed { pair: Box::new(pair), error, results_visible }
                        }
                    };
                    if tx.send(written).is_err() {
                        return;
                    }
                }
            })
            .map_err(|e| io_err(std::path::Path::new("part writer thread"), e))?;
        Ok(PartWriter { jobs: Some(jobs), done, thread: Some(thread), busy: false })
    }

    /// Whether a pair is being written.
    pub(crate) fn is_busy(&self) -> bool {
        self.busy
    }

    /// Starts writing `pair`; only when not busy.
    pub(crate) fn start(&mut self, pair: Pair) {
        debug_assert!(!self.busy, "one pair in flight at a time");
        self.busy = true;
        if let Some(jobs) = &self.jobs {
            // The thread outlives every send: it ends only when `jobs` is dropped.
            jobs.send(pair).expect("the part writer thread runs while its writer does");
        }
    }

    /// The pair in flight, if its write has ended; with `wait`, waits for it.
    pub(crate) fn finished(&mut self, wait: bool) -> Option<Written> {
        if !self.busy {
            return None;
        }
        let w = if wait { self.done.recv().ok() } else { self.done.try_recv().ok() };
        if w.is_some() {
            self.busy = false;
        }
        w
    }
}

impl Drop for PartWriter {
    /// The write in flight completes: a dropped writer leaves whole parts, as a killed process
    /// leaves whole parts or none.
    fn drop(&mut self) {
        self.jobs = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// Part `n` of both tables, candidates first: a results part on disk always has its
/// candidates part. Returns the candidates part's bytes.
fn write_pair(dir: &std::path::Path, enc: &Encoding, pair: &Pair, faults: &mut dyn Faults) -> Result<u64, StoreError> {
    let mut bytes = 0;
    if pair.cand.len() > 0 {
        let path = dir.join(part_name(crate::CANDIDATES, pair.n));
        let batch = pair.cand.to_batch(&enc.meta).map_err(|e| io_err(&path, e))?;
        bytes = write_part(dir, crate::CANDIDATES, pair.n, &batch, properties(&enc.meta, enc.candidate_group), faults)?;
    }
    let path = dir.join(part_name(crate::RESULTS, pair.n));
    let batch = pair.res.to_batch(&enc.meta).map_err(|e| io_err(&path, e))?;
    write_part(dir, crate::RESULTS, pair.n, &batch, properties(&enc.meta, enc.result_group), faults)?;
    Ok(bytes)
}

fn properties(meta: &RunMeta, group: usize) -> WriterProperties {
    part_properties(meta.kv.iter().map(|(k, v)| KeyValue::new(k.clone(), v.clone())).collect(), group)
}

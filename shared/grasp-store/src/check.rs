//! Checks a run on disk against the store's invariant, and repairs a run that breaks it.
//!
//! The invariant: a frame whose results are on disk has all its candidates on disk, in the
//! candidates part of the same number, and no frame has rows in two parts. A frame's candidate
//! rows are its scored particles, so their count is the `evaluations` its results rows carry
//! (0 for a frame that failed before it was searched). The writer keeps the invariant whatever
//! process dies and whichever write fails; this check is what lets `--resume` trust a run
//! however it was left (another tool's writes, a bug, a disk that lied), never calling an
//! incomplete run complete.

use crate::error::{StoreError, io_err};
use crate::parts::{list_parts, part_properties, write_part};
use crate::reader::col;
use arrow_array::{BooleanArray, RecordBatch, UInt32Array, UInt64Array};
use parquet::arrow::ProjectionMask;
use parquet::arrow::arrow_reader::ParquetRecordBatchReaderBuilder;
use parquet::file::metadata::KeyValue;
use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

/// What [`check_run`] found.
#[derive(Debug, Default, Clone, PartialEq)]
pub struct RunCheck {
    /// Frames whose results and all their candidates are on disk, once.
    pub complete: BTreeSet<u64>,
    /// Frames with some rows on disk that are not complete: results without all their
    /// candidates, candidates without results. A repair removes their rows, and a resume
    /// searches them again.
    pub incomplete: BTreeSet<u64>,
    /// Frames with rows in more than one part: the first complete copy is kept.
    pub duplicated: BTreeSet<u64>,
    /// Per part number, the frames it keeps, and whether each table's part holds other rows.
    parts: BTreeMap<u32, PartPlan>,
}

#[derive(Debug, Default, Clone, PartialEq)]
struct PartPlan {
    keep: BTreeSet<u64>,
    results: Option<PathBuf>,
    candidates: Option<PathBuf>,
    results_extra: bool,
    candidates_extra: bool,
}

impl RunCheck {
    /// Whether the run on disk keeps the invariant as it is.
    pub fn is_consistent(&self) -> bool {
        self.parts.values().all(|p| !p.results_extra && !p.candidates_extra && (p.results.is_some() || p.candidates.is_none()))
    }
}

/// Reads every part of the run in `dir` (the results whole, the candidates' frame column) and
/// sorts its frames into complete and incomplete. `log_candidates`: whether the run writes the
/// candidates table at all (without it, a frame's results alone are complete).
pub fn check_run(dir: &Path, log_candidates: bool) -> Result<RunCheck, StoreError> {
    let mut parts: BTreeMap<u32, PartPlan> = BTreeMap::new();
    // Per results part: each frame's evaluations.
    let mut expected: BTreeMap<u32, BTreeMap<u64, u64>> = BTreeMap::new();
    for (n, path) in list_parts(dir, crate::RESULTS)? {
        let mut frames = BTreeMap::new();
        for b in read(&path, &["frame", "evaluations"])? {
            let frame = col::<UInt64Array>(&b, "frame", &path)?;
            let evals = col::<UInt32Array>(&b, "evaluations", &path)?;
            for i in 0..b.num_rows() {
                frames.insert(frame.value(i), u64::from(evals.value(i)));
            }
        }
        expected.insert(n, frames);
        parts.entry(n).or_default().results = Some(path);
    }
    let mut counted: BTreeMap<u32, BTreeMap<u64, u64>> = BTreeMap::new();
    for (n, path) in list_parts(dir, crate::CANDIDATES)? {
        let rows = counted.entry(n).or_default();
        for b in read(&path, &["frame"])? {
            for f in col::<UInt64Array>(&b, "frame", &path)?.values() {
                *rows.entry(*f).or_default() += 1;
            }
        }
        parts.entry(n).or_default().candidates = Some(path);
    }
    let mut check = RunCheck::default();
    let none = BTreeMap::new();
    for (&n, frames) in &expected {
        let cands = counted.get(&n).unwrap_or(&none);
        for (&frame, &evals) in frames {
            let have = cands.get(&frame).copied().unwrap_or(0);
            let whole = !log_candidates || have == evals;
            if !whole {
                continue;
            }
            if check.complete.insert(frame) {
                parts.get_mut(&n).expect("listed above").keep.insert(frame);
            } else {
                check.duplicated.insert(frame);
            }
        }
    }
    for (&n, plan) in parts.iter_mut() {
        let in_results = expected.get(&n).unwrap_or(&none);
        let in_candidates = counted.get(&n).unwrap_or(&none);
        plan.results_extra = in_results.keys().any(|f| !plan.keep.contains(f));
        plan.candidates_extra = in_candidates.keys().any(|f| !plan.keep.contains(f));
        let seen = in_results.keys().chain(in_candidates.keys());
        check.incomplete.extend(seen.filter(|f| !check.complete.contains(f)));
    }
    check.parts = parts;
    Ok(check)
}

/// Rewrites the parts of `dir` that [`check_run`] found holding rows of incomplete or
/// duplicated frames, keeping only the rows of the frames each part keeps. Each table's part
/// is rewritten crash-safe, the results part first: a crash between the two leaves a
/// candidates part with extra rows, which the next check finds and repairs. A part left with
/// nothing is removed.
pub fn repair_run(dir: &Path, check: &RunCheck) -> Result<(), StoreError> {
    for (&n, plan) in &check.parts {
        for (path, extra, table) in
            [(&plan.results, plan.results_extra, crate::RESULTS), (&plan.candidates, plan.candidates_extra, crate::CANDIDATES)]
        {
            let Some(path) = path else { continue };
            // A candidates part whose results part is missing keeps nothing.
            let orphan = table == crate::CANDIDATES && plan.results.is_none();
            if !extra && !orphan {
                continue;
            }
            rewrite_part(dir, table, n, path, &plan.keep)?;
        }
    }
    Ok(())
}

fn rewrite_part(dir: &Path, table: &str, n: u32, path: &Path, keep: &BTreeSet<u64>) -> Result<(), StoreError> {
    let f = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| io_err(path, e))?;
    let schema = builder.schema().clone();
    let kv: Vec<KeyValue> = builder.metadata().file_metadata().key_value_metadata().cloned().unwrap_or_default();
    // The arrow schema the writer stores in the footer is written anew.
    let kv: Vec<KeyValue> = kv.into_iter().filter(|k| k.key != "ARROW:schema").collect();
    let group = builder.metadata().row_groups().first().map_or(1024, |g| g.num_rows().max(1) as usize);
    let mut kept = Vec::new();
    for b in builder.build().map_err(|e| io_err(path, e))? {
        let b = b.map_err(|e| io_err(path, e))?;
        let frame = col::<UInt64Array>(&b, "frame", path)?;
        let mask: BooleanArray = frame.values().iter().map(|f| Some(keep.contains(f))).collect();
        kept.push(arrow_select::filter::filter_record_batch(&b, &mask).map_err(|e| io_err(path, e))?);
    }
    let batch = arrow_select::concat::concat_batches(&schema, &kept).map_err(|e| io_err(path, e))?;
    if batch.num_rows() == 0 {
        std::fs::remove_file(path).map_err(|e| io_err(path, e))?;
        return crate::parts::sync_dir(dir);
    }
    write_part(dir, table, n, &batch, part_properties(kv, group), &mut crate::faults::NoFaults).map(|_| ())
}

fn read(path: &Path, columns: &[&str]) -> Result<Vec<RecordBatch>, StoreError> {
    let f = std::fs::File::open(path).map_err(|e| io_err(path, e))?;
    let builder = ParquetRecordBatchReaderBuilder::try_new(f).map_err(|e| io_err(path, unreadable(e)))?;
    let mask = ProjectionMask::columns(builder.parquet_schema(), columns.iter().copied());
    let reader = builder.with_projection(mask).build().map_err(|e| io_err(path, unreadable(e)))?;
    reader.map(|b| b.map_err(|e| io_err(path, unreadable(e)))).collect()
}

/// A part that cannot be read is never removed behind the user's back: the error says what to
/// do.
fn unreadable(e: impl std::fmt::Display) -> String {
    format!("{e} (an unreadable part; move it out of the run directory and its frames are searched again on --resume)")
}

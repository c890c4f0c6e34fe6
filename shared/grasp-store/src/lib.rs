//! A run on disk: one directory holding the parts of two tables, `candidates-NNNNN.parquet`
//! (every scored particle) and `results-NNNNN.parquet` (each frame's top-k grasps and verdict),
//! and `run.json` (the summary, once the run ended). Parts are written crash-safe
//! ([`parts`]); read the tables with the globs `candidates*.parquet` and `results*.parquet`.
//! The run's configuration rides along as Parquet key-value metadata and, where it helps
//! queries across runs (w, c1, c2, swarm size), as columns. Plain Parquet: DuckDB, polars and
//! pyarrow read it without code of ours.

pub mod check;
mod error;
pub mod faults;
mod inputs;
mod part_writer;
pub mod parts;
pub mod reader;
pub mod reserve;
mod rows;
pub mod schema;
pub mod trials;
pub mod writer;

pub use check::{RunCheck, check_run, repair_run};
pub use reader::{
    ResultRow, ScoredBatch, count_rows, count_table, frames_in_results, read_batch_bests, read_kv_metadata, read_outcomes, read_results,
};
pub use trials::{TrialRow, read_trials, write_trials};
pub use writer::{CandidateBatch, Flush, RunMeta, RunWriter, StoreError, write_summary};

/// Table names: the prefixes of their part files.
pub const CANDIDATES: &str = "candidates";
pub const RESULTS: &str = "results";
/// The globs that read each table of a run directory (DuckDB, polars, pyarrow).
pub const CANDIDATES_GLOB: &str = "candidates*.parquet";
pub const RESULTS_GLOB: &str = "results*.parquet";
/// The job a run was started with (what `grasp run --resume` continues).
pub const JOB_FILE: &str = "job.json";
pub const SUMMARY_FILE: &str = "run.json";

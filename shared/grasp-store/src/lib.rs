//! A run on disk: one directory holding `candidates.parquet` (every scored particle),
//! `results.parquet` (each frame's top-k grasps and verdict) and `run.json` (the summary).
//! The run's configuration rides along as Parquet key-value metadata and, where it helps
//! queries across runs (w, c1, c2, swarm size), as columns. Plain Parquet: DuckDB, polars and
//! pyarrow read it without code of ours.

pub mod reader;
pub mod schema;
pub mod writer;

pub use reader::{ResultRow, count_rows, read_kv_metadata, read_results};
pub use writer::{CandidateBatch, RunMeta, RunWriter, StoreError, write_summary};

pub const CANDIDATES_FILE: &str = "candidates.parquet";
pub const RESULTS_FILE: &str = "results.parquet";
pub const SUMMARY_FILE: &str = "run.json";

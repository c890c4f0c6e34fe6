//! The in-process detector and its evaluation, as a library: what `grasp eval`, `grasp detect`
//! and `grasp train`'s validation run, and what any other front end (a service, a binding, a
//! test) can run without the CLI.
//!
//! - [`scorers`]: what scores a batch in this process (the CNN on every core, or the oracle);
//! - [`engine`]: images searched by worker threads, many swarms in flight each, their batches
//!   merged into one forward pass; one image at a time for `detect`;
//! - [`report`]: the eval report (`--json`) and its table;
//! - [`crossval`]: training on a dataset's folds and judging the detector on the folds each
//!   model never saw.

pub mod crossval;
pub mod engine;
pub mod progress;
pub mod report;
pub mod scorers;

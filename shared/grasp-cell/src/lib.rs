//! A cell as its users drive it, outside the CLI:
//!
//! - [`launcher::Cell`]: starts this host's part of a cell, supervises and stops it (`grasp up`);
//! - [`session::Session`]: uses a running cell or starts one, submits jobs, follows each to its
//!   end;
//! - [`job_setup::JobSetup`]: what a command's jobs share (cell, dataset, model, detector), and
//!   the eval report of a finished run (`grasp run`);
//! - [`status`]: a running cell's members and work, read over its transport (`grasp status`);
//! - [`resume`]: the job that continues a run whose cell died (`grasp run --resume`);
//! - [`sweep_plan`] and [`sweep`]: a search over PSO's settings as waves of jobs (`grasp sweep`).
//!
//! The CLI's commands parse flags into these and print what they return.

pub mod job_setup;
pub mod launcher;
pub mod resume;
pub mod session;
pub mod status;
pub mod sweep;
pub mod sweep_plan;

pub use job_setup::{JobOptions, JobSetup};
pub use launcher::{CameraArgs, Cell, Role, cell_config};
pub use session::{RunProgress, Session, new_run_name};

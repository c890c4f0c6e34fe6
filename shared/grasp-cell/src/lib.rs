//! A cell as its users drive it, outside the CLI: the launcher ([`launcher::Cell`]: starts this
//! host's part of a cell, supervises and stops it) and the client [`session::Session`] (uses a
//! running cell or starts one, submits jobs, follows each to its end). `grasp up`, `grasp run`
//! and `grasp sweep` are thin layers over these.

pub mod launcher;
pub mod session;

pub use launcher::{CameraArgs, Cell, Role, cell_config};
pub use session::{RunProgress, Session, new_run_name};

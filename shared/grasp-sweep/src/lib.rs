//! Searches over the detector's settings, without I/O: what may vary (`space`), how the next
//! trials are chosen (`sampler`: grid, random, TPE) and how trials are ranked (`objective`,
//! with the ms-versus-accuracy Pareto front). The CLI runs the trials and stores them.

pub mod objective;
pub mod sampler;
pub mod space;

pub use objective::{Objective, pareto_front};
pub use sampler::{Search, Trial, propose};
pub use space::{Domain, Param, Space};

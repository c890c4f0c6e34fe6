//! Pure core of the two-stage grasp detector (Chu, Hu, Chen): grasp geometry, the Cornell
//! rectangle metric, image preprocessing on in-memory images, patch cutting for the scorer,
//! and the particle-swarm estimator behind the [`pso::BatchScorer`] trait.
//!
//! Nothing here does I/O: files, transports and models live in other crates, so the same code
//! runs in-process, in the distributed services and in tests.

pub mod config;
pub mod depth;
pub mod detect;
pub mod geometry;
pub mod image;
pub mod metric;
pub mod oracle;
pub mod outcome;
pub mod patch;
pub mod preprocess;
pub mod pso;
pub mod refine;
pub mod rerank;
pub mod rng;
pub mod search;

pub use depth::{DepthMap, InputChannels};
pub use geometry::{Grasp, Point, Rectangle, wrap_angle};
pub use image::{GrayImage, RgbImage};

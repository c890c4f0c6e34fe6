//! Cornell Grasp Dataset files: rectangle-file parsing, the folder layout, the object map,
//! image-, object- and category-wise folds, and a synthetic generator that writes the same layout so
//! tests need no external data.

pub mod container;
pub mod dataset;
pub mod depth;
pub mod error;
pub mod folds;
pub mod frame_source;
pub mod image_io;
pub mod objects;
pub mod rect_file;
pub mod synthetic;

pub use dataset::{BackgroundCache, Dataset, LoadedSample, Sample};
pub use error::DataError;

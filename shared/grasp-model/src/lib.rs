//! GraspingNet in tch: the second stage of the detector. Architectures ([`arch`]), the scored
//! network with its metadata ([`net`]), single-file checkpoints ([`checkpoint`]), the CNN
//! batch scorer the PSO engine asks ([`scorer`]), training ([`train`]) and the refinement
//! head's training ([`refine_train`]).

pub mod arch;
pub mod calibrate;
pub mod checkpoint;
mod conv_relu;
pub mod copy_paste;
pub mod cpu;
pub mod data;
mod fused;
pub mod net;
mod quantized;
pub mod refine_train;
pub mod scorer;
pub mod train;

pub use arch::{Architecture, ModelSpec};
pub use checkpoint::CheckpointError;
pub use net::{GraspNet, ModelMeta, Precision, PrecisionChoice};
pub use scorer::{CnnScorer, Cutting, MergedCnnScorer, ScoreBuffers};
pub use tch;

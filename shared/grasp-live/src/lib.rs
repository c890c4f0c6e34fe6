//! A live cell: any zenoh client publishes camera frames and reads grasps, in standard
//! encodings, with no envelope or protocol of ours. The keys ([`keys`]) are the contract:
//!
//! - `grasp/<cell>/camera/<id>/image`: a put of one colour frame, `image/png` or `image/jpeg`
//!   (the file's bytes), its attachment optionally the frame's name (UTF-8);
//! - `grasp/<cell>/camera/<id>/depth`: its next frame's depth (`image/tiff`, float32 metres),
//!   put just before the colour frame with the same attachment, for models that read depth;
//! - `grasp/<cell>/camera/<id>/grasps`: the cell's put for each frame served, JSON
//!   ([`message::GraspsMessage`]);
//! - `grasp/<cell>/detect`: a queryable; the query's payload is one image as above, the reply
//!   the same JSON.
//!
//! Per camera the newest frame wins ([`slots`]): a frame that waits while the detector is busy
//! is replaced by a newer one and counted, and cameras are served in turn, so no queue grows
//! with a camera's rate and a fast camera cannot starve a slow one. The detector runs in this
//! process on every core ([`grasp_eval`]), the single-image mode of `grasp detect`, whose grasps
//! it gives bit for bit.

pub mod keys;
pub mod message;
pub mod service;
pub mod slots;

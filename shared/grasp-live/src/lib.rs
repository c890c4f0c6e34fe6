//! A live cell: any zenoh client publishes camera frames and reads grasps, in standard
//! encodings, with no envelope or protocol of ours. The keys ([`keys`]) are the contract:
//!
//! - `grasp/<cell>/camera/<id>/image`: a put of one colour frame; its encoding says what it is
//!   ([`decode`]): `image/png`, `image/jpeg`, or a ROS 2 `sensor_msgs/msg/Image` or
//!   `CompressedImage` as CDR (`application/cdr;sensor_msgs/msg/Image`, read by `grasp-ros`); its attachment
//!   optionally the frame's name (UTF-8);
//! - `grasp/<cell>/camera/<id>/depth`: a frame's depth, for models that read depth (`image/tiff`
//!   float32 metres, or a CDR `Image` in `32FC1` metres or `16UC1` millimetres), paired with
//!   its colour frame by name or by header stamp ([`inbox`]);
//! - `grasp/<cell>/camera/<id>/grasps`: the cell's put for each frame served, JSON
//!   ([`message::GraspsMessage`]);
//! - `grasp/<cell>/detect`: a queryable; the query's payload is one colour frame as above, its
//!   attachment the frame's depth, the reply the same JSON.
//!
//! A camera may instead publish on ROS 2 topics, as rmw_zenoh keys them ([`cameras`]). With a
//! users file, cameras publish only their own frames and controllers only read ([`access`]).
//!
//! Per camera the newest frame wins ([`slots`]): a frame that waits while the detector is busy
//! is replaced by a newer one and counted, and cameras are served in turn, so no queue grows
//! with a camera's rate and a fast camera cannot starve a slow one. The detector runs in this
//! process on every core ([`grasp_eval`]), the single-image mode of `grasp detect`, whose grasps
//! it gives bit for bit.

pub mod access;
pub mod cameras;
pub mod decode;
pub mod detector;
pub mod inbox;
pub mod keys;
pub mod mcap;
pub mod message;
pub mod recorder;
pub mod service;
pub mod session_mcap;
pub mod slots;
pub mod through_cell;

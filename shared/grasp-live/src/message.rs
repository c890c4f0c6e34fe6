//! The JSON the cell answers with, on a camera's `grasps` key and to a detect query.

use grasp_core::detect::Detected;
use grasp_ros::cdr::Stamp;
use serde::Serialize;

/// The cell's answer for one frame, on `grasp/<cell>/camera/<id>/grasps` and as the reply of
/// `grasp/<cell>/detect`.
#[derive(Debug, Clone, Serialize)]
pub struct GraspsMessage {
    /// The camera (the key's chunk); empty for a detect query.
    pub camera: String,
    /// The frame's id: its name (the attachment) as `grasp detect` names a file
    /// (`pcd0100r.png` is `pcd0100`), else `<camera>@<sec>.<nanosec>` for a stamped ROS 2 frame,
    /// else `<camera>-<seq>`. The swarm's seed comes from it, as `grasp detect` seeds from a
    /// file's name.
    pub image: String,
    /// Frames of this camera received so far, this one included.
    pub seq: u64,
    /// A ROS 2 frame's header stamp, `sec.nanosec`.
    pub stamp: Option<String>,
    /// Best first, in the frame's own pixels: x, y (centre), theta (radians), h (jaw opening),
    /// w (jaw size), score.
    pub grasps: Vec<Detected>,
    /// The search's iterations and scored particles.
    pub iterations: usize,
    pub evaluations: usize,
    /// From the frame's arrival here to its grasps going out, and the part of it spent
    /// searching.
    pub latency_ms: f64,
    pub compute_ms: f64,
    /// Frames of this camera replaced by newer ones before they were served, so far.
    pub dropped: u64,
    /// Why the frame could not be used; then `grasps` is empty.
    pub error: Option<String>,
}

impl GraspsMessage {
    /// The answer for a frame that could not be used: `error` says why.
    pub fn failed(camera: &str, image: String, seq: u64, stamp: Option<Stamp>, dropped: u64, error: String) -> Self {
        GraspsMessage {
            camera: camera.to_string(),
            image,
            seq,
            stamp: stamp.map(|s| s.to_string()),
            grasps: Vec::new(),
            iterations: 0,
            evaluations: 0,
            latency_ms: 0.0,
            compute_ms: 0.0,
            dropped,
            error: Some(error),
        }
    }
}

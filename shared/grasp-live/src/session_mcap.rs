//! A live session as MCAP: each served frame's image as it arrived, in its ROS 2 encoding
//! (`sensor_msgs/msg/Image`, or `CompressedImage` for PNG and JPEG frames), and its grasps as
//! JSON, on `/camera/<id>/image` and `/camera/<id>/grasps` (`/detect/...` for queries). Foxglove
//! and `ros2 bag` replay it; the `mcap` Python readers read it.

use crate::decode::Format;
use crate::inbox::Arrived;
use crate::mcap::{McapWriter, Schema};
use crate::message::GraspsMessage;
use grasp_ros::cdr::{self, Stamp};
use std::borrow::Cow;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, SystemTime, UNIX_EPOCH};

const DEPENDENCIES: &str = "================================================================================
MSG: std_msgs/Header
builtin_interfaces/Time stamp
string frame_id
================================================================================
MSG: builtin_interfaces/Time
int32 sec
uint32 nanosec
";

fn ros2(name: &'static str, fields: &'static str) -> Schema {
    // The .msg text with its dependencies appended, as rosbag2 writes ros2msg schemas.
    Schema { name, encoding: "ros2msg", data: format!("{fields}{DEPENDENCIES}") }
}

pub struct McapRecorder {
    writer: McapWriter<BufWriter<File>>,
    path: PathBuf,
    image: Schema,
    compressed: Schema,
    grasps: Schema,
}

fn nanos(t: SystemTime) -> u64 {
    t.duration_since(UNIX_EPOCH).unwrap_or(Duration::ZERO).as_nanos() as u64
}

impl McapRecorder {
    pub fn create(path: &Path) -> Result<Self, String> {
        let file = File::create(path).map_err(|e| format!("cannot create {}: {e}", path.display()))?;
        let writer = McapWriter::new(BufWriter::new(file), "ros2").map_err(|e| format!("{}: {e}", path.display()))?;
        Ok(McapRecorder {
            writer,
            path: path.to_path_buf(),
            image: ros2(
                "sensor_msgs/msg/Image",
                "std_msgs/Header header\nuint32 height\nuint32 width\nstring encoding\nuint8 is_bigendian\nuint32 step\nuint8[] data\n",
            ),
            compressed: ros2("sensor_msgs/msg/CompressedImage", "std_msgs/Header header\nstring format\nuint8[] data\n"),
            grasps: Schema {
                name: "grasp_pipeline.Grasps",
                encoding: "jsonschema",
                data: r#"{"type":"object","description":"a live cell's answer for one frame (docs/live.md)"}"#.into(),
            },
        })
    }

    /// Records frame `a` (as it arrived) and its answer `m`.
    pub fn record(&mut self, a: &Arrived, m: &GraspsMessage) -> Result<(), String> {
        let now = SystemTime::now();
        let arrived = now - a.at.elapsed();
        let prefix = if m.camera.is_empty() { "/detect".to_string() } else { format!("/camera/{}", m.camera) };
        let at = nanos(arrived);
        let stamp = a.stamp.unwrap_or(Stamp { sec: (at / 1_000_000_000) as i32, nanosec: (at % 1_000_000_000) as u32 });
        let image = match a.format() {
            // A ROS 2 message is recorded as its own bytes, uncopied.
            Ok(Format::RosImage) => Some((&self.image, Cow::Borrowed(&a.payload[..]))),
            Ok(Format::RosCompressedImage) => Some((&self.compressed, Cow::Borrowed(&a.payload[..]))),
            Ok(Format::Png) => Some((&self.compressed, Cow::Owned(cdr::compressed_image_bytes(stamp, &m.camera, "png", &a.payload)))),
            Ok(Format::Jpeg) => Some((&self.compressed, Cow::Owned(cdr::compressed_image_bytes(stamp, &m.camera, "jpeg", &a.payload)))),
            // Not an image: only its error is recorded.
            _ => None,
        };
        let e = |e: std::io::Error| format!("recording to {}: {e}", self.path.display());
        if let Some((schema, bytes)) = image {
            let c = self.writer.channel(&format!("{prefix}/image"), schema, "cdr").map_err(e)?;
            self.writer.message(c, at, &bytes).map_err(e)?;
        }
        let c = self.writer.channel(&format!("{prefix}/grasps"), &self.grasps, "json").map_err(e)?;
        let json = serde_json::to_vec(m).expect("a message serialises");
        self.writer.message(c, nanos(now), &json).map_err(e)?;
        self.writer.flush().map_err(e)
    }

    pub fn finish(self) -> Result<(), String> {
        let path = self.path.clone();
        let file = self.writer.finish().map_err(|e| format!("{}: {e}", path.display()))?;
        file.into_inner().map_err(|e| format!("{}: {e}", path.display()))?.sync_all().map_err(|e| format!("{}: {e}", path.display()))
    }
}

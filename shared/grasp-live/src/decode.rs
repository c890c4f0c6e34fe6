//! What a camera's payload is, and its pixels: colour from PNG, JPEG or a ROS 2 image message,
//! depth from a float TIFF or a ROS 2 depth image. Every error says what was wrong with the
//! payload, for the camera's `grasps` key.

use grasp_core::{DepthMap, RgbImage};
use grasp_data::image_io::{ImageFormat, decode_rgb};
use grasp_ros::cdr::{self, Stamp};
use grasp_ros::pixels;

/// Payloads larger than this are refused unread (a camera that sends a 100 MB blob gets an
/// error, the cell goes on).
pub const MAX_PAYLOAD_BYTES: usize = 32 << 20;

/// The ROS 2 message types a camera may publish, as zenoh encoding schemas
/// (`application/cdr;sensor_msgs/msg/Image`) and as rmw_zenoh names them in a topic's key.
const ROS_IMAGE: (&str, &str) = ("sensor_msgs/msg/Image", "sensor_msgs::msg::dds_::Image_");
const ROS_COMPRESSED: (&str, &str) = ("sensor_msgs/msg/CompressedImage", "sensor_msgs::msg::dds_::CompressedImage_");

/// The encodings a colour frame may have, for error messages.
pub const COLOUR_ENCODINGS: &str =
    "image/png, image/jpeg, application/cdr;sensor_msgs/msg/Image (rgb8, bgr8, mono8), application/cdr;sensor_msgs/msg/CompressedImage";
pub const DEPTH_ENCODINGS: &str = "image/tiff (float32 metres), application/cdr;sensor_msgs/msg/Image (32FC1 metres, 16UC1 millimetres)";

/// What a payload holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Png,
    Jpeg,
    Tiff,
    RosImage,
    RosCompressedImage,
}

/// A colour frame and, for a ROS 2 message, the stamp it was taken at.
pub struct Colour {
    pub image: RgbImage,
    pub stamp: Option<Stamp>,
}

/// A depth frame in metres, and its stamp for a ROS 2 message.
pub struct Depth {
    pub depth: DepthMap,
    pub stamp: Option<Stamp>,
}

/// The media type and schema of a zenoh encoding as it prints: `image/png`,
/// `application/cdr;sensor_msgs/msg/Image`, or, for a type zenoh has no number for
/// (`image/tiff`), `zenoh/bytes;image/tiff`.
fn media_type(encoding: &str) -> (&str, &str) {
    let e = encoding.strip_prefix("zenoh/bytes;").unwrap_or(encoding);
    e.split_once(';').unwrap_or((e, ""))
}

/// The format of a payload: from the message type of its key when it came on a ROS 2 topic
/// (rmw_zenoh sets no encoding), else from its zenoh encoding.
pub fn format_of(encoding: &str, ros_type: Option<&str>) -> Result<Format, String> {
    if let Some(t) = ros_type {
        return match t {
            t if t == ROS_IMAGE.1 => Ok(Format::RosImage),
            t if t == ROS_COMPRESSED.1 => Ok(Format::RosCompressedImage),
            t => Err(format!("ROS 2 messages of type {t} are not images this cell reads ({} or {})", ROS_IMAGE.0, ROS_COMPRESSED.0)),
        };
    }
    match media_type(encoding) {
        ("image/png", _) => Ok(Format::Png),
        ("image/jpeg", _) => Ok(Format::Jpeg),
        ("image/tiff", _) => Ok(Format::Tiff),
        ("application/cdr", s) if s == ROS_IMAGE.0 || s == ROS_IMAGE.1 => Ok(Format::RosImage),
        ("application/cdr", s) if s == ROS_COMPRESSED.0 || s == ROS_COMPRESSED.1 => Ok(Format::RosCompressedImage),
        ("application/cdr", s) => {
            Err(format!("application/cdr needs the message type as its schema ({} or {}), not {s:?}", ROS_IMAGE.0, ROS_COMPRESSED.0))
        }
        (other, _) => Err(format!("encoding {other:?} is not one this cell reads (colour: {COLOUR_ENCODINGS}; depth: {DEPTH_ENCODINGS})")),
    }
}

fn check_size(payload: &[u8]) -> Result<(), String> {
    if payload.len() > MAX_PAYLOAD_BYTES {
        return Err(format!("a payload of {} bytes is over the {} MiB limit", payload.len(), MAX_PAYLOAD_BYTES >> 20));
    }
    Ok(())
}

/// Decodes a colour frame.
pub fn decode_colour(payload: &[u8], format: Format) -> Result<Colour, String> {
    check_size(payload)?;
    match format {
        Format::Png => Ok(Colour { image: decode_rgb(payload, ImageFormat::Png)?, stamp: None }),
        Format::Jpeg => Ok(Colour { image: decode_rgb(payload, ImageFormat::Jpeg)?, stamp: None }),
        Format::RosImage => {
            let m = cdr::image(payload).map_err(|e| format!("{}: {e}", ROS_IMAGE.0))?;
            Ok(Colour { image: pixels::colour(&m)?, stamp: Some(m.stamp) })
        }
        Format::RosCompressedImage => {
            let m = cdr::compressed_image(payload).map_err(|e| format!("{}: {e}", ROS_COMPRESSED.0))?;
            // ROS's image_transport writes e.g. "rgb8; jpeg compressed bgr8"; plain "png" too.
            let f = m.format.to_ascii_lowercase();
            let codec = if f.contains("png") {
                ImageFormat::Png
            } else if f.contains("jpeg") || f.contains("jpg") {
                ImageFormat::Jpeg
            } else {
                return Err(format!("{} of format {:?}: only png and jpeg are read", ROS_COMPRESSED.0, m.format));
            };
            Ok(Colour { image: decode_rgb(m.data, codec)?, stamp: Some(m.stamp) })
        }
        Format::Tiff => Err("image/tiff is depth: put it on the camera's depth key".into()),
    }
}

/// What depth bytes that came with no encoding are (a detect query's attachment): a TIFF or a
/// CDR message, by their first bytes; `None` for anything else (a frame's name).
pub fn depth_format_of(bytes: &[u8]) -> Option<Format> {
    match bytes.get(..4) {
        Some(b"II*\0" | b"MM\0*") => Some(Format::Tiff),
        _ if cdr::looks_like_cdr(bytes) => Some(Format::RosImage),
        _ => None,
    }
}

/// Decodes a depth frame (metres; holes stay 0 or not finite, as `DepthMap` expects).
pub fn decode_depth(payload: &[u8], format: Format) -> Result<Depth, String> {
    check_size(payload)?;
    match format {
        Format::Tiff => Ok(Depth { depth: grasp_data::depth::parse_depth(payload).map_err(|e| format!("depth: {e}"))?, stamp: None }),
        Format::RosImage => {
            let m = cdr::image(payload).map_err(|e| format!("depth {}: {e}", ROS_IMAGE.0))?;
            Ok(Depth { depth: pixels::depth(&m)?, stamp: Some(m.stamp) })
        }
        _ => Err(format!("depth must be one of {DEPTH_ENCODINGS}")),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasp_ros::cdr::image_bytes as ros_image;

    const STAMP: Stamp = Stamp { sec: 3, nanosec: 5 };

    #[test]
    fn formats_come_from_the_encoding_or_a_ros_topics_type() {
        assert_eq!(format_of("image/png;x", None), Ok(Format::Png));
        assert_eq!(format_of("zenoh/bytes;image/tiff", None), Ok(Format::Tiff));
        assert_eq!(format_of("application/cdr;sensor_msgs/msg/Image", None), Ok(Format::RosImage));
        assert_eq!(format_of("zenoh/bytes", Some("sensor_msgs::msg::dds_::CompressedImage_")), Ok(Format::RosCompressedImage));
        assert!(format_of("application/cdr", None).unwrap_err().contains("schema"));
        assert!(format_of("text/plain", None).unwrap_err().contains("\"text/plain\" is not one this cell reads"));
        assert!(format_of("", Some("std_msgs::msg::dds_::String_")).unwrap_err().contains("not images"));
        assert_eq!(depth_format_of(b"II*\0rest"), Some(Format::Tiff));
        assert_eq!(depth_format_of(&ros_image(STAMP, 1, 1, "32FC1", 4, &[0; 4])), Some(Format::RosImage));
        assert_eq!(depth_format_of(b"pcd0100r.png"), None);
    }

    #[test]
    fn ros_images_decode_with_their_stamp() {
        let bgr = ros_image(STAMP, 2, 1, "bgr8", 6, &[1, 2, 3, 4, 5, 6]);
        let c = decode_colour(&bgr, Format::RosImage).unwrap();
        assert_eq!((c.image.data.as_slice(), c.stamp), (&[3, 2, 1, 6, 5, 4][..], Some(STAMP)));
        let mm: Vec<u8> = [1250u16, 0].iter().flat_map(|v| v.to_le_bytes()).collect();
        let d = decode_depth(&ros_image(STAMP, 2, 1, "16UC1", 4, &mm), Format::RosImage).unwrap();
        assert_eq!((d.depth.data.as_slice(), d.stamp), (&[1.25, 0.0][..], Some(STAMP)));
        assert!(decode_depth(b"png", Format::Png).err().unwrap().contains("depth must be one of"));
    }

    #[test]
    fn oversized_and_truncated_payloads_are_refused() {
        assert!(decode_colour(&vec![0; MAX_PAYLOAD_BYTES + 1], Format::Png).err().unwrap().contains("limit"));
        assert!(decode_colour(b"hello", Format::Png).err().unwrap().contains("not a Png image"));
        assert!(decode_depth(b"II*\0", Format::Tiff).err().unwrap().starts_with("depth: "));
    }
}

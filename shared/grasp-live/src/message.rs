//! What travels on the public keys: the image a camera puts (its encoding says what it is) and
//! the JSON the cell answers with.

use grasp_core::detect::Detected;
use grasp_core::{DepthMap, RgbImage};
use grasp_data::image_io::{ImageFormat, decode_rgb};
use serde::Serialize;

/// Payloads larger than this are refused unread (a camera that sends a 100 MB blob gets an
/// error, the cell goes on).
pub const MAX_IMAGE_BYTES: usize = 32 << 20;

/// The encodings a frame may have.
pub const IMAGE_ENCODINGS: [&str; 2] = ["image/png", "image/jpeg"];

/// The media type of a zenoh encoding as it prints: `image/png`, `image/png;schema`, or, for a
/// type zenoh has no number for (`image/tiff`), `zenoh/bytes;image/tiff`.
fn media_type(encoding: &str) -> &str {
    let e = encoding.strip_prefix("zenoh/bytes;").unwrap_or(encoding);
    e.split(';').next().unwrap_or("")
}

/// Decodes one frame by its zenoh encoding (`image/png`, `image/jpeg`; a `;schema` suffix is
/// ignored).
pub fn decode_frame(payload: &[u8], encoding: &str) -> Result<RgbImage, String> {
    if payload.len() > MAX_IMAGE_BYTES {
        return Err(format!("a payload of {} bytes is over the {} MiB limit", payload.len(), MAX_IMAGE_BYTES >> 20));
    }
    let format = match media_type(encoding) {
        "image/png" => ImageFormat::Png,
        "image/jpeg" => ImageFormat::Jpeg,
        other => return Err(format!("encoding {other:?} is not one this cell reads ({})", IMAGE_ENCODINGS.join(", "))),
    };
    decode_rgb(payload, format)
}

/// Decodes one depth frame: `image/tiff`, float32 metres, as Cornell's `pcdNNNNd.tiff`.
pub fn decode_depth(payload: &[u8], encoding: &str) -> Result<DepthMap, String> {
    if payload.len() > MAX_IMAGE_BYTES {
        return Err(format!("a depth payload of {} bytes is over the {} MiB limit", payload.len(), MAX_IMAGE_BYTES >> 20));
    }
    match media_type(encoding) {
        "image/tiff" => grasp_data::depth::parse_depth(payload).map_err(|e| format!("depth: {e}")),
        other => Err(format!("depth encoding {other:?} is not one this cell reads (image/tiff, float32 metres)")),
    }
}

/// The cell's answer for one frame, on `grasp/<cell>/camera/<id>/grasps` and as the reply of
/// `grasp/<cell>/detect`.
#[derive(Debug, Clone, Serialize)]
pub struct GraspsMessage {
    /// The camera (the key's chunk); empty for a detect query.
    pub camera: String,
    /// The frame's name (its attachment), or `<camera>-<seq>`: the swarm's seed comes from it,
    /// as `grasp detect` seeds from a file's name.
    pub image: String,
    /// Frames of this camera received so far, this one included.
    pub seq: u64,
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_payloads_are_errors_that_say_what_is_wrong() {
        assert!(decode_frame(b"hello", "image/png").unwrap_err().contains("not a Png image"));
        assert!(decode_frame(b"hello", "text/plain").unwrap_err().contains("\"text/plain\" is not one this cell reads"));
        assert!(decode_frame(&vec![0; MAX_IMAGE_BYTES + 1], "image/png").unwrap_err().contains("limit"));
        assert!(decode_depth(b"II*\0", "zenoh/bytes;image/tiff").unwrap_err().starts_with("depth: "), "a custom encoding is read by its media type");
        assert_eq!(media_type("image/png;x"), "image/png");
    }
}

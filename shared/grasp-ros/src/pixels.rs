//! A `sensor_msgs/msg/Image`'s pixels as the core's images: colour encodings as RGB, depth
//! encodings (REP 118) as metres.

use crate::cdr::Image;
use grasp_core::{DepthMap, RgbImage};

const IMAGE: &str = "sensor_msgs/msg/Image";

/// An image's pixels as RGB.
pub fn colour(m: &Image<'_>) -> Result<RgbImage, String> {
    // (bytes per pixel, the offsets of red, green and blue in a pixel)
    let (bpp, rgb) = match m.encoding.as_str() {
        "rgb8" => (3, [0, 1, 2]),
        "bgr8" => (3, [2, 1, 0]),
        "rgba8" => (4, [0, 1, 2]),
        "bgra8" => (4, [2, 1, 0]),
        "mono8" => (1, [0, 0, 0]),
        e => return Err(format!("{} encoding {e:?} is not a colour encoding this cell reads (rgb8, bgr8, rgba8, bgra8, mono8)", IMAGE)),
    };
    // Sizes checked against the data first: a message's claimed size allocates nothing.
    let rows = m.rows(bpp)?;
    let mut data = Vec::with_capacity(m.width as usize * m.height as usize * 3);
    for row in rows {
        for px in row.chunks_exact(bpp) {
            data.extend(rgb.map(|c| px[c]));
        }
    }
    Ok(RgbImage::from_raw(m.width as usize, m.height as usize, data).expect("w*h*3 bytes"))
}

/// A depth image in metres (holes stay 0 or not finite, as `DepthMap` expects).
pub fn depth(m: &Image<'_>) -> Result<DepthMap, String> {
    let big = m.is_bigendian;
    let metres: fn(&[u8], bool) -> f32 = match m.encoding.as_str() {
        "32FC1" => |b, big| {
            let b = b.try_into().expect("4 bytes");
            if big { f32::from_be_bytes(b) } else { f32::from_le_bytes(b) }
        },
        // Millimetres, 0 a hole (REP 118).
        "16UC1" | "mono16" => |b, big| {
            let b = b.try_into().expect("2 bytes");
            f32::from(if big { u16::from_be_bytes(b) } else { u16::from_le_bytes(b) }) / 1000.0
        },
        e => return Err(format!("depth {} encoding {e:?} is not one this cell reads (32FC1 metres, 16UC1 millimetres)", IMAGE)),
    };
    let bpp = if m.encoding == "32FC1" { 4 } else { 2 };
    let rows = m.rows(bpp)?;
    let mut data = Vec::with_capacity(m.width as usize * m.height as usize);
    for row in rows {
        data.extend(row.chunks_exact(bpp).map(|px| metres(px, big)));
    }
    Ok(DepthMap { width: m.width as usize, height: m.height as usize, data })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cdr::{Stamp, image, image_bytes};

    const STAMP: Stamp = Stamp { sec: 3, nanosec: 5 };

    #[test]
    fn colour_encodings_become_rgb() {
        let bgr = image_bytes(STAMP, 2, 1, "bgr8", 6, &[1, 2, 3, 4, 5, 6]);
        assert_eq!(colour(&image(&bgr).unwrap()).unwrap().data, [3, 2, 1, 6, 5, 4]);
        let mono = image_bytes(STAMP, 2, 1, "mono8", 4, &[7, 9, 0, 0]);
        assert_eq!(colour(&image(&mono).unwrap()).unwrap().data, [7, 7, 7, 9, 9, 9]);
        let depthlike = image_bytes(STAMP, 1, 1, "32FC1", 4, &[0; 4]);
        assert!(colour(&image(&depthlike).unwrap()).unwrap_err().contains("not a colour encoding"));
    }

    #[test]
    fn depth_is_metres_from_float_metres_or_integer_millimetres() {
        let f: Vec<u8> = [0.5f32, 0.0].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(depth(&image(&image_bytes(STAMP, 2, 1, "32FC1", 8, &f)).unwrap()).unwrap().data, [0.5, 0.0]);
        let mm: Vec<u8> = [1250u16, 0].iter().flat_map(|v| v.to_le_bytes()).collect();
        assert_eq!(depth(&image(&image_bytes(STAMP, 2, 1, "16UC1", 4, &mm)).unwrap()).unwrap().data, [1.25, 0.0]);
        assert!(depth(&image(&image_bytes(STAMP, 1, 1, "rgb8", 3, &[0; 3])).unwrap()).unwrap_err().contains("not one this cell reads"));
    }
}

//! Depth as a scorer input. An RG-D frame carries depth in place of the blue channel (the
//! input of Redmon & Angelova's grasp CNN): the frame stays three bytes per pixel, so patch
//! cutting, the wire format and the network are the same for RGB and RG-D models, and blue is
//! the channel that carries least of what a grasp looks like (it follows red and green closely
//! on Cornell's light table).
//!
//! Depth is encoded per frame as height above the table: the table is the median depth of the
//! crop (most of a 300x300 crop around a tabletop object is table), and one level is one
//! millimetre. That removes the camera's distance, which varies between scenes, and keeps what
//! matters for a parallel gripper: the object stands out of the table, and the jaws need free
//! space beside it.

use crate::geometry::CropTransform;
use crate::image::{GrayImage, RgbImage};

/// A depth map in metres, row-major, registered pixel for pixel to its colour image; 0.0 (or
/// anything not finite and positive) marks a hole.
#[derive(Debug, Clone, PartialEq)]
pub struct DepthMap {
    pub width: usize,
    pub height: usize,
    pub data: Vec<f32>,
}

/// What the scorer reads from each pixel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum InputChannels {
    /// Red, green, blue.
    #[default]
    Rgb,
    /// Red, green and depth in place of blue, read per patch: each patch's heights relative
    /// to their mean over the rectangle (x4), so a grasp on a tall box looks like one on a
    /// flat lid. Measured against `rgd-frame` (leave-category-out CV, 6 seeds): 72.5% vs
    /// 68.9% top-1. Needs a depth map.
    Rgd,
    /// As `rgd`, but the heights above the table as the frame has them.
    RgdFrame,
    /// As `rgd`, plus a second view of the same rectangle: the square of twice its long side
    /// on the same axes, not zero-filled (`patch::CONTEXT_SCALE`), so that the scorer sees
    /// where the object ends beyond the jaws and the opening. Six channels per pixel.
    RgdContext,
}

impl InputChannels {
    pub fn needs_depth(self) -> bool {
        !matches!(self, Self::Rgb)
    }

    /// Values per patch pixel: three, or six with the context view.
    pub const fn channels(self) -> usize {
        match self {
            Self::RgdContext => 6,
            _ => 3,
        }
    }
}

impl std::str::FromStr for InputChannels {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "rgb" => Ok(Self::Rgb),
            "rgd" => Ok(Self::Rgd),
            "rgd-frame" => Ok(Self::RgdFrame),
            "rgd-context" => Ok(Self::RgdContext),
            _ => Err(format!(
                "unknown input {s:?}: expected rgb, rgd (red, green, depth per patch), rgd-frame or rgd-context (rgd and a view twice the size)"
            )),
        }
    }
}

impl std::fmt::Display for InputChannels {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Self::Rgb => "rgb",
            Self::Rgd => "rgd",
            Self::RgdFrame => "rgd-frame",
            Self::RgdContext => "rgd-context",
        })
    }
}

/// The encoded level of the table. Levels below it are below the table plane (its far edge,
/// the floor), clamped at 1 so that 0 still means "outside the frame" as in colour patches.
pub const TABLE_LEVEL: f32 = 32.0;
/// Millimetres per level: 1 mm, so 223 mm above the table saturate (Cornell objects are
/// lower than that).
pub const MM_PER_LEVEL: f32 = 1.0;

fn valid(d: f32) -> bool {
    d.is_finite() && d > 0.0
}

impl DepthMap {
    /// Nearest-pixel depth at pixel-centre coordinates; `None` outside the map or in a hole.
    #[inline]
    fn at(&self, x: f64, y: f64) -> Option<f32> {
        let (xi, yi) = (x.round(), y.round());
        if xi < 0.0 || yi < 0.0 || xi >= self.width as f64 || yi >= self.height as f64 {
            return None;
        }
        let d = self.data[yi as usize * self.width + xi as usize];
        valid(d).then_some(d)
    }

    /// The crop of this map that `t` describes, as `out` x `out` levels of height above the
    /// table (see the module comment). Nearest-pixel sampling: averaging depth across an
    /// object's edge would invent a slope that is not there. Holes and pixels outside the map
    /// read as table.
    pub fn encode_heights(&self, t: &CropTransform, out: usize) -> GrayImage {
        let mut depths = Vec::with_capacity(out * out);
        for y in 0..out {
            for x in 0..out {
                let sx = t.origin.x + (x as f64 + 0.5) * t.scale - 0.5;
                let sy = t.origin.y + (y as f64 + 0.5) * t.scale - 0.5;
                depths.push(self.at(sx, sy));
            }
        }
        let mut known: Vec<f32> = depths.iter().flatten().copied().collect();
        let table = if known.is_empty() {
            0.0
        } else {
            let mid = known.len() / 2;
            *known.select_nth_unstable_by(mid, f32::total_cmp).1
        };
        let data = depths
            .iter()
            .map(|d| match d {
                Some(d) => (TABLE_LEVEL + (table - d) * 1000.0 / MM_PER_LEVEL).round().clamp(1.0, 255.0) as u8,
                None => TABLE_LEVEL as u8,
            })
            .collect();
        GrayImage { width: out, height: out, data }
    }
}

/// Writes `heights` into the blue channel of `frame` (same size).
pub fn replace_blue(frame: &mut RgbImage, heights: &GrayImage) {
    assert_eq!((frame.width, frame.height), (heights.width, heights.height), "height map and frame differ in size");
    for (px, &h) in frame.data.chunks_exact_mut(3).zip(&heights.data) {
        px[2] = h;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point;

    /// A 0.7 m table with a 50 mm block at columns 100..200, rows 50..150, and one hole.
    fn scene() -> DepthMap {
        let (w, h) = (320, 240);
        let mut data = vec![0.7f32; w * h];
        for y in 50..150 {
            for x in 100..200 {
                data[y * w + x] = 0.65;
            }
        }
        data[10 * w + 10] = f32::NAN;
        DepthMap { width: w, height: h, data }
    }

    #[test]
    fn heights_are_millimetres_above_the_median_table() {
        let t = CropTransform { origin: Point::new(0.0, 0.0), scale: 1.0 };
        let g = scene().encode_heights(&t, 240);
        assert_eq!(g.data[120 * 240 + 150], (TABLE_LEVEL + 50.0) as u8, "block top");
        assert_eq!(g.data[200 * 240 + 20], TABLE_LEVEL as u8, "table");
        assert_eq!(g.data[10 * 240 + 10], TABLE_LEVEL as u8, "a hole reads as table");
    }

    #[test]
    fn below_the_table_clamps_at_one_and_outside_reads_as_table() {
        let mut d = scene();
        d.data[0] = 0.9; // 200 mm below the table
        let t = CropTransform { origin: Point::new(-10.0, 0.0), scale: 1.0 };
        let g = d.encode_heights(&t, 240);
        assert_eq!(g.data[10], 1, "below the table");
        assert_eq!(g.data[0], TABLE_LEVEL as u8, "left of the map");
    }

    #[test]
    fn replace_blue_keeps_red_and_green() {
        let mut f = RgbImage::filled(2, 1, [10, 20, 30]);
        replace_blue(&mut f, &GrayImage { width: 2, height: 1, data: vec![7, 8] });
        assert_eq!(f.data, vec![10, 20, 7, 10, 20, 8]);
    }
}

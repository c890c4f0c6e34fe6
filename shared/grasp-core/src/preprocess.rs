//! Preprocessing on in-memory images: object centre and rough size from the image itself
//! (gray/colour-difference histogram, Otsu threshold, largest central blob), the 300x300 crop
//! around that centre scaled to 224x224, and the transform that maps grasps back to the
//! original pixels.

use crate::geometry::Point;
use crate::image::RgbImage;
use crate::pso::SwarmPrior;

/// Crop side in original pixels and output side of the prepared frame (paper: 300 -> 224).
pub const CROP_SIZE: usize = 300;
pub const FRAME_SIZE: usize = 224;

// The crop's mapping is geometry (depth encoding uses it too); here is where it is made.
pub use crate::geometry::CropTransform;

/// Where the object is, estimated from the image (original pixels).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ObjectEstimate {
    pub center: Point,
    /// Length of the object's main axis (px).
    pub major: f64,
    /// Width across the main axis (px): what the gripper opening must span.
    pub minor: f64,
    /// Foreground pixels of the chosen blob (original px).
    pub area: f64,
    /// Otsu threshold on the difference histogram (0-255).
    pub threshold: u8,
    /// False when no blob was found and the image centre was used.
    pub found: bool,
}

/// Otsu's threshold of a 256-bin histogram: the level maximising the between-class variance.
/// Pixels with value > threshold are foreground.
pub fn otsu_threshold(hist: &[u32; 256]) -> u8 {
    let total: f64 = hist.iter().map(|&c| f64::from(c)).sum();
    if total == 0.0 {
        return 0;
    }
    let sum_all: f64 = hist.iter().enumerate().map(|(i, &c)| i as f64 * f64::from(c)).sum();
    let (mut w0, mut sum0, mut best, mut best_t) = (0.0, 0.0, -1.0, 0u8);
    for (t, &c) in hist.iter().enumerate() {
        w0 += f64::from(c);
        sum0 += t as f64 * f64::from(c);
        let w1 = total - w0;
        if w0 == 0.0 || w1 == 0.0 {
            continue;
        }
        let (m0, m1) = (sum0 / w0, (sum_all - sum0) / w1);
        let between = w0 * w1 * (m0 - m1) * (m0 - m1);
        if between > best {
            best = between;
            best_t = t as u8;
        }
    }
    best_t
}

/// Downsampling factor for the foreground analysis: 640x480 -> 160x120 keeps blobs intact and
/// makes the estimate cost well under a millisecond.
const DOWN: usize = 4;
/// Differences below this are noise whatever Otsu says (a plain, object-free image).
pub const MIN_DIFF: u8 = 18;

/// Estimates the object's centre and size. With `background` (the same scene without the
/// object, e.g. Cornell's pcdb images) the difference to it is thresholded; without, the
/// difference to the dominant border colour (the light table). Only blobs whose centroid lies
/// in the central region count, and blobs touching that region's border (table edge, a
/// robot's foot) are penalised.
pub fn estimate_object(img: &RgbImage, background: Option<&RgbImage>) -> ObjectEstimate {
    estimate_object_on(img, background, Threads::One)
}

/// Where preprocessing runs. A search of one frame at a time (single-image latency, a live
/// cell) leaves a core idle while it preprocesses, so it splits the independent halves of the
/// work (image and background downsampling; the crop and the depth heights) over rayon's pool.
/// Batch work keeps one thread per image: its other cores are busy with other images. The
/// result is the same either way.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Threads {
    One,
    Pool,
}

impl Threads {
    fn join<A: Send, B: Send>(self, a: impl FnOnce() -> A + Send, b: impl FnOnce() -> B + Send) -> (A, B) {
        match self {
            Threads::One => (a(), b()),
            Threads::Pool => rayon::join(a, b),
        }
    }
}

fn estimate_object_on(img: &RgbImage, background: Option<&RgbImage>, threads: Threads) -> ObjectEstimate {
    let (dw, dh) = (img.width / DOWN, img.height / DOWN);
    let fallback = ObjectEstimate {
        center: Point::new(img.width as f64 / 2.0, img.height as f64 / 2.0),
        major: 80.0,
        minor: 40.0,
        area: 0.0,
        threshold: 0,
        found: false,
    };
    if dw < 4 || dh < 4 {
        return fallback;
    }
    let bg = background.filter(|b| b.width == img.width && b.height == img.height);
    let (small, small_bg) = threads.join(|| downsample(img, dw, dh), || bg.map(|b| downsample(b, dw, dh)));
    let border = border_colour(&small, dw, dh);
    let diff: Vec<u8> = (0..dw * dh)
        .map(|i| {
            let p = &small[i * 3..i * 3 + 3];
            let q: [f32; 3] = match &small_bg {
                Some(b) => [b[i * 3], b[i * 3 + 1], b[i * 3 + 2]],
                None => border,
            };
            let d = (0..3).map(|c| (p[c] - q[c]).abs()).sum::<f32>() / 3.0;
            d.min(255.0) as u8
        })
        .collect();
    // Central region: where Cornell puts objects; outside it lie table edges and clutter.
    let (rx0, rx1, ry0, ry1) = (dw / 8, dw - dw / 8, dh / 10, dh - dh / 10);
    let mut hist = [0u32; 256];
    for y in ry0..ry1 {
        for x in rx0..rx1 {
            hist[diff[y * dw + x] as usize] += 1;
        }
    }
    let threshold = otsu_threshold(&hist).max(MIN_DIFF);
    let mask: Vec<bool> = (0..dw * dh)
        .map(|i| {
            let (x, y) = (i % dw, i / dw);
            x >= rx0 && x < rx1 && y >= ry0 && y < ry1 && diff[i] > threshold
        })
        .collect();
    let Some(blob) = best_blob(&mask, dw, dh, (rx0, rx1, ry0, ry1)) else {
        return ObjectEstimate { threshold, ..fallback };
    };
    let s = DOWN as f64;
    ObjectEstimate {
        center: Point::new((blob.cx + 0.5) * s - 0.5, (blob.cy + 0.5) * s - 0.5),
        major: blob.major * s,
        minor: blob.minor * s,
        area: blob.area * s * s,
        threshold,
        found: true,
    }
}

fn downsample(img: &RgbImage, dw: usize, dh: usize) -> Vec<f32> {
    let mut out = vec![0f32; dw * dh * 3];
    let norm = 1.0 / (DOWN * DOWN) as f32;
    for y in 0..dh {
        for x in 0..dw {
            let mut acc = [0f32; 3];
            for yy in y * DOWN..(y + 1) * DOWN {
                for xx in x * DOWN..(x + 1) * DOWN {
                    let p = img.get(xx, yy);
                    for c in 0..3 {
                        acc[c] += f32::from(p[c]);
                    }
                }
            }
            for c in 0..3 {
                out[(y * dw + x) * 3 + c] = acc[c] * norm;
            }
        }
    }
    out
}

/// Per-channel median of the outermost ring of pixels: the table colour.
fn border_colour(small: &[f32], dw: usize, dh: usize) -> [f32; 3] {
    let mut ring: Vec<usize> = (0..dw).flat_map(|x| [x, (dh - 1) * dw + x]).collect();
    ring.extend((1..dh - 1).flat_map(|y| [y * dw, y * dw + dw - 1]));
    let mut out = [0f32; 3];
    for (c, o) in out.iter_mut().enumerate() {
        let mut v: Vec<f32> = ring.iter().map(|&i| small[i * 3 + c]).collect();
        v.sort_by(f32::total_cmp);
        *o = v[v.len() / 2];
    }
    out
}

struct Blob {
    cx: f64,
    cy: f64,
    area: f64,
    major: f64,
    minor: f64,
}

/// 8-connected components of `mask`; returns the one with the largest area, where blobs
/// touching the region's border count a third.
fn best_blob(mask: &[bool], w: usize, h: usize, region: (usize, usize, usize, usize)) -> Option<Blob> {
    let (rx0, rx1, ry0, ry1) = region;
    let mut seen = vec![false; mask.len()];
    let mut best: Option<(f64, Blob)> = None;
    let mut stack = Vec::new();
    for start in 0..mask.len() {
        if !mask[start] || seen[start] {
            continue;
        }
        let (mut n, mut sx, mut sy, mut sxx, mut syy, mut sxy) = (0f64, 0f64, 0f64, 0f64, 0f64, 0f64);
        let mut touches = false;
        seen[start] = true;
        stack.push(start);
        while let Some(i) = stack.pop() {
            let (x, y) = (i % w, i / w);
            let (fx, fy) = (x as f64, y as f64);
            n += 1.0;
            sx += fx;
            sy += fy;
            sxx += fx * fx;
            syy += fy * fy;
            sxy += fx * fy;
            touches |= x == rx0 || x + 1 == rx1 || y == ry0 || y + 1 == ry1;
            for dy in -1isize..=1 {
                for dx in -1isize..=1 {
                    let (nx, ny) = (x as isize + dx, y as isize + dy);
                    if nx < 0 || ny < 0 || nx as usize >= w || ny as usize >= h {
                        continue;
                    }
                    let j = ny as usize * w + nx as usize;
                    if mask[j] && !seen[j] {
                        seen[j] = true;
                        stack.push(j);
                    }
                }
            }
        }
        if n < 4.0 {
            continue; // specks
        }
        let (cx, cy) = (sx / n, sy / n);
        let (vxx, vyy, vxy) = (sxx / n - cx * cx, syy / n - cy * cy, sxy / n - cx * cy);
        // Eigenvalues of the covariance: a uniform ellipse of axes a, b has variances a^2/16, b^2/16.
        let tr = vxx + vyy;
        let disc = ((vxx - vyy).powi(2) / 4.0 + vxy * vxy).sqrt();
        let (l1, l2) = ((tr / 2.0 + disc).max(0.0), (tr / 2.0 - disc).max(0.0));
        let blob = Blob { cx, cy, area: n, major: 4.0 * l1.sqrt() + 1.0, minor: 4.0 * l2.sqrt() + 1.0 };
        let weight = if touches { n / 3.0 } else { n };
        if best.as_ref().is_none_or(|(bw, _)| weight > *bw) {
            best = Some((weight, blob));
        }
    }
    best.map(|(_, b)| b)
}

/// The crop window of side `crop` around `center`, kept inside the image where it fits, and the
/// transform from the `out`-sized frame back to original pixels.
pub fn crop_transform(width: usize, height: usize, center: Point, crop: usize, out: usize) -> CropTransform {
    let place = |c: f64, size: usize| {
        let lo = (c - crop as f64 / 2.0).round();
        if size >= crop { lo.clamp(0.0, (size - crop) as f64) } else { -(((crop - size) / 2) as f64) }
    };
    CropTransform { origin: Point::new(place(center.x, width), place(center.y, height)), scale: crop as f64 / out as f64 }
}

/// Cuts the crop and scales it to `out` x `out` (bilinear, sampling at pixel centres; outside
/// the image reads black).
pub fn crop_and_scale(img: &RgbImage, t: &CropTransform, out: usize) -> RgbImage {
    let mut frame = RgbImage::new(out, out);
    for y in 0..out {
        for x in 0..out {
            let sx = t.origin.x + (x as f64 + 0.5) * t.scale - 0.5;
            let sy = t.origin.y + (y as f64 + 0.5) * t.scale - 0.5;
            let v = img.bilinear(sx, sy);
            frame.put(x, y, [v[0].round() as u8, v[1].round() as u8, v[2].round() as u8]);
        }
    }
    frame
}

/// A prepared frame: the 224x224 image the swarm and the scorer work on, the transform back to
/// original pixels, and the swarm's prior.
#[derive(Debug, Clone)]
pub struct PreparedFrame {
    pub image: RgbImage,
    pub transform: CropTransform,
    pub object: ObjectEstimate,
    pub prior: SwarmPrior,
}

/// Where the crop is centred.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CenterSource {
    /// Estimated from the image (the method's own preprocessing).
    Image,
    /// Given (e.g. the labels' centre, as GR-ConvNet's evaluation crops).
    Given(Point),
}

/// The whole preprocessing of one image.
pub fn prepare(img: &RgbImage, background: Option<&RgbImage>, center: CenterSource) -> PreparedFrame {
    let object = estimate_object(img, background);
    let (transform, prior) = placement(img, &object, center);
    PreparedFrame { image: crop_and_scale(img, &transform, FRAME_SIZE), transform, object, prior }
}

/// The crop around the chosen centre and the swarm's prior in the frame.
fn placement(img: &RgbImage, object: &ObjectEstimate, center: CenterSource) -> (CropTransform, SwarmPrior) {
    let c = match center {
        CenterSource::Image => object.center,
        CenterSource::Given(p) => p,
    };
    let transform = crop_transform(img.width, img.height, c, CROP_SIZE, FRAME_SIZE);
    let f = FRAME_SIZE as f64;
    // The object's centre in the frame (clamped: the crop may have been shifted at a border).
    let oc = Point::new(
        ((c.x - transform.origin.x) / transform.scale).clamp(0.0, f - 1.0),
        ((c.y - transform.origin.y) / transform.scale).clamp(0.0, f - 1.0),
    );
    let major = (object.major / transform.scale).clamp(16.0, f * 0.8);
    let minor = (object.minor / transform.scale).clamp(8.0, f * 0.5);
    let prior = SwarmPrior { center: oc, radius: (major / 2.0).clamp(10.0, 60.0), size: minor, frame_width: f, frame_height: f };
    (transform, prior)
}

/// [`prepare`] for a model's input, on `threads`: RG-D frames get the depth map's heights in
/// place of blue (see [`crate::depth`]). Errors say what is missing; the caller names the image.
pub fn prepare_input(
    img: &RgbImage,
    depth: Option<&crate::depth::DepthMap>,
    input: crate::depth::InputChannels,
    background: Option<&RgbImage>,
    center: CenterSource,
    threads: Threads,
) -> Result<PreparedFrame, String> {
    let depth = match (input.needs_depth(), depth) {
        (false, _) => None,
        (true, None) => return Err("the model reads depth (input rgd) but this image has no depth map".into()),
        (true, Some(d)) if (d.width, d.height) != (img.width, img.height) => {
            return Err(format!("depth map is {}x{} but the image is {}x{}", d.width, d.height, img.width, img.height));
        }
        (true, Some(d)) => Some(d),
    };
    let object = estimate_object_on(img, background, threads);
    let (transform, prior) = placement(img, &object, center);
    let (mut image, heights) =
        threads.join(|| crop_and_scale(img, &transform, FRAME_SIZE), || depth.map(|d| d.encode_heights(&transform, FRAME_SIZE)));
    if let Some(h) = heights {
        crate::depth::replace_blue(&mut image, &h);
    }
    Ok(PreparedFrame { image, transform, object, prior })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Grasp;

    fn scene(w: usize, h: usize, obj: (usize, usize, usize, usize), colour: [u8; 3]) -> RgbImage {
        let mut img = RgbImage::filled(w, h, [220, 215, 210]);
        for y in obj.2..obj.3 {
            for x in obj.0..obj.1 {
                img.put(x, y, colour);
            }
        }
        img
    }

    #[test]
    fn otsu_splits_a_bimodal_histogram() {
        let mut h = [0u32; 256];
        h[20] = 100;
        h[200] = 300;
        let t = otsu_threshold(&h);
        assert!((20..200).contains(&t), "{t}");
    }

    #[test]
    fn finds_a_dark_object_on_a_light_table() {
        let img = scene(640, 480, (300, 380, 200, 240), [40, 40, 60]);
        let est = estimate_object(&img, None);
        assert!(est.found);
        assert!((est.center.x - 339.5).abs() < 4.0 && (est.center.y - 219.5).abs() < 4.0, "{:?}", est.center);
        assert!(est.major > 60.0 && est.major < 110.0, "major {}", est.major);
        assert!(est.minor > 25.0 && est.minor < 55.0, "minor {}", est.minor);
    }

    #[test]
    fn background_image_difference_beats_border_colour() {
        // A table with a dark stripe at the bottom-centre of the region (like a table edge)
        // plus the object: with the background given, only the object differs.
        let mut bg = RgbImage::filled(640, 480, [200, 200, 200]);
        for y in 300..440 {
            for x in 100..540 {
                bg.put(x, y, [90, 90, 90]);
            }
        }
        let mut img = bg.clone();
        for y in 150..190 {
            for x in 250..330 {
                img.put(x, y, [200, 40, 40]);
            }
        }
        let est = estimate_object(&img, Some(&bg));
        assert!((est.center.x - 289.5).abs() < 4.0 && (est.center.y - 169.5).abs() < 4.0, "{:?}", est.center);
    }

    #[test]
    fn plain_image_falls_back_to_centre() {
        let img = RgbImage::filled(640, 480, [200, 200, 200]);
        let est = estimate_object(&img, None);
        assert!(!est.found);
        assert_eq!(est.center, Point::new(320.0, 240.0));
    }

    #[test]
    fn rgd_frames_carry_heights_in_blue_and_need_a_matching_depth_map() {
        use crate::depth::{DepthMap, InputChannels, TABLE_LEVEL};
        let img = scene(320, 240, (100, 60, 80, 40), [40, 90, 200]);
        let e = prepare_input(&img, None, InputChannels::Rgd, None, CenterSource::Image, Threads::One).unwrap_err();
        assert!(e.contains("no depth map"), "{e}");
        let small = DepthMap { width: 10, height: 10, data: vec![0.7; 100] };
        let e = prepare_input(&img, Some(&small), InputChannels::Rgd, None, CenterSource::Image, Threads::One).unwrap_err();
        assert!(e.contains("10x10") && e.contains("320x240"), "{e}");
        let flat = DepthMap { width: 320, height: 240, data: vec![0.7; 320 * 240] };
        let rgb = prepare_input(&img, Some(&flat), InputChannels::Rgb, None, CenterSource::Image, Threads::One).unwrap();
        assert_eq!(rgb.image, prepare(&img, None, CenterSource::Image).image, "RGB models ignore depth");
        let rgd = prepare_input(&img, Some(&flat), InputChannels::Rgd, None, CenterSource::Image, Threads::One).unwrap();
        assert_eq!(rgd.transform, rgb.transform);
        for (a, b) in rgd.image.data.chunks_exact(3).zip(rgb.image.data.chunks_exact(3)) {
            assert_eq!((a[0], a[1], a[2]), (b[0], b[1], TABLE_LEVEL as u8), "red and green kept, blue is the (flat) table");
        }
    }

    #[test]
    fn preprocessing_on_the_pool_gives_the_same_frame_as_on_one_thread() {
        use crate::depth::{DepthMap, InputChannels};
        let bg = scene(320, 240, (0, 0, 0, 0), [0, 0, 0]);
        let img = scene(320, 240, (100, 160, 80, 120), [40, 90, 200]);
        let depth = DepthMap { width: 320, height: 240, data: (0..320 * 240).map(|i| 0.6 + (i % 97) as f32 * 1e-3).collect() };
        for (input, bg) in [(InputChannels::Rgd, Some(&bg)), (InputChannels::Rgb, None)] {
            let one = prepare_input(&img, Some(&depth), input, bg, CenterSource::Image, Threads::One).unwrap();
            let pool = prepare_input(&img, Some(&depth), input, bg, CenterSource::Image, Threads::Pool).unwrap();
            assert_eq!((pool.image, pool.transform, pool.prior), (one.image, one.transform, one.prior));
        }
    }

    #[test]
    fn crop_window_stays_inside_and_maps_back() {
        let t = crop_transform(640, 480, Point::new(30.0, 470.0), 300, 224);
        assert_eq!(t.origin, Point::new(0.0, 180.0));
        let g = Grasp::new(112.0, 112.0, 0.4, 10.0, 30.0);
        let o = t.to_original(&g);
        assert!((o.x - 150.0).abs() < 1e-9 && (o.y - 330.0).abs() < 1e-9);
        assert!((o.w - 30.0 * 300.0 / 224.0).abs() < 1e-9 && o.theta == 0.4);
        let back = t.to_frame(&o);
        assert!((back.x - g.x).abs() < 1e-9 && (back.w - g.w).abs() < 1e-9);
    }

    #[test]
    fn crop_and_scale_keeps_content_in_place() {
        let img = scene(640, 480, (300, 400, 200, 300), [0, 0, 255]);
        let t = crop_transform(640, 480, Point::new(350.0, 250.0), 300, 224);
        let f = crop_and_scale(&img, &t, 224);
        assert_eq!(f.get(112, 112), [0, 0, 255]);
        assert_eq!(f.get(5, 5), [220, 215, 210]);
    }
}

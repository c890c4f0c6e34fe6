//! Copy-paste augmentation: more training scenes from the same images, honestly. A training
//! image's object is cut out where its frame differs from its background (the same table
//! without the object), and pasted onto another training image's empty table at a new
//! position, rotation and scale; its labels move with it. A composite never shows a category
//! the training images lack, so cross-validation stays honest, but the scorer sees each
//! object in poses and on table patches it was not photographed in.
//!
//! Depth moves with the object as height above the table: the tabletop in a Cornell crop is a
//! tilted plane (the camera looks down at an angle), so each image's table plane is fitted to
//! its non-object pixels, the object keeps its heights above its own plane, and they are set
//! onto the other image's plane where it lands.

use crate::data::TrainImage;
use grasp_core::depth::InputChannels;
use grasp_core::metric::Labels;
use grasp_core::preprocess::{MIN_DIFF, PreparedFrame, crop_and_scale, otsu_threshold};
use grasp_core::pso::SwarmPrior;
use grasp_core::rng::Rng;
use grasp_core::{Grasp, Point, Rectangle, RgbImage};
use std::f64::consts::PI;

/// How far a pasted object may move from where it was, in frame pixels: it stays where the
/// swarm's prior (estimated from the image at test time) would look, near the crop's centre.
const MAX_SHIFT: f64 = 40.0;
/// Depth levels (mm) above the table plane that count as object where they touch it.
const RISE_LEVELS: f64 = 6.0;
/// A label is kept when its centre is within this many pixels of the cut: thin handles are a
/// few pixels wide, and a label is drawn by hand.
const LABEL_SLACK_PX: usize = 3;
/// Pasted objects are scaled by up to this fraction either way (a little nearer or farther).
const MAX_SCALE: f64 = 0.1;

/// Where an image's object is in its frame, and its table plane.
struct ObjectCut {
    /// Frame-sized, row-major: true on the object (and its shadow).
    mask: Vec<bool>,
    /// `mask` grown by [`LABEL_SLACK_PX`]: where a label's centre must be.
    near_mask: Vec<bool>,
    centre: Point,
    /// Depth level of the table as `a + b x + c y` (depth inputs only).
    plane: Option<[f64; 3]>,
    /// The table without the object, in frame coordinates.
    background: RgbImage,
}

/// Channels that carry colour: blue is depth in RG-D frames.
fn colour_channels(input: InputChannels) -> usize {
    if input.needs_depth() { 2 } else { 3 }
}

/// Where the frame's colour differs from its background's by more than Otsu's threshold of
/// the differences (at least [`MIN_DIFF`]).
fn colour_differs(frame: &RgbImage, background: &RgbImage, input: InputChannels) -> Vec<bool> {
    let ch = colour_channels(input);
    let diff: Vec<u8> = frame
        .data
        .chunks_exact(3)
        .zip(background.data.chunks_exact(3))
        .map(|(p, b)| ((0..ch).map(|c| u32::from(p[c].abs_diff(b[c]))).sum::<u32>() / ch as u32) as u8)
        .collect();
    let mut hist = [0u32; 256];
    diff.iter().for_each(|&d| hist[d as usize] += 1);
    let threshold = otsu_threshold(&hist).max(MIN_DIFF);
    diff.iter().map(|&d| d > threshold).collect()
}

impl ObjectCut {
    /// The cut of `img`, `None` without a background image or when no object pixels differ.
    fn new(img: &TrainImage) -> Option<Self> {
        let (f, (w, h)) = (&img.frame, (img.frame.image.width, img.frame.image.height));
        let background = crop_and_scale(img.background.as_deref()?, &f.transform, w);
        // Only near where the detector's estimate put the object: the table's far edge and
        // clutter also differ from a background taken at another moment.
        let reach = f.prior.radius * 1.5 + 24.0;
        let near = |i: usize| ((i % w) as f64 - f.prior.center.x).hypot((i / w) as f64 - f.prior.center.y) <= reach;
        let mut raw = colour_differs(&f.image, &background, img.input);
        raw.iter_mut().enumerate().for_each(|(i, m)| *m &= near(i));
        // An opening drops single-pixel specks; one more dilation takes in the object's
        // anti-aliased rim, which is neither table nor object colour.
        let clean = |m: &[bool]| dilate(&dilate(&erode(m, w, h), w, h), w, h);
        let mut mask = clean(&raw);
        let mut plane = None;
        if img.input.needs_depth() {
            // Parts the colour misses (the clear arms of glasses, a shadowless white lid)
            // still stand out of the table: grow the cut into what rises above the plane
            // fitted to the rest and touches it. Only what touches: the table is not quite
            // a plane in depth, and its far rim rises above the fit.
            let p = fit_plane(&f.image, &mask);
            let rises = |i: usize| f64::from(f.image.data[i * 3 + 2]) - plane_at(&p, (i % w) as f64, (i / w) as f64) >= RISE_LEVELS;
            let raised: Vec<bool> = (0..w * h).map(|i| near(i) && rises(i)).collect();
            grow(&mut raw, &mask, &raised, w, h);
            mask = clean(&raw);
            plane = Some(fit_plane(&f.image, &mask));
        }
        let n = mask.iter().filter(|&&m| m).count();
        if n < 16 {
            return None;
        }
        let (sx, sy) = (0..w * h).filter(|&i| mask[i]).fold((0.0, 0.0), |(a, b), i| (a + (i % w) as f64, b + (i / w) as f64));
        let centre = Point::new(sx / n as f64, sy / n as f64);
        let near_mask = (0..LABEL_SLACK_PX).fold(mask.clone(), |m, _| dilate(&m, w, h));
        Some(Self { mask, near_mask, centre, plane, background })
    }

    /// Whether a label centred at this frame point is on the cut (within its slack).
    fn holds_label_at(&self, x: f64, y: f64) -> bool {
        self.at(&self.near_mask, x, y)
    }

    fn on_object(&self, x: f64, y: f64) -> bool {
        self.at(&self.mask, x, y)
    }

    /// `mask` at the nearest pixel; false outside the frame.
    fn at(&self, mask: &[bool], x: f64, y: f64) -> bool {
        let w = self.background.width;
        let (xi, yi) = (x.round(), y.round());
        xi >= 0.0 && yi >= 0.0 && (xi as usize) < w && (yi as usize) < self.background.height && mask[yi as usize * w + xi as usize]
    }
}

fn plane_at(p: &[f64; 3], x: f64, y: f64) -> f64 {
    p[0] + p[1] * x + p[2] * y
}

/// Least-squares plane through the depth levels (blue) of the pixels off the object.
fn fit_plane(frame: &RgbImage, mask: &[bool]) -> [f64; 3] {
    let w = frame.width;
    // Normal equations of [1 x y] . p = z, summed over every table pixel.
    let (mut m, mut r) = ([[0f64; 3]; 3], [0f64; 3]);
    for (i, px) in frame.data.chunks_exact(3).enumerate().filter(|(i, _)| !mask[*i]) {
        let v = [1.0, (i % w) as f64, (i / w) as f64];
        for a in 0..3 {
            r[a] += v[a] * f64::from(px[2]);
            for b in 0..3 {
                m[a][b] += v[a] * v[b];
            }
        }
    }
    let det = |m: &[[f64; 3]; 3]| {
        m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1]) - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
    };
    let d = det(&m);
    if d.abs() < 1e-9 {
        return [f64::from(grasp_core::depth::TABLE_LEVEL), 0.0, 0.0];
    }
    // Cramer's rule: three unknowns.
    std::array::from_fn(|k| {
        let mut mk = m;
        (0..3).for_each(|a| mk[a][k] = r[a]);
        det(&mk) / d
    })
}

/// Sets in `raw` every `raised` pixel connected (4-neighbours, through raised pixels) to `seed`.
fn grow(raw: &mut [bool], seed: &[bool], raised: &[bool], w: usize, h: usize) {
    let mut done = seed.to_vec();
    let mut todo: Vec<usize> = (0..w * h).filter(|&i| seed[i]).collect();
    while let Some(i) = todo.pop() {
        let (x, y) = (i % w, i / w);
        let hood = [(x > 0).then(|| i - 1), (x + 1 < w).then(|| i + 1), (y > 0).then(|| i - w), (y + 1 < h).then(|| i + w)];
        for j in hood.into_iter().flatten() {
            if raised[j] && !done[j] {
                done[j] = true;
                raw[j] = true;
                todo.push(j);
            }
        }
    }
}

fn dilate(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    morph(m, w, h, true)
}

fn erode(m: &[bool], w: usize, h: usize) -> Vec<bool> {
    morph(m, w, h, false)
}

/// 3x3 dilation (`any`) or erosion (all neighbours, the frame's edge counting as set).
fn morph(m: &[bool], w: usize, h: usize, any: bool) -> Vec<bool> {
    (0..w * h)
        .map(|i| {
            let (x, y) = ((i % w) as isize, (i / w) as isize);
            let mut hood = (-1..=1)
                .flat_map(|dy| (-1..=1).map(move |dx| (x + dx, y + dy)))
                .map(|(u, v)| if u < 0 || v < 0 || u >= w as isize || v >= h as isize { !any } else { m[v as usize * w + u as usize] });
            if any { hood.any(|b| b) } else { hood.all(|b| b) }
        })
        .collect()
}

/// Where a pasted object goes: turned by `angle` (radians, counter-clockwise on screen) and
/// scaled by `scale` about its centre, which lands at `centre`.
#[derive(Debug, Clone, Copy)]
struct Pose {
    angle: f64,
    scale: f64,
    centre: Point,
}

impl Pose {
    fn draw(from: Point, frame: f64, rng: &mut Rng) -> Self {
        let margin = frame * 0.2;
        let shift = |c: f64, rng: &mut Rng| (c + rng.range(-MAX_SHIFT, MAX_SHIFT)).clamp(margin, frame - margin);
        let angle = rng.range(-PI, PI);
        let scale = 1.0 + rng.range(-MAX_SCALE, MAX_SCALE);
        let centre = Point::new(shift(from.x, rng), shift(from.y, rng));
        Self { angle, scale, centre }
    }

    /// Frame point of the source mapped to the composite. Rows grow downwards, so a
    /// counter-clockwise turn on screen is clockwise in (column, row).
    fn forward(&self, from: Point, p: Point) -> Point {
        let (c, s) = (self.angle.cos(), self.angle.sin());
        let (dx, dy) = (p.x - from.x, p.y - from.y);
        Point::new(self.centre.x + self.scale * (c * dx + s * dy), self.centre.y + self.scale * (-s * dx + c * dy))
    }

    fn inverse(&self, from: Point, p: Point) -> Point {
        let (c, s) = (self.angle.cos(), self.angle.sin());
        let (dx, dy) = ((p.x - self.centre.x) / self.scale, (p.y - self.centre.y) / self.scale);
        Point::new(from.x + c * dx - s * dy, from.y + s * dx + c * dy)
    }

    fn grasp(&self, from: Point, g: &Grasp) -> Grasp {
        Rectangle { corners: g.corners().map(|p| self.forward(from, p)) }.to_grasp()
    }
}

/// `src`'s object pasted at `pose` onto `dst`'s table. `None` when no labelled grasp of it is
/// on the cut, or one of those leaves the frame.
fn paste(src: &TrainImage, src_cut: &ObjectCut, dst: &TrainImage, dst_cut: &ObjectCut, pose: Pose, id: String) -> Option<TrainImage> {
    let (w, h) = (dst_cut.background.width, dst_cut.background.height);
    let inside = |g: &Grasp| g.inside(w as f64, h as f64);
    // A label whose centre (between the jaws) is not on the cut would teach a grasp on bare
    // table: the cut missed that part of the object.
    let positives: Vec<Grasp> = src.positives.iter().filter(|g| src_cut.holds_label_at(g.x, g.y)).map(|g| pose.grasp(src_cut.centre, g)).collect();
    // A grasp cut off by the frame's edge would leave a graspable part with no label.
    if positives.is_empty() || !positives.iter().all(inside) {
        return None;
    }
    let negatives = src.negatives.iter().map(|g| pose.grasp(src_cut.centre, g)).filter(inside).collect();
    let ch = colour_channels(src.input);
    let mut image = dst_cut.background.clone();
    for y in 0..h {
        for x in 0..w {
            let i = (y * w + x) * 3;
            let (xf, yf) = (x as f64, y as f64);
            let q = pose.inverse(src_cut.centre, Point::new(xf, yf));
            if src_cut.on_object(q.x, q.y) {
                let v = src.frame.image.bilinear(q.x, q.y);
                (0..ch).for_each(|c| image.data[i + c] = v[c].round().clamp(0.0, 255.0) as u8);
                if let (Some(sp), Some(dp)) = (&src_cut.plane, &dst_cut.plane) {
                    // Nearest pixel: interpolating depth across the object's edge would
                    // invent a slope (as when the frame is encoded).
                    let level = src.frame.image.get(q.x.round() as usize, q.y.round() as usize)[2];
                    let above = f64::from(level) - plane_at(sp, q.x.round(), q.y.round());
                    image.data[i + 2] = (plane_at(dp, xf, yf) + above).round().clamp(1.0, 255.0) as u8;
                }
            } else if let Some(dp) = &dst_cut.plane {
                // The table: its own measured depth, or its plane where its object stood.
                let level = if dst_cut.mask[y * w + x] { plane_at(dp, xf, yf).round().clamp(1.0, 255.0) as u8 } else { dst.frame.image.data[i + 2] };
                image.data[i + 2] = level;
            }
        }
    }
    let p = &src.frame.prior;
    let prior = SwarmPrior { center: pose.forward(src_cut.centre, p.center), radius: p.radius * pose.scale, size: p.size * pose.scale, ..*p };
    let rects: Vec<Rectangle> = positives.iter().map(Grasp::rectangle).collect();
    Some(TrainImage {
        id,
        frame: PreparedFrame { image, prior, transform: src.frame.transform, object: src.frame.object },
        positives,
        negatives,
        labels: Labels::new(&rects),
        mined: Vec::new(),
        input: src.input,
        background: None,
    })
}

/// Appends `per_image` composites of every training image that has a background (each pasted
/// onto the table of a training image drawn at random, its own included) and returns how many
/// were made. Deterministic for
/// a seed.
pub fn add_composites(images: &mut Vec<TrainImage>, per_image: usize, seed: u64) -> usize {
    if per_image == 0 || images.len() < 2 {
        return 0;
    }
    let cuts: Vec<Option<ObjectCut>> = images.iter().map(ObjectCut::new).collect();
    let with_cut: Vec<usize> = (0..images.len()).filter(|&i| cuts[i].is_some()).collect();
    let mut rng = Rng::new(seed ^ 0xc0_9e9a_57e0);
    let mut made = Vec::new();
    for &s in &with_cut {
        for k in 0..per_image {
            // A few draws: a pose can push every label over the frame's edge.
            for _ in 0..4 {
                let d = with_cut[rng.below(with_cut.len())];
                let (src, dst) = (&images[s], &images[d]);
                let (sc, dc) = (cuts[s].as_ref().expect("filtered"), cuts[d].as_ref().expect("filtered"));
                let pose = Pose::draw(sc.centre, src.frame.image.width as f64, &mut rng);
                if let Some(c) = paste(src, sc, dst, dc, pose, format!("{}+{}#{k}", src.id, dst.id)) {
                    made.push(c);
                    break;
                }
            }
        }
    }
    let n = made.len();
    images.extend(made);
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasp_core::preprocess::CenterSource;
    use grasp_core::wrap_angle;
    use grasp_data::LoadedSample;

    const TABLE: [u8; 3] = [200, 190, 180];

    /// A 640x480 table whose depth tilts from 0.70 m at the top to 0.74 m at the bottom, with
    /// a dark 40x160 px bar 30 mm high at (x0, y0), labelled with a grasp across its middle.
    fn sample(id: &str, x0: usize, y0: usize) -> LoadedSample {
        let (w, h) = (640, 480);
        let background = RgbImage::filled(w, h, TABLE);
        let mut image = background.clone();
        let mut depth = grasp_core::DepthMap { width: w, height: h, data: (0..w * h).map(|i| 0.70 + 0.04 * (i / w) as f32 / h as f32).collect() };
        for y in y0..y0 + 40 {
            for x in x0..x0 + 160 {
                image.put(x, y, [40, 60, 50]);
                depth.data[y * w + x] -= 0.030;
            }
        }
        let label = Grasp::new(x0 as f64 + 80.0, y0 as f64 + 20.0, PI / 2.0, 20.0, 60.0).rectangle();
        LoadedSample {
            id: id.into(),
            image,
            depth: Some(depth),
            background: Some(std::sync::Arc::new(background)),
            positives: vec![label],
            negatives: vec![],
        }
    }

    fn train_image(s: &LoadedSample) -> TrainImage {
        TrainImage::new(s, CenterSource::Image, true, InputChannels::Rgd).unwrap()
    }

    #[test]
    fn a_pasted_object_keeps_its_look_height_and_labels_in_its_new_pose() {
        let (a, b) = (train_image(&sample("a", 240, 220)), train_image(&sample("b", 220, 180)));
        let (ca, cb) = (ObjectCut::new(&a).expect("a has an object"), ObjectCut::new(&b).expect("b has an object"));
        // The bar is 40x160 source px = 30x119 frame px; the cut holds it and its rim only.
        let n = ca.mask.iter().filter(|&&m| m).count();
        assert!((3500..4500).contains(&n), "{n} object pixels");
        let pose = Pose { angle: PI / 2.0, scale: 1.0, centre: Point::new(100.0, 120.0) };
        let c = paste(&a, &ca, &b, &cb, pose, "a+b".into()).expect("the label stays inside");
        // Turned a quarter: the bar now stands upright around (100, 120).
        let px = |x: usize, y: usize| c.frame.image.get(x, y);
        assert_eq!(&px(100, 120)[..2], &[40, 60], "object colour at the new centre");
        assert_eq!(&px(100, 170)[..2], &[40, 60], "along the turned bar");
        assert_eq!(&px(130, 120)[..2], &TABLE[..2], "beside it, table");
        assert_eq!(&px(150, 110)[..2], &TABLE[..2], "where b's bar was, its table");
        // 30 mm above the table, wherever it lands on b's tilted plane (levels are mm).
        let plane = cb.plane.unwrap();
        let above = f64::from(px(100, 150)[2]) - plane_at(&plane, 100.0, 150.0);
        assert!((above - 30.0).abs() <= 2.0, "height above the table {above}");
        let table = f64::from(px(180, 150)[2]) - plane_at(&plane, 180.0, 150.0);
        assert!(table.abs() <= 2.0, "table level off its plane by {table}");
        // The label turned with it: the opening axis was vertical, now horizontal.
        let (g0, g) = (a.positives[0], c.positives[0]);
        assert!(wrap_angle(g.theta - (g0.theta + PI / 2.0)).abs() < 1e-6, "{} against {}", g.theta, g0.theta);
        assert!((g.w - g0.w).abs() < 1e-6 && (g.h - g0.h).abs() < 1e-6);
        let d = pose.forward(ca.centre, Point::new(g0.x, g0.y));
        assert!((g.x - d.x).abs() < 1e-6 && (g.y - d.y).abs() < 1e-6);
        // Labels are rounded to whole pixels (as label files are): a 45x15 px grasp loses some IoU.
        assert!(c.labels.max_iou(&g) > 0.75, "the labels are the moved grasps: IoU {}", c.labels.max_iou(&g));
        assert!((c.frame.prior.center.x - 100.0).abs() < 8.0 && (c.frame.prior.center.y - 120.0).abs() < 8.0, "{:?}", c.frame.prior.center);
    }

    #[test]
    fn a_part_with_the_tables_colour_is_cut_by_its_height() {
        // A clear 40x40 px lid beside the bar's right end: table colour, 20 mm high.
        let mut s = sample("a", 240, 220);
        for y in 220..260 {
            for x in 400..440 {
                s.depth.as_mut().unwrap().data[y * 640 + x] -= 0.020;
            }
        }
        let img = train_image(&s);
        let cut = ObjectCut::new(&img).unwrap();
        let lid = img.frame.transform.to_frame(&Grasp::new(420.0, 240.0, 0.0, 1.0, 1.0));
        assert!(cut.on_object(lid.x, lid.y), "the lid is part of the object");
        let table = img.frame.transform.to_frame(&Grasp::new(420.0, 300.0, 0.0, 1.0, 1.0));
        assert!(!cut.on_object(table.x, table.y), "the table below it is not");
        let mut flat = s.clone();
        flat.depth = sample("a", 240, 220).depth;
        assert!(!ObjectCut::new(&train_image(&flat)).unwrap().on_object(lid.x, lid.y), "without its height the lid is table");
    }

    #[test]
    fn composites_are_deterministic_and_skip_images_without_a_background() {
        let make = || {
            let mut v: Vec<TrainImage> =
                [("a", 240, 220), ("b", 220, 180), ("c", 260, 200)].iter().map(|&(id, x, y)| train_image(&sample(id, x, y))).collect();
            let mut bare = sample("d", 230, 210);
            bare.background = None;
            v.push(train_image(&bare));
            v
        };
        let (mut one, mut two) = (make(), make());
        assert_eq!(add_composites(&mut one, 2, 7), 6, "two of each of the three with a background");
        add_composites(&mut two, 2, 7);
        assert_eq!(one.len(), 10);
        for (x, y) in one.iter().zip(&two) {
            assert_eq!((&x.id, &x.frame.image, &x.positives), (&y.id, &y.frame.image, &y.positives));
        }
        assert!(one[4..].iter().all(|c| !c.id.starts_with("d") && c.positives.iter().all(|g| g.inside(224.0, 224.0))));
        assert_eq!(add_composites(&mut one, 0, 7), 0, "off");
    }
}

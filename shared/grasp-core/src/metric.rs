//! The Cornell rectangle metric, computed exactly as the GG-CNN / GR-ConvNet evaluation code
//! does (their algorithm, written here): a prediction matches a label when
//! |wrap(theta_pred - theta_label)| <= 30 deg and the pixel IoU of the two rasterised polygons
//! is > 0.25 (strict). Label corners are rounded half-to-even first; a pixel (row r, column c)
//! belongs to a polygon when r, c >= 0 and the point lies inside it, on an edge or on a vertex
//! (O'Rourke's crossing test, as scikit-image's `draw.polygon` uses).

use crate::geometry::{Grasp, Rectangle, wrap_angle};

/// Angle gate of the metric: exactly 30 degrees passes.
pub const ANGLE_GATE: f64 = std::f64::consts::FRAC_PI_6;
/// The usual IoU threshold (strict).
pub const IOU_THRESHOLD: f64 = 0.25;
/// The seed paper's wording ("IoU >= 20%"), reported beside it.
pub const IOU_THRESHOLD_20: f64 = 0.20;

const VERTEX_EPS: f64 = 1e-12;

/// Point-vs-polygon test: `true` for inside, edge or vertex.
fn covers(xs: &[f64; 4], ys: &[f64; 4], x: f64, y: f64) -> bool {
    let (mut l_cross, mut r_cross) = (0u32, 0u32);
    let mut x1 = xs[3] - x;
    let mut y1 = ys[3] - y;
    for i in 0..4 {
        let x0 = xs[i] - x;
        let y0 = ys[i] - y;
        if x0.abs() < VERTEX_EPS && y0.abs() < VERTEX_EPS {
            return true;
        }
        if (y0 > 0.0) != (y1 > 0.0) && (x0 * y1 - x1 * y0) / (y1 - y0) > 0.0 {
            r_cross += 1;
        }
        if (y0 < 0.0) != (y1 < 0.0) && (x0 * y1 - x1 * y0) / (y1 - y0) < 0.0 {
            l_cross += 1;
        }
        x1 = x0;
        y1 = y0;
    }
    // Different parities: on an edge. Odd right crossings: inside.
    (r_cross & 1) != (l_cross & 1) || (r_cross & 1) == 1
}

/// A polygon prepared for rasterisation: corner coordinates and its pixel bounding box.
struct Raster {
    xs: [f64; 4],
    ys: [f64; 4],
    /// Inclusive pixel bounds (column min/max, row min/max); empty when min > max.
    c0: i64,
    c1: i64,
    r0: i64,
    r1: i64,
}

impl Raster {
    fn new(rect: &Rectangle) -> Self {
        let xs = rect.corners.map(|p| p.x);
        let ys = rect.corners.map(|p| p.y);
        let min = |v: &[f64; 4]| v.iter().copied().fold(f64::INFINITY, f64::min);
        let max = |v: &[f64; 4]| v.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        // Same bounds as scikit-image: int(max(0, min)) .. ceil(max), inclusive.
        Raster { c0: min(&xs).max(0.0) as i64, c1: max(&xs).ceil() as i64, r0: min(&ys).max(0.0) as i64, r1: max(&ys).ceil() as i64, xs, ys }
    }

    fn covers(&self, c: i64, r: i64) -> bool {
        c >= self.c0 && c <= self.c1 && r >= self.r0 && r <= self.r1 && covers(&self.xs, &self.ys, c as f64, r as f64)
    }

    fn count_in(&self, c0: i64, c1: i64, r0: i64, r1: i64, other: Option<&Raster>) -> u64 {
        let mut n = 0;
        for r in r0..=r1 {
            for c in c0..=c1 {
                if self.covers(c, r) && other.is_none_or(|o| o.covers(c, r)) {
                    n += 1;
                }
            }
        }
        n
    }

    fn area(&self) -> u64 {
        self.count_in(self.c0, self.c1, self.r0, self.r1, None)
    }
}

/// Pixel IoU of two polygons (no angle gate). 0 when either covers no pixel.
pub fn pixel_iou(a: &Rectangle, b: &Rectangle) -> f64 {
    let (ra, rb) = (Raster::new(a), Raster::new(b));
    let (area_a, area_b) = (ra.area(), rb.area());
    if area_a == 0 || area_b == 0 {
        return 0.0;
    }
    let (c0, c1) = (ra.c0.max(rb.c0), ra.c1.min(rb.c1));
    let (r0, r1) = (ra.r0.max(rb.r0), ra.r1.min(rb.r1));
    let inter = if c0 <= c1 && r0 <= r1 { ra.count_in(c0, c1, r0, r1, Some(&rb)) } else { 0 };
    inter as f64 / (area_a + area_b - inter) as f64
}

/// Absolute wrapped angle difference between two rectangles' opening axes, radians.
pub fn angle_error(pred: &Rectangle, label: &Rectangle) -> f64 {
    wrap_angle(pred.angle() - label.angle()).abs()
}

/// GR-ConvNet's `GraspRectangle.iou`: 0 when the angle gate fails, else the pixel IoU.
/// `label` must already be rounded (see [`Labels`]).
pub fn gated_iou(pred: &Rectangle, label: &Rectangle) -> f64 {
    if angle_error(pred, label) > ANGLE_GATE { 0.0 } else { pixel_iou(pred, label) }
}

/// Positive labels of one image, rounded half-to-even once.
#[derive(Debug, Clone)]
pub struct Labels {
    rounded: Vec<Rectangle>,
}

impl Labels {
    pub fn new(positives: &[Rectangle]) -> Self {
        Self { rounded: positives.iter().map(Rectangle::rounded).collect() }
    }

    pub fn rectangles(&self) -> &[Rectangle] {
        &self.rounded
    }

    /// Best gated IoU of a predicted grasp over all labels (`GraspRectangle.max_iou`).
    pub fn max_iou(&self, pred: &Grasp) -> f64 {
        let p = pred.rectangle();
        self.rounded.iter().map(|l| gated_iou(&p, l)).fold(0.0, f64::max)
    }

    /// Smallest angle error (degrees) of a prediction over all labels.
    pub fn min_angle_err_deg(&self, pred: &Grasp) -> f64 {
        let p = pred.rectangle();
        self.rounded.iter().map(|l| angle_error(&p, l).to_degrees()).fold(f64::INFINITY, f64::min)
    }
}

/// The verdict on one image's ranked predictions (best first).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ImageVerdict {
    /// The first prediction matches (IoU > 0.25).
    pub top1: bool,
    /// Any of the first k predictions matches (IoU > 0.25).
    pub topk: bool,
    /// The first prediction matches at IoU > 0.20.
    pub top1_iou20: bool,
    /// Any of the first k matches at IoU > 0.20.
    pub topk_iou20: bool,
    /// Best gated IoU over the first k predictions.
    pub best_iou: f64,
    /// Angle error (degrees) of the top-1 prediction to its nearest label; NaN with no prediction.
    pub best_angle_err_deg: f64,
    /// Gated IoU of each of the first k predictions.
    pub ious: Vec<f64>,
}

/// Judges the first `k` of `predictions` (best first) against the image's labels.
pub fn judge(predictions: &[Grasp], labels: &Labels, k: usize) -> ImageVerdict {
    let ious: Vec<f64> = predictions.iter().take(k.max(1)).map(|g| labels.max_iou(g)).collect();
    let first = ious.first().copied().unwrap_or(0.0);
    ImageVerdict {
        top1: first > IOU_THRESHOLD,
        topk: ious.iter().any(|&v| v > IOU_THRESHOLD),
        top1_iou20: first > IOU_THRESHOLD_20,
        topk_iou20: ious.iter().any(|&v| v > IOU_THRESHOLD_20),
        best_iou: ious.iter().copied().fold(0.0, f64::max),
        best_angle_err_deg: predictions.first().map_or(f64::NAN, |g| labels.min_angle_err_deg(g)),
        ious,
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Point;

    fn axis_rect(c0: f64, r0: f64, c1: f64, r1: f64) -> Rectangle {
        // Opening axis along +column.
        Rectangle { corners: [Point::new(c0, r0), Point::new(c1, r0), Point::new(c1, r1), Point::new(c0, r1)] }
    }

    #[test]
    fn boundary_pixels_count_as_inside() {
        // Columns 0..=9, rows 0..=4 inclusive: 10 x 5 = 50 pixels, edges included.
        let r = axis_rect(0.0, 0.0, 9.0, 4.0);
        let ra = Raster::new(&r);
        assert_eq!(ra.area(), 50);
        assert!(ra.covers(0, 0) && ra.covers(9, 4) && ra.covers(5, 0) && ra.covers(9, 2));
        assert!(!ra.covers(10, 2) && !ra.covers(5, 5));
    }

    #[test]
    fn negative_pixels_are_dropped() {
        let r = axis_rect(-5.0, -5.0, 4.0, 4.0);
        assert_eq!(Raster::new(&r).area(), 25); // only rows/columns 0..=4
        let off = axis_rect(-9.0, -9.0, -2.0, -2.0);
        assert_eq!(pixel_iou(&off, &off), 0.0, "a polygon with no pixel has IoU 0");
    }

    #[test]
    fn hand_worked_iou() {
        // A: cols 0..=9, rows 0..=9 (100 px). B: cols 5..=14 (100 px). Overlap cols 5..=9: 50.
        let a = axis_rect(0.0, 0.0, 9.0, 9.0);
        let b = axis_rect(5.0, 0.0, 14.0, 9.0);
        assert!((pixel_iou(&a, &b) - 50.0 / 150.0).abs() < 1e-12);
        assert!((pixel_iou(&a, &a) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn iou_at_just_above_and_just_below_a_quarter() {
        // Label: columns 0..=9, rows 0..=9 (100 px). Predictions are axis-aligned boxes whose
        // corners sit on integer pixels, so every count below is exact.
        let labels = Labels::new(&[axis_rect(0.0, 0.0, 9.0, 9.0)]);
        let boxed = |c0: f64, c1: f64, r0: f64, r1: f64| Grasp::new((c0 + c1) / 2.0, (r0 + r1) / 2.0, 0.0, r1 - r0, c1 - c0);
        // Columns 6..=15, rows 0..=9: overlap 40, union 160 -> exactly 0.25 -> no match (strict).
        let exact = boxed(6.0, 15.0, 0.0, 9.0);
        assert_eq!(labels.max_iou(&exact), 0.25);
        assert!(!judge(&[exact], &labels, 1).top1);
        assert!(judge(&[exact], &labels, 1).top1_iou20);
        // Columns 6..=14: overlap 40, union 150 -> 0.2667 -> match.
        let above = boxed(6.0, 14.0, 0.0, 9.0);
        assert!((labels.max_iou(&above) - 40.0 / 150.0).abs() < 1e-12);
        assert!(judge(&[above], &labels, 1).top1);
        // Columns 6..=15, rows 0..=10: overlap 40, union 170 -> 0.2353 -> no match.
        let below = boxed(6.0, 15.0, 0.0, 10.0);
        assert!((labels.max_iou(&below) - 40.0 / 170.0).abs() < 1e-12);
        assert!(!judge(&[below], &labels, 1).top1);
    }

    #[test]
    fn angle_gate_exactly_thirty_degrees_passes() {
        let label = Grasp::new(100.0, 100.0, 0.0, 20.0, 60.0);
        let labels = Labels { rounded: vec![label.rectangle()] };
        let at = |deg: f64| Grasp::new(100.0, 100.0, deg.to_radians(), 20.0, 60.0);
        // The prediction's angle is recomputed from its corners, as the reference does; build
        // the 30-degree case so that recomputation is exact to the last bit.
        let thirty = at(30.0);
        let err = angle_error(&thirty.rectangle(), &labels.rounded[0]);
        assert!(err <= ANGLE_GATE, "{} vs {}", err, ANGLE_GATE);
        assert!(labels.max_iou(&thirty) > 0.0);
        assert_eq!(labels.max_iou(&at(30.5)), 0.0);
        assert_eq!(labels.max_iou(&at(-30.5)), 0.0);
        assert!(labels.max_iou(&at(-29.5)) > 0.0);
    }

    #[test]
    fn angle_wraps_around_ninety_degrees() {
        // Label at +89 deg and prediction at -89 deg differ by 2 deg after the wrap.
        let label = Grasp::new(100.0, 100.0, 89f64.to_radians(), 20.0, 60.0);
        let labels = Labels { rounded: vec![label.rectangle()] };
        let pred = Grasp::new(100.0, 100.0, (-89f64).to_radians(), 20.0, 60.0);
        assert!((labels.min_angle_err_deg(&pred) - 2.0).abs() < 1e-9);
        assert!(labels.max_iou(&pred) > 0.8);
        // A label whose corners are listed 180 deg around is the same rectangle.
        let mut flipped = label.rectangle();
        flipped.corners.rotate_left(2);
        assert!(angle_error(&flipped, &label.rectangle()) < 1e-9);
    }

    #[test]
    fn judge_top1_vs_topk() {
        let label = Grasp::new(50.0, 50.0, 0.0, 10.0, 30.0);
        let labels = Labels::new(&[label.rectangle()]);
        let miss = Grasp::new(150.0, 150.0, 0.0, 10.0, 30.0);
        let v = judge(&[miss, label], &labels, 5);
        assert!(!v.top1 && v.topk && v.best_iou > 0.9);
        assert_eq!(v.ious.len(), 2);
        let none = judge(&[], &labels, 5);
        assert!(!none.top1 && !none.topk && none.best_angle_err_deg.is_nan());
    }
}

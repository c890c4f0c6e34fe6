//! The 5-D grasp (x, y, theta, h, w) and the 4-corner Cornell rectangle.
//!
//! Conventions (pinned so numbers compare with the GG-CNN / GR-ConvNet evaluation code):
//! x = column, y = row (pixels, rows point down); theta in radians, wrapped to [-pi/2, pi/2),
//! measured from the +column axis, positive = counter-clockwise as displayed, i.e.
//! theta = atan2(-drow, dcol) of the opening axis corner0 -> corner1; w = gripper opening
//! (along theta), h = jaw size (across it).

use std::f64::consts::{FRAC_PI_2, PI};

/// Wraps an angle to [-pi/2, pi/2) with a floor-mod, as `((a + pi/2) mod pi) - pi/2` in numpy.
pub fn wrap_angle(a: f64) -> f64 {
    (a + FRAC_PI_2).rem_euclid(PI) - FRAC_PI_2
}

/// A pixel position: `x` = column, `y` = row.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Point {
    pub x: f64,
    pub y: f64,
}

impl Point {
    pub const fn new(x: f64, y: f64) -> Self {
        Self { x, y }
    }
    fn dist(self, o: Point) -> f64 {
        (self.x - o.x).hypot(self.y - o.y)
    }
}

/// A grasp rectangle in centre form.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Grasp {
    pub x: f64,
    pub y: f64,
    pub theta: f64,
    pub h: f64,
    pub w: f64,
}

impl Grasp {
    pub const fn new(x: f64, y: f64, theta: f64, h: f64, w: f64) -> Self {
        Self { x, y, theta, h, w }
    }

    /// Unit vector of the opening axis in (column, row) pixel space.
    pub fn opening_axis(&self) -> (f64, f64) {
        (self.theta.cos(), -self.theta.sin())
    }

    /// The four corners in Cornell order: corner0 -> corner1 is the opening axis, corner1 ->
    /// corner2 the jaw axis (same construction as GR-ConvNet's `Grasp.as_gr`).
    pub fn corners(&self) -> [Point; 4] {
        let (xo, yo) = (self.theta.cos(), self.theta.sin());
        let (hw, hh) = (self.w / 2.0, self.h / 2.0);
        let (y1, x1) = (self.y + hw * yo, self.x - hw * xo);
        let (y2, x2) = (self.y - hw * yo, self.x + hw * xo);
        [
            Point::new(x1 - hh * yo, y1 - hh * xo),
            Point::new(x2 - hh * yo, y2 - hh * xo),
            Point::new(x2 + hh * yo, y2 + hh * xo),
            Point::new(x1 + hh * yo, y1 + hh * xo),
        ]
    }

    /// The rectangle of this grasp.
    pub fn rectangle(&self) -> Rectangle {
        Rectangle { corners: self.corners() }
    }

    /// Maps the grasp through `p' = p * scale + offset` (uniform scale: theta is unchanged).
    pub fn scaled(&self, scale: f64, offset: Point) -> Grasp {
        Grasp { x: self.x * scale + offset.x, y: self.y * scale + offset.y, theta: self.theta, h: self.h * scale, w: self.w * scale }
    }

    /// Whether every corner lies inside `[0, width) x [0, height)`.
    pub fn inside(&self, width: f64, height: f64) -> bool {
        self.corners().iter().all(|p| p.x >= 0.0 && p.y >= 0.0 && p.x < width && p.y < height)
    }
}

/// A grasp rectangle as four corners (Cornell file form).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rectangle {
    pub corners: [Point; 4],
}

impl Rectangle {
    /// Angle of the opening axis corner0 -> corner1, wrapped (GR-ConvNet `GraspRectangle.angle`).
    pub fn angle(&self) -> f64 {
        let [p0, p1, ..] = self.corners;
        wrap_angle((-(p1.y - p0.y)).atan2(p1.x - p0.x))
    }

    /// Centre as the mean of the corners.
    pub fn center(&self) -> Point {
        let (sx, sy) = self.corners.iter().fold((0.0, 0.0), |(a, b), p| (a + p.x, b + p.y));
        Point::new(sx / 4.0, sy / 4.0)
    }

    /// The centre form: w = |corner0 corner1|, h = |corner1 corner2|.
    pub fn to_grasp(&self) -> Grasp {
        let [p0, p1, p2, _] = self.corners;
        let c = self.center();
        Grasp { x: c.x, y: c.y, theta: self.angle(), w: p0.dist(p1), h: p1.dist(p2) }
    }

    /// Corners rounded half-to-even to integers, as numpy/Python `round` does for label files.
    pub fn rounded(&self) -> Rectangle {
        let r = |p: &Point| Point::new(p.x.round_ties_even(), p.y.round_ties_even());
        Rectangle { corners: [r(&self.corners[0]), r(&self.corners[1]), r(&self.corners[2]), r(&self.corners[3])] }
    }

    /// Maps every corner through `p' = p * scale + offset`.
    pub fn scaled(&self, scale: f64, offset: Point) -> Rectangle {
        let m = |p: &Point| Point::new(p.x * scale + offset.x, p.y * scale + offset.y);
        Rectangle { corners: [m(&self.corners[0]), m(&self.corners[1]), m(&self.corners[2]), m(&self.corners[3])] }
    }
}

/// Maps prepared-frame pixels to original pixels: `orig = origin + frame * scale`.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CropTransform {
    pub origin: Point,
    pub scale: f64,
}

impl CropTransform {
    pub fn to_original(&self, g: &Grasp) -> Grasp {
        g.scaled(self.scale, self.origin)
    }

    pub fn to_frame(&self, g: &Grasp) -> Grasp {
        g.scaled(1.0 / self.scale, Point::new(-self.origin.x / self.scale, -self.origin.y / self.scale))
    }

    pub fn rect_to_frame(&self, r: &Rectangle) -> Rectangle {
        r.scaled(1.0 / self.scale, Point::new(-self.origin.x / self.scale, -self.origin.y / self.scale))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn wrap_is_floor_mod_into_half_open_range() {
        assert!((wrap_angle(FRAC_PI_2) + FRAC_PI_2).abs() < 1e-12, "+pi/2 maps to -pi/2");
        assert!((wrap_angle(-FRAC_PI_2) + FRAC_PI_2).abs() < 1e-12);
        assert!((wrap_angle(PI) - 0.0).abs() < 1e-12);
        assert!((wrap_angle(0.1 + PI) - 0.1).abs() < 1e-12);
        assert!((wrap_angle(-0.1 - PI) + 0.1).abs() < 1e-12);
        let near = FRAC_PI_2 - 1e-3;
        assert!((wrap_angle(near) - near).abs() < 1e-12);
        assert!((wrap_angle(-near - 2e-3) - (FRAC_PI_2 - 1e-3)).abs() < 1e-9);
    }

    #[test]
    fn corners_round_trip_through_rectangle() {
        for &theta in &[0.0, 0.3, -1.2, 1.5, -FRAC_PI_2] {
            let g = Grasp::new(100.0, 80.0, theta, 20.0, 50.0);
            let back = g.rectangle().to_grasp();
            assert!((back.x - g.x).abs() < 1e-9 && (back.y - g.y).abs() < 1e-9);
            assert!((wrap_angle(back.theta - g.theta)).abs() < 1e-9, "theta {theta} -> {}", back.theta);
            assert!((back.w - 50.0).abs() < 1e-9 && (back.h - 20.0).abs() < 1e-9);
        }
    }

    #[test]
    fn theta_positive_is_counter_clockwise_as_displayed() {
        // Opening axis pointing up-right on screen (row decreases as column increases).
        let r = Rectangle { corners: [Point::new(0.0, 10.0), Point::new(10.0, 0.0), Point::new(15.0, 5.0), Point::new(5.0, 15.0)] };
        assert!((r.angle() - std::f64::consts::FRAC_PI_4).abs() < 1e-12);
        let g = Grasp::new(0.0, 0.0, std::f64::consts::FRAC_PI_4, 2.0, 10.0);
        let c = g.corners();
        assert!(c[1].x > c[0].x && c[1].y < c[0].y);
    }

    #[test]
    fn rounding_is_half_to_even() {
        let r = Rectangle { corners: [Point::new(0.5, 1.5), Point::new(2.5, -0.5), Point::new(2.4, 2.6), Point::new(-1.5, 3.5)] }.rounded();
        let got: Vec<(f64, f64)> = r.corners.iter().map(|p| (p.x, p.y)).collect();
        assert_eq!(got, vec![(0.0, 2.0), (2.0, -0.0), (2.0, 3.0), (-2.0, 4.0)]);
    }
}

//! Annotated images: grasp rectangles drawn onto the original image.

use grasp_core::{Rectangle, RgbImage};

pub const PREDICTED: [u8; 3] = [230, 30, 30];
pub const PREDICTED_OTHER: [u8; 3] = [250, 160, 40];
pub const OPENING: [u8; 3] = [30, 90, 240];
pub const LABEL: [u8; 3] = [20, 170, 60];

fn plot(img: &mut RgbImage, x: i64, y: i64, c: [u8; 3], thick: i64) {
    for dy in 0..thick {
        for dx in 0..thick {
            let (px, py) = (x + dx, y + dy);
            if px >= 0 && py >= 0 && (px as usize) < img.width && (py as usize) < img.height {
                img.put(px as usize, py as usize, c);
            }
        }
    }
}

/// Bresenham line.
pub fn line(img: &mut RgbImage, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: [u8; 3], thick: i64) {
    let (mut x, mut y) = (x0.round() as i64, y0.round() as i64);
    let (xe, ye) = (x1.round() as i64, y1.round() as i64);
    let (dx, dy) = ((xe - x).abs(), -(ye - y).abs());
    let (sx, sy) = (if x < xe { 1 } else { -1 }, if y < ye { 1 } else { -1 });
    let mut err = dx + dy;
    loop {
        plot(img, x, y, c, thick);
        if x == xe && y == ye {
            break;
        }
        let e2 = 2 * err;
        if e2 >= dy {
            err += dy;
            x += sx;
        }
        if e2 <= dx {
            err += dx;
            y += sy;
        }
    }
}

/// Draws a rectangle: the jaw sides (corner1-2, corner3-0) in `jaw`, the opening sides in blue.
pub fn rectangle(img: &mut RgbImage, r: &Rectangle, jaw: [u8; 3], thick: i64) {
    let p: Vec<(f64, f64)> = r.corners.iter().map(|c| (c.x, c.y)).collect();
    line(img, p[0], p[1], OPENING, 1);
    line(img, p[2], p[3], OPENING, 1);
    line(img, p[1], p[2], jaw, thick);
    line(img, p[3], p[0], jaw, thick);
}

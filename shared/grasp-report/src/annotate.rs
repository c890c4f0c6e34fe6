//! Images annotated with labels and predictions, zoomed to the object: a Cornell grasp is about
//! 20 pixels of a 640 x 480 frame, too small to judge at full view.

use crate::draw;
use crate::plot::err;
use grasp_core::{Rectangle, RgbImage};
use plotters::prelude::*;

/// Caption strip above a tile, legend strip below an annotated image, in pixels.
const CAPTION: usize = 24;
const LEGEND: usize = 28;

/// The square region (x0, y0, side) around every corner of `rects`, with a margin of half the
/// box (at least 40 px of context), kept inside a `w` x `h` image where it fits.
pub fn focus(w: usize, h: usize, rects: &[&Rectangle]) -> (f64, f64, f64) {
    let corners = rects.iter().flat_map(|r| r.corners.iter());
    let (mut x0, mut y0, mut x1, mut y1) = (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY);
    for c in corners {
        (x0, y0, x1, y1) = (x0.min(c.x), y0.min(c.y), x1.max(c.x), y1.max(c.y));
    }
    if !x0.is_finite() {
        let side = w.min(h) as f64;
        return ((w as f64 - side) / 2.0, (h as f64 - side) / 2.0, side);
    }
    let side = ((x1 - x0).max(y1 - y0) * 1.5).max((x1 - x0).max(y1 - y0) + 80.0).min(w.max(h) as f64);
    let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
    let place = |c: f64, extent: usize| {
        let lo = c - side / 2.0;
        if side >= extent as f64 { lo } else { lo.clamp(0.0, extent as f64 - side) }
    };
    (place(cx, w), place(cy, h), side)
}

/// The region of `img` scaled to `size` x `size`, labels (green) and predictions (best first:
/// red, then orange) drawn on it, gripper-opening sides in blue.
pub fn zoomed(img: &RgbImage, labels: &[Rectangle], predictions: &[Rectangle], size: usize) -> RgbImage {
    let all: Vec<&Rectangle> = labels.iter().chain(predictions).collect();
    let (x0, y0, side) = focus(img.width, img.height, &all);
    let s = side / size as f64;
    let mut out = RgbImage::new(size, size);
    for ty in 0..size {
        for tx in 0..size {
            let (sx, sy) = (x0 + (tx as f64 + 0.5) * s - 0.5, y0 + (ty as f64 + 0.5) * s - 0.5);
            let inside = sx >= -0.5 && sy >= -0.5 && sx <= img.width as f64 - 0.5 && sy <= img.height as f64 - 0.5;
            let px = if inside { img.bilinear(sx, sy).map(|v| v.round().clamp(0.0, 255.0) as u8) } else { [40, 40, 40] };
            out.put(tx, ty, px);
        }
    }
    let to_tile = |r: &Rectangle| {
        let mut t = *r;
        for c in t.corners.iter_mut() {
            c.x = (c.x - x0) / s;
            c.y = (c.y - y0) / s;
        }
        t
    };
    for r in labels {
        draw::rectangle(&mut out, &to_tile(r), draw::LABEL, 2);
    }
    for (i, r) in predictions.iter().enumerate().rev() {
        let (colour, thick) = if i == 0 { (draw::PREDICTED, 3) } else { (draw::PREDICTED_OTHER, 2) };
        draw::rectangle(&mut out, &to_tile(r), colour, thick);
    }
    out
}

/// Draws on an existing image with plotters (text, legends).
fn overlay(img: &mut RgbImage, f: impl FnOnce(&DrawingArea<BitMapBackend, plotters::coord::Shift>) -> Result<(), String>) -> Result<(), String> {
    crate::font::ensure()?;
    let (w, h) = (img.width as u32, img.height as u32);
    let root = BitMapBackend::with_buffer(&mut img.data, (w, h)).into_drawing_area();
    f(&root)?;
    root.present().map_err(err)
}

fn blit(dst: &mut RgbImage, src: &RgbImage, x: usize, y: usize) {
    for sy in 0..src.height {
        for sx in 0..src.width {
            if x + sx < dst.width && y + sy < dst.height {
                dst.put(x + sx, y + sy, src.get(sx, sy));
            }
        }
    }
}

/// The colour key, drawn from (x, y).
fn legend(area: &DrawingArea<BitMapBackend, plotters::coord::Shift>, x: i32, y: i32) -> Result<(), String> {
    let keys = [
        (draw::LABEL, "label"),
        (draw::PREDICTED, "top-1 prediction"),
        (draw::PREDICTED_OTHER, "other predictions"),
        (draw::OPENING, "opening sides"),
    ];
    let mut at = x;
    for (c, text) in keys {
        let col = RGBColor(c[0], c[1], c[2]);
        area.draw(&PathElement::new(vec![(at, y + 9), (at + 22, y + 9)], col.stroke_width(3))).map_err(err)?;
        area.draw(&Text::new(text, (at + 28, y + 1), ("sans-serif", 14))).map_err(err)?;
        at += 40 + 7 * text.len() as i32;
    }
    Ok(())
}

/// One image, zoomed and annotated, with a caption above and the colour key below (what
/// `grasp eval --annotate` writes).
pub fn annotated(img: &RgbImage, labels: &[Rectangle], predictions: &[Rectangle], caption: &str, size: usize) -> Result<RgbImage, String> {
    let tile = zoomed(img, labels, predictions, size);
    let width = size.max(540);
    let mut out = RgbImage::filled(width, CAPTION + size + LEGEND, [255, 255, 255]);
    blit(&mut out, &tile, (width - size) / 2, CAPTION);
    overlay(&mut out, |a| {
        a.draw(&Text::new(caption.to_string(), (6, 4), ("sans-serif", 15))).map_err(err)?;
        legend(a, 6, (CAPTION + size + 5) as i32)
    })?;
    Ok(out)
}

/// One tile of a contact sheet: a zoomed image and its caption.
pub struct Tile {
    pub image: RgbImage,
    pub caption: String,
}

/// Tiles in a grid of `cols` columns, a title above and the colour key below.
pub fn contact_sheet(title: &str, tiles: &[Tile], cols: usize) -> Result<RgbImage, String> {
    let cols = cols.clamp(1, tiles.len().max(1));
    let rows = tiles.len().div_ceil(cols).max(1);
    let size = tiles.first().map_or(200, |t| t.image.width);
    let (gap, head) = (8, 34);
    let width = (cols * (size + gap) + gap).max(560);
    let height = head + rows * (CAPTION + size + gap) + LEGEND + gap;
    let mut out = RgbImage::filled(width, height, [255, 255, 255]);
    for (k, t) in tiles.iter().enumerate() {
        let (c, r) = (k % cols, k / cols);
        blit(&mut out, &t.image, gap + c * (size + gap), head + r * (CAPTION + size + gap) + CAPTION);
    }
    overlay(&mut out, |a| {
        a.draw(&Text::new(title.to_string(), (gap as i32, 8), ("sans-serif", 18))).map_err(err)?;
        for (k, t) in tiles.iter().enumerate() {
            let (c, r) = (k % cols, k / cols);
            let (x, y) = (gap + c * (size + gap), head + r * (CAPTION + size + gap) + 4);
            a.draw(&Text::new(t.caption.clone(), (x as i32, y as i32), ("sans-serif", 13))).map_err(err)?;
        }
        legend(a, gap as i32, (height - LEGEND) as i32)
    })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use grasp_core::Grasp;

    #[test]
    fn focus_frames_the_rectangles_with_context() {
        let r = Grasp { x: 320.0, y: 240.0, theta: 0.0, h: 20.0, w: 40.0 }.rectangle();
        let (x0, y0, side) = focus(640, 480, &[&r]);
        assert!((120.0..200.0).contains(&side), "{side}");
        assert!(x0 < 300.0 && x0 + side > 340.0 && y0 < 230.0 && y0 + side > 250.0);
        // Near a border the square stays inside the image.
        let r = Grasp { x: 5.0, y: 5.0, theta: 0.0, h: 20.0, w: 40.0 }.rectangle();
        let (x0, y0, _) = focus(640, 480, &[&r]);
        assert_eq!((x0, y0), (0.0, 0.0));
    }

    #[test]
    fn zoomed_draws_the_prediction_in_red() {
        let img = RgbImage::filled(640, 480, [128, 128, 128]);
        let r = Grasp { x: 320.0, y: 240.0, theta: 0.3, h: 20.0, w: 40.0 }.rectangle();
        let z = zoomed(&img, &[], &[r], 200);
        assert_eq!((z.width, z.height), (200, 200));
        assert!(z.data.chunks(3).any(|p| p == draw::PREDICTED), "no red pixel");
    }
}

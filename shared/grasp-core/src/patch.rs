//! The scorer's input, exactly per the paper: the candidate rectangle is cut out and rotated
//! so that its long axis is horizontal, the rows above and below it are zero-filled so that the
//! aspect ratio is kept (the rectangle sits in an L x L square, L = its long side), and the
//! square is scaled to 24 x 24.

use crate::depth::InputChannels;
use crate::geometry::Grasp;
use crate::image::RgbImage;
use rayon::prelude::*;

/// Side of a patch.
pub const PATCH: usize = 24;
/// f32 values per patch (24 x 24 x 3, row-major with interleaved R, G, B: the layout of the
/// image itself, which the CNN reads as a channels-last tensor, its fastest path on CPU).
pub const PATCH_LEN: usize = 3 * PATCH * PATCH;

/// The long axis (unit vector in column/row space) and the long and short side of a grasp.
fn long_axis(g: &Grasp) -> ((f64, f64), f64, f64) {
    let (c, s) = (g.theta.cos(), g.theta.sin());
    if g.w >= g.h { ((c, -s), g.w, g.h) } else { ((s, c), g.h, g.w) }
}

/// Cuts one patch into `out` (length [`PATCH_LEN`], HWC, values in [0, 1]). Output column u
/// runs along the long axis, row v across it (the perpendicular rotated +90 deg on screen,
/// so theta = 0 gives the unrotated image); each output pixel samples the frame bilinearly at
/// its centre.
pub fn cut_patch(frame: &RgbImage, g: &Grasp, out: &mut [f32]) {
    let (axis, long, short) = long_axis(g);
    cut_view(frame, g, axis, long, short / 2.0, out);
}

/// The square of side `side` around the rectangle, on its long `axis` (from [`long_axis`],
/// computed once per rectangle by the caller), sampled 24 x 24; rows farther than `half_keep`
/// from the long axis are zero. A patch is `side` = the long side and `half_keep` = half the
/// short side; the context view ([`CONTEXT_SCALE`]) keeps every row.
fn cut_view(frame: &RgbImage, g: &Grasp, (ex, ey): (f64, f64), side: f64, half_keep: f64, out: &mut [f32]) {
    assert_eq!(out.len(), PATCH_LEN, "patch buffer must hold 3 x 24 x 24 values");
    let (px, py) = (-ey, ex);
    let step = side / PATCH as f64;
    let offset = |i: usize| (i as f64 + 0.5) * step - side / 2.0;
    // Every tap of every sample inside the frame (the usual case): no bounds checks per tap.
    // The sample grid is affine, so its extremes are at its corners.
    let (lo, hi) = (offset(0), offset(PATCH - 1));
    let corners = [(lo, lo), (lo, hi), (hi, lo), (hi, hi)].map(|(a, b)| (g.x + a * ex + b * px, g.y + a * ey + b * py));
    let inside = corners.iter().all(|&(x, y)| x >= 0.0 && y >= 0.0 && x.floor() + 1.0 < frame.width as f64 && y.floor() + 1.0 < frame.height as f64);
    // The along-axis half of each sample's position, once per patch rather than per row:
    // `g.x + a * ex + b * px` evaluates as `(g.x + a * ex) + b * px`, so the sums are the same.
    let along: [(f64, f64); PATCH] = std::array::from_fn(|u| {
        let a = offset(u);
        (g.x + a * ex, g.y + a * ey)
    });
    for v in 0..PATCH {
        let b = offset(v);
        let row = &mut out[v * PATCH * 3..(v + 1) * PATCH * 3];
        if b.abs() > half_keep {
            row.fill(0.0);
            continue;
        }
        let (bx, by) = (b * px, b * py);
        for (u, &(ax, ay)) in along.iter().enumerate() {
            let (x, y) = (ax + bx, ay + by);
            let rgb = if inside { bilinear_inside(frame, x, y) } else { frame.bilinear(x, y) };
            let o = &mut row[u * 3..u * 3 + 3];
            for c in 0..3 {
                o[c] = rgb[c] * TO_UNIT;
            }
        }
    }
}

/// Side of the context view ([`InputChannels::RgdContext`]) in units of the rectangle's long
/// side: twice it, so that the view reaches half a rectangle past each jaw and each end of
/// the opening, where the object ends or goes on.
pub const CONTEXT_SCALE: f64 = 2.0;

/// f32 values of one patch as a model with `input` reads it: [`PATCH_LEN`], or twice that
/// with the context view.
pub const fn patch_len(input: InputChannels) -> usize {
    input.channels() * PATCH * PATCH
}

/// [`cut_patch`] as a model with `input` reads it (`out`: [`patch_len`] values): RG-D
/// per-patch models see the depth channel relative to the patch (see [`InputChannels::Rgd`]);
/// `rgd-context` adds, pixel by pixel, the three channels of the context view, its depth
/// relative to the same mean as the patch's.
pub fn cut_patch_as(input: InputChannels, frame: &RgbImage, g: &Grasp, out: &mut [f32]) {
    match input {
        InputChannels::Rgb | InputChannels::RgdFrame => cut_patch(frame, g, out),
        InputChannels::Rgd => {
            let (axis, long, short) = long_axis(g);
            cut_view(frame, g, axis, long, short / 2.0, out);
            relative_depth(long, short, out);
        }
        InputChannels::RgdContext => {
            assert_eq!(out.len(), 2 * PATCH_LEN, "an rgd-context patch holds 6 x 24 x 24 values");
            let (mut near, mut wide) = ([0f32; PATCH_LEN], [0f32; PATCH_LEN]);
            let (axis, long, short) = long_axis(g);
            cut_view(frame, g, axis, long, short / 2.0, &mut near);
            cut_view(frame, g, axis, CONTEXT_SCALE * long, f64::INFINITY, &mut wide);
            if let Some(mean) = relative_depth(long, short, &mut near) {
                for px in wide.chunks_exact_mut(3) {
                    px[2] = relative(px[2], mean);
                }
            }
            for (o, (a, b)) in out.chunks_exact_mut(6).zip(near.chunks_exact(3).zip(wide.chunks_exact(3))) {
                o[..3].copy_from_slice(a);
                o[3..].copy_from_slice(b);
            }
        }
    }
}

/// Gain of per-patch depth: one frame level (1 mm) is 4/255 of the unit range, so a few
/// centimetres of relief span it.
const RELATIVE_DEPTH_GAIN: f32 = 4.0;

/// A depth value as its offset from `mean`, scaled, around 0.5.
fn relative(d: f32, mean: f32) -> f32 {
    (d - mean) * RELATIVE_DEPTH_GAIN + 0.5
}

/// The depth channel of the rows inside the jaw (of a rectangle with sides `long` and
/// `short`), as offsets from their mean around 0.5; the zero-filled rows outside stay zero.
/// Returns the mean (none for a patch without such rows).
fn relative_depth(long: f64, short: f64, out: &mut [f32]) -> Option<f32> {
    let step = long / PATCH as f64;
    let inside = |v: &usize| ((*v as f64 + 0.5) * step - long / 2.0).abs() <= short / 2.0;
    let (mut sum, mut n) = (0f32, 0usize);
    for v in (0..PATCH).filter(inside) {
        for u in 0..PATCH {
            sum += out[(v * PATCH + u) * 3 + 2];
            n += 1;
        }
    }
    if n == 0 {
        return None;
    }
    let mean = sum / n as f32;
    for v in (0..PATCH).filter(inside) {
        for u in 0..PATCH {
            let d = &mut out[(v * PATCH + u) * 3 + 2];
            *d = relative(*d, mean);
        }
    }
    Some(mean)
}

/// Pixel value to [0, 1]: a multiply, not a division (three divisions per sample were a
/// fifth of the cutting time).
const TO_UNIT: f32 = 1.0 / 255.0;

/// [`RgbImage::bilinear`] for a point whose four taps are all inside the image: the same
/// weights and the same order of sums (so the same values), without the per-tap checks and
/// branches (a zero-weight tap adds +0.0, which changes no sum of non-negative terms).
#[inline(always)]
fn bilinear_inside(img: &RgbImage, x: f64, y: f64) -> [f32; 3] {
    // x, y >= 0 here, so truncation is the floor: one instruction, where `floor` is a libm
    // call on baseline x86-64 and `as` a saturating conversion with NaN checks.
    debug_assert!(x >= 0.0 && y >= 0.0 && x < img.width as f64 && y < img.height as f64);
    // SAFETY: the caller checked that x and y are finite and within [0, width) x [0, height).
    let (xi, yi): (i32, i32) = unsafe { (x.to_int_unchecked(), y.to_int_unchecked()) };
    let (fx, fy) = ((x - f64::from(xi)) as f32, (y - f64::from(yi)) as f32);
    let i = (yi as usize * img.width + xi as usize) * 3;
    let row = img.width * 3;
    let w = [(1.0 - fx) * (1.0 - fy), fx * (1.0 - fy), (1.0 - fx) * fy, fx * fy];
    #[cfg(target_arch = "x86_64")]
    if i + row + 8 <= img.data.len() {
        // SAFETY: the two 8-byte loads end at i + row + 8 <= len (checked above).
        return unsafe { taps_sse2(img.data.as_ptr().add(i), row, w) };
    }
    let (t, b) = (&img.data[i..i + 6], &img.data[i + row..i + row + 6]);
    let f = |v: u8| f32::from(v);
    [
        w[0] * f(t[0]) + w[1] * f(t[3]) + w[2] * f(b[0]) + w[3] * f(b[3]),
        w[0] * f(t[1]) + w[1] * f(t[4]) + w[2] * f(b[1]) + w[3] * f(b[4]),
        w[0] * f(t[2]) + w[1] * f(t[5]) + w[2] * f(b[2]) + w[3] * f(b[5]),
    ]
}

/// The four taps' weighted sum, R, G and B at once in SSE2 lanes (baseline on x86-64): the
/// same products and the same order of sums per channel as the scalar code. A patch has
/// ~300-500 samples, and this is most of the cutting time.
///
/// # Safety
/// `p` and `p + row` must each have 8 readable bytes.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn taps_sse2(p: *const u8, row: usize, w: [f32; 4]) -> [f32; 3] {
    use std::arch::x86_64::*;
    // SAFETY (whole body): the caller guarantees both unaligned 8-byte loads are in bounds;
    // everything else is register arithmetic.
    unsafe {
        let zero = _mm_setzero_si128();
        // 8 bytes -> lanes (b0, b1, b2, b3) as f32: pixel at `p` in lanes 0-2.
        let px = |bytes: __m128i| _mm_cvtepi32_ps(_mm_unpacklo_epi16(_mm_unpacklo_epi8(bytes, zero), zero));
        let top = _mm_loadl_epi64(p as *const __m128i);
        let bottom = _mm_loadl_epi64(p.add(row) as *const __m128i);
        let (a, b) = (px(top), px(_mm_srli_si128(top, 3)));
        let (c, d) = (px(bottom), px(_mm_srli_si128(bottom, 3)));
        let acc = _mm_add_ps(
            _mm_add_ps(_mm_add_ps(_mm_mul_ps(_mm_set1_ps(w[0]), a), _mm_mul_ps(_mm_set1_ps(w[1]), b)), _mm_mul_ps(_mm_set1_ps(w[2]), c)),
            _mm_mul_ps(_mm_set1_ps(w[3]), d),
        );
        let mut out = [0f32; 4];
        _mm_storeu_ps(out.as_mut_ptr(), acc);
        [out[0], out[1], out[2]]
    }
}

/// [`cut_patches_into`] as a model with `input` reads the patches.
pub fn cut_patches_into_as(input: InputChannels, frame: &RgbImage, grasps: &[Grasp], out: &mut [f32]) {
    assert_eq!(out.len(), grasps.len() * patch_len(input));
    out.par_chunks_mut(patch_len(input)).zip(grasps.par_iter()).for_each(|(o, g)| cut_patch_as(input, frame, g, o));
}

/// Cuts the patches of a whole batch in parallel: `grasps.len() * PATCH_LEN` values.
pub fn cut_patches(frame: &RgbImage, grasps: &[Grasp]) -> Vec<f32> {
    let mut out = vec![0f32; grasps.len() * PATCH_LEN];
    cut_patches_into(frame, grasps, &mut out);
    out
}

/// As [`cut_patches`], into a caller's buffer (reused across iterations by scorers).
pub fn cut_patches_into(frame: &RgbImage, grasps: &[Grasp], out: &mut [f32]) {
    assert_eq!(out.len(), grasps.len() * PATCH_LEN);
    out.par_chunks_mut(PATCH_LEN).zip(grasps.par_iter()).for_each(|(o, g)| cut_patch(frame, g, o));
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A frame whose red channel is the column, green the row, blue constant.
    fn ramp() -> RgbImage {
        let mut img = RgbImage::new(224, 224);
        for y in 0..224 {
            for x in 0..224 {
                img.put(x, y, [x as u8, y as u8, 77]);
            }
        }
        img
    }

    fn at(p: &[f32], c: usize, v: usize, u: usize) -> f32 {
        p[(v * PATCH + u) * 3 + c] * 255.0
    }

    #[test]
    fn horizontal_rectangle_is_cut_unrotated_with_zero_rows() {
        // w = 24 (long), h = 12, centred at (50.5, 60.5): step 1 px, sample points are integer
        // pixels (39 + u, 49 + v); rows v < 6 and v >= 18 lie outside the 12-px jaw: zero.
        let mut p = vec![0f32; PATCH_LEN];
        cut_patch(&ramp(), &Grasp::new(50.5, 60.5, 0.0, 12.0, 24.0), &mut p);
        for v in 0..PATCH {
            for u in 0..PATCH {
                if (6..18).contains(&v) {
                    assert!((at(&p, 0, v, u) - (39 + u) as f32).abs() < 1e-3, "v{v} u{u}");
                    assert!((at(&p, 1, v, u) - (49 + v) as f32).abs() < 1e-3);
                    assert!((at(&p, 2, v, u) - 77.0).abs() < 1e-3);
                } else {
                    assert_eq!(at(&p, 0, v, u), 0.0);
                    assert_eq!(at(&p, 2, v, u), 0.0);
                }
            }
        }
    }

    #[test]
    fn vertical_opening_runs_up_the_image() {
        // theta = +90 deg: the opening axis points up on screen, so u runs to smaller rows and
        // v (perpendicular, +90 deg on screen from the axis) to larger columns.
        let mut p = vec![0f32; PATCH_LEN];
        cut_patch(&ramp(), &Grasp::new(100.5, 100.5, std::f64::consts::FRAC_PI_2, 24.0, 48.0), &mut p);
        // step 2 px: a = 2u + 1 - 24, b = 2v + 1 - 24 (inside the 24-px jaw for v in 6..18);
        // x = 100.5 + b, y = 100.5 - a.
        for &(u, v) in &[(0usize, 6usize), (5, 12), (23, 17), (12, 9)] {
            let a = 2.0 * u as f32 + 1.0 - 24.0;
            let b = 2.0 * v as f32 + 1.0 - 24.0;
            assert!((at(&p, 0, v, u) - (100.5 + b)).abs() < 1e-2, "red u{u} v{v}");
            assert!((at(&p, 1, v, u) - (100.5 - a)).abs() < 1e-2, "green u{u} v{v}");
        }
    }

    #[test]
    fn jaw_longer_than_opening_puts_the_jaw_axis_horizontal() {
        // h = 24 > w = 12 at theta = 0: the long axis is the jaw axis (down the image).
        let mut p = vec![0f32; PATCH_LEN];
        cut_patch(&ramp(), &Grasp::new(50.5, 60.5, 0.0, 24.0, 12.0), &mut p);
        // e_long = (0, 1), e_perp = (-1, 0): x = 50.5 - b, y = 60.5 + a.
        let (u, v) = (3usize, 10usize);
        assert!((at(&p, 0, v, u) - (50.5 - (v as f32 - 11.5))).abs() < 1e-3);
        assert!((at(&p, 1, v, u) - (60.5 + (u as f32 - 11.5))).abs() < 1e-3);
        assert_eq!(at(&p, 1, 0, 0), 0.0);
    }

    /// The reference cut: every sample through the bounds-checked bilinear.
    fn cut_reference(frame: &RgbImage, g: &Grasp) -> Vec<f32> {
        let ((ex, ey), long, short) = long_axis(g);
        let (px, py) = (-ey, ex);
        let step = long / PATCH as f64;
        let mut out = vec![0f32; PATCH_LEN];
        for v in 0..PATCH {
            let b = (v as f64 + 0.5) * step - long / 2.0;
            for u in 0..PATCH {
                if b.abs() > short / 2.0 {
                    continue;
                }
                let a = (u as f64 + 0.5) * step - long / 2.0;
                let rgb = frame.bilinear(g.x + a * ex + b * px, g.y + a * ey + b * py);
                for c in 0..3 {
                    out[(v * PATCH + u) * 3 + c] = rgb[c] * TO_UNIT;
                }
            }
        }
        out
    }

    #[test]
    fn fast_path_equals_the_bounds_checked_cut_inside_and_at_the_border() {
        let mut rng = crate::rng::Rng::new(11);
        let mut img = RgbImage::new(224, 224);
        for p in img.data.iter_mut() {
            *p = rng.below(256) as u8;
        }
        let mut got = vec![0f32; PATCH_LEN];
        for i in 0..400 {
            // A third of them reach over the border (slow path), the rest stay inside.
            let (x, y) = if i % 3 == 0 { (rng.range(-5.0, 229.0), rng.range(-5.0, 229.0)) } else { (rng.range(50.0, 174.0), rng.range(50.0, 174.0)) };
            let g = Grasp::new(x, y, rng.range(-1.6, 1.6), rng.range(8.0, 32.0), rng.range(10.0, 72.0));
            cut_patch(&img, &g, &mut got);
            assert_eq!(got, cut_reference(&img, &g), "grasp {g:?}");
        }
    }

    /// Red the column, green the row, blue (the depth channel) = 100 + column / 2: a slope.
    fn depth_slope() -> RgbImage {
        let mut img = RgbImage::new(224, 224);
        for y in 0..224 {
            for x in 0..224 {
                img.put(x, y, [x as u8, y as u8, (100 + x / 2) as u8]);
            }
        }
        img
    }

    #[test]
    fn per_patch_depth_is_relative_to_the_jaw_area_and_leaves_colour_alone() {
        // Blue = 100 + column / 2: a slope. The patch (w 24 along the columns, h 12) keeps it
        // as offsets from the jaw area's mean, x4, around 0.5.
        let img = depth_slope();
        let g = Grasp::new(50.5, 60.5, 0.0, 12.0, 24.0);
        let (mut rgb, mut rgd) = (vec![0f32; PATCH_LEN], vec![0f32; PATCH_LEN]);
        cut_patch_as(InputChannels::Rgb, &img, &g, &mut rgb);
        cut_patch_as(InputChannels::Rgd, &img, &g, &mut rgd);
        let mut frame_depth = vec![0f32; PATCH_LEN];
        cut_patch_as(InputChannels::RgdFrame, &img, &g, &mut frame_depth);
        assert_eq!(frame_depth, rgb, "rgd-frame reads the frame's levels as they are");
        let (mut sum, mut n) = (0f32, 0);
        for v in 0..PATCH {
            for u in 0..PATCH {
                let i = (v * PATCH + u) * 3;
                assert_eq!((rgd[i], rgd[i + 1]), (rgb[i], rgb[i + 1]), "red and green untouched");
                if (6..18).contains(&v) {
                    sum += rgd[i + 2];
                    n += 1;
                    let expect = (rgb[i + 2] - rgb[(v * PATCH + 12) * 3 + 2]) * RELATIVE_DEPTH_GAIN;
                    assert!(((rgd[i + 2] - rgd[(v * PATCH + 12) * 3 + 2]) - expect).abs() < 1e-5, "a slope stays a slope, x4");
                } else {
                    assert_eq!(rgd[i + 2], 0.0, "outside the jaw stays zero");
                }
            }
        }
        assert!((sum / n as f32 - 0.5).abs() < 1e-5, "centred on 0.5");
    }

    #[test]
    fn the_context_view_is_the_square_twice_the_long_side_unzeroed_beside_the_rgd_patch() {
        // Blue = 100 + column / 2, as above. w 24 (long), h 12, centred at (100.5, 100.5):
        // the view's step is 2 px, its samples (100.5 + 2u + 1 - 24, 100.5 + 2v + 1 - 24).
        let img = depth_slope();
        let g = Grasp::new(100.5, 100.5, 0.0, 12.0, 24.0);
        let mut rgd = vec![0f32; PATCH_LEN];
        cut_patch_as(InputChannels::Rgd, &img, &g, &mut rgd);
        let mut both = vec![0f32; patch_len(InputChannels::RgdContext)];
        assert_eq!(both.len(), 2 * PATCH_LEN);
        cut_patch_as(InputChannels::RgdContext, &img, &g, &mut both);
        // The patch's own mean level: its samples are the pixel columns 89-112, every jaw row alike.
        let mean_level = (0..PATCH).map(|u| (100 + (89 + u) / 2) as f32).sum::<f32>() / PATCH as f32;
        for v in 0..PATCH {
            for u in 0..PATCH {
                let (px, o) = (v * PATCH + u, &both[(v * PATCH + u) * 6..(v * PATCH + u) * 6 + 6]);
                assert_eq!(o[..3], rgd[px * 3..px * 3 + 3], "channels 0-2 are the rgd patch");
                let (x, y) = (100.5 + 2.0 * u as f32 + 1.0 - 24.0, 100.5 + 2.0 * v as f32 + 1.0 - 24.0);
                assert!((o[3] * 255.0 - x).abs() < 1e-3, "red of the view u{u} v{v}: {}", o[3] * 255.0);
                assert!((o[4] * 255.0 - y).abs() < 1e-3, "green of the view, every row kept: v{v}");
                // Depth relative to the patch's mean, x4, around 0.5: at the integer column
                // x - 0.5 and x + 0.5 the level is 100 + floor(col / 2); bilinear between them.
                let level = |c: f32| 100.0 + (c / 2.0).floor();
                let expect = 0.5 * (level(x - 0.5) + level(x + 0.5));
                let want = (expect - mean_level) / 255.0 * RELATIVE_DEPTH_GAIN + 0.5;
                assert!((o[5] - want).abs() < 1e-4, "depth of the view u{u}: {} vs {want}", o[5]);
            }
        }
    }

    #[test]
    fn batch_equals_one_by_one() {
        let img = ramp();
        let gs: Vec<Grasp> = (0..37).map(|i| Grasp::new(60.0 + i as f64, 90.0, 0.1 * i as f64, 10.0 + i as f64 % 7.0, 30.0)).collect();
        let all = cut_patches(&img, &gs);
        let mut one = vec![0f32; PATCH_LEN];
        for (i, g) in gs.iter().enumerate() {
            cut_patch(&img, g, &mut one);
            assert_eq!(&all[i * PATCH_LEN..(i + 1) * PATCH_LEN], &one[..]);
        }
    }
}

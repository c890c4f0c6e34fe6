//! Grasp refinement: the correction that moves a candidate rectangle onto a labelled grasp,
//! in the candidate's own frame, so that a network reading the candidate's patch can predict
//! it (the second stage of a two-stage detector: the swarm finds the grasp, the correction
//! centres and sizes it).
//!
//! A correction is five numbers:
//! - the centre's shift along the opening axis, in units of the opening `w`;
//! - the shift along the jaw axis, in units of the jaw `h`;
//! - the turn, in units of [`ANGLE_UNIT`];
//! - the log of the opening's scale and the log of the jaw's.
//!
//! A patch is cut along its rectangle's axes (columns along the opening, rows along the jaw),
//! so a correction reads the same on every rectangle of the same shape, and mirroring a patch
//! mirrors its correction ([`mirrored`]).

use crate::geometry::{Grasp, wrap_angle};

/// Numbers per correction.
pub const CORRECTION_LEN: usize = 5;

/// (along, across, turn, log opening scale, log jaw scale); see the module docs.
pub type Correction = [f32; CORRECTION_LEN];

/// The turn's unit: 30 degrees, the metric's angle gate, so the turns that matter are within +-1.
pub const ANGLE_UNIT: f64 = std::f64::consts::PI / 6.0;

/// How far one applied correction may move a rectangle, per component: half the opening or the
/// jaw, one angle unit, and a factor of 1.5 in size. A candidate the network reads as further
/// off than that is moved by this much, never flung across the frame by a wild prediction.
pub const MAX_STEP: Correction = [0.5, 0.5, 1.0, 0.405, 0.405];

/// The unit vectors of `g`'s opening and jaw axes in (column, row) pixel space.
fn axes(g: &Grasp) -> ((f64, f64), (f64, f64)) {
    let (ax, ay) = g.opening_axis();
    ((ax, ay), (-ay, ax))
}

/// The correction that moves `from` onto `to` (the inverse of [`apply`]).
pub fn correction(from: &Grasp, to: &Grasp) -> Correction {
    let ((ax, ay), (jx, jy)) = axes(from);
    let (dx, dy) = (to.x - from.x, to.y - from.y);
    [
        ((dx * ax + dy * ay) / from.w) as f32,
        ((dx * jx + dy * jy) / from.h) as f32,
        (wrap_angle(to.theta - from.theta) / ANGLE_UNIT) as f32,
        (to.w / from.w).ln() as f32,
        (to.h / from.h).ln() as f32,
    ]
}

/// `g` moved by `c`, each component clamped to [`MAX_STEP`]. The angle keeps `g`'s own
/// range (a candidate turned by pi stays turned: its patch is cut that way).
pub fn apply(g: &Grasp, c: &Correction) -> Grasp {
    let c: Vec<f64> = c.iter().zip(MAX_STEP).map(|(&v, m)| f64::from(if v.is_nan() { 0.0 } else { v.clamp(-m, m) })).collect();
    let ((ax, ay), (jx, jy)) = axes(g);
    let (along, across) = (c[0] * g.w, c[1] * g.h);
    Grasp::new(g.x + along * ax + across * jx, g.y + along * ay + across * jy, g.theta + c[2] * ANGLE_UNIT, g.h * c[4].exp(), g.w * c[3].exp())
}

/// The correction of a patch mirrored across its long axis (`across`: rows reversed) and/or its
/// short axis (`along`: columns reversed). A patch's columns run along its rectangle's longer
/// side ([`crate::patch::cut_patch`]): the opening, or the jaw when `jaw_is_long` (h > w). A
/// mirror flips the shift along the axis it reverses and the sense of the turn.
pub fn mirrored(c: &Correction, across: bool, along: bool, jaw_is_long: bool) -> Correction {
    let (long, short) = if jaw_is_long { (1, 0) } else { (0, 1) };
    let mut m = *c;
    if along {
        m[long] = -m[long];
    }
    if across {
        m[short] = -m[short];
    }
    if across != along {
        m[2] = -m[2];
    }
    m
}

/// Whether `g`'s patch runs along its jaw (see [`mirrored`]).
pub fn jaw_is_long(g: &Grasp) -> bool {
    g.h > g.w
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: &Grasp, b: &Grasp) -> bool {
        (a.x - b.x).abs() < 1e-4
            && (a.y - b.y).abs() < 1e-4
            && wrap_angle(a.theta - b.theta).abs() < 1e-5
            && (a.w - b.w).abs() < 1e-4
            && (a.h - b.h).abs() < 1e-4
    }

    #[test]
    fn applying_the_correction_lands_on_the_target() {
        let from = Grasp::new(100.0, 80.0, 0.4, 14.0, 40.0);
        for to in [Grasp::new(106.0, 77.0, 0.6, 18.0, 34.0), Grasp::new(96.0, 84.0, 0.1, 12.0, 48.0), from] {
            let c = correction(&from, &to);
            assert!(close(&apply(&from, &c), &to), "{to:?}: got {:?} from {c:?}", apply(&from, &c));
        }
        assert_eq!(correction(&from, &from), [0.0; 5]);
    }

    #[test]
    fn a_correction_reads_the_same_in_the_candidates_own_frame() {
        // The same offset, turned with the candidate: the same correction.
        let from = Grasp::new(50.0, 50.0, 0.0, 10.0, 30.0);
        let to = Grasp::new(56.0, 48.0, 0.2, 12.0, 27.0);
        let turn = |g: &Grasp, a: f64| {
            let (dx, dy) = (g.x - 50.0, g.y - 50.0);
            // Positive theta turns counter-clockwise as displayed (rows point down).
            Grasp::new(50.0 + dx * a.cos() + dy * a.sin(), 50.0 - dx * a.sin() + dy * a.cos(), g.theta + a, g.h, g.w)
        };
        let c = correction(&from, &to);
        for a in [0.5, 1.3, -2.0] {
            let c2 = correction(&turn(&from, a), &turn(&to, a));
            assert!(c.iter().zip(c2).all(|(x, y)| (x - y).abs() < 1e-5), "{c:?} against {c2:?} at {a}");
        }
    }

    #[test]
    fn steps_are_clamped_and_nan_is_no_move() {
        let g = Grasp::new(50.0, 50.0, 0.0, 10.0, 30.0);
        let far = apply(&g, &[5.0, -5.0, 9.0, 3.0, -3.0]);
        assert!(close(&far, &apply(&g, &[0.5, -0.5, 1.0, 0.405, -0.405])));
        assert!(close(&apply(&g, &[f32::NAN; 5]), &g));
    }

    #[test]
    fn mirrors_flip_the_shift_across_the_mirror_and_the_turn() {
        let c = [0.1, -0.2, 0.3, 0.05, -0.04];
        assert_eq!(mirrored(&c, true, false, false), [0.1, 0.2, -0.3, 0.05, -0.04]);
        assert_eq!(mirrored(&c, false, true, false), [-0.1, -0.2, -0.3, 0.05, -0.04]);
        assert_eq!(mirrored(&c, true, false, true), [-0.1, -0.2, -0.3, 0.05, -0.04]);
        // Both mirrors are a half turn: the patch of the same rectangle turned by pi.
        assert_eq!(mirrored(&c, true, true, false), [-0.1, 0.2, 0.3, 0.05, -0.04]);
        let g = Grasp::new(40.0, 60.0, 0.3, 12.0, 35.0);
        let t = crate::rerank::turned(&g);
        let to = Grasp::new(44.0, 57.0, 0.5, 14.0, 30.0);
        let (a, b) = (correction(&g, &to), correction(&t, &to));
        let m = mirrored(&a, true, true, false);
        assert!(m.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-5), "{m:?} against {b:?}");
    }

    /// The mirror of a patch is the patch of the mirrored rectangle in the mirrored image, and
    /// its correction must be the correction of the mirrored pair: what training's flips rely on.
    #[test]
    fn a_mirrored_patch_has_the_mirrored_correction() {
        use crate::image::RgbImage;
        use crate::patch::{PATCH, PATCH_LEN, cut_patch};
        let (wd, ht) = (120usize, 100usize);
        let mut img = RgbImage::new(wd, ht);
        let mut mirror = RgbImage::new(wd, ht);
        for y in 0..ht {
            for x in 0..wd {
                let v = [(x * 7 + y * 3) as u8, (x * x + 5 * y) as u8, (x * y) as u8];
                img.put(x, y, v);
                mirror.put(x, ht - 1 - y, v);
            }
        }
        let flip = |g: &Grasp| Grasp::new(g.x, (ht - 1) as f64 - g.y, -g.theta, g.h, g.w);
        let reversed = |p: &[f32], across: bool, along: bool| {
            let mut out = vec![0f32; PATCH_LEN];
            for v in 0..PATCH {
                for u in 0..PATCH {
                    let (sv, su) = (if across { PATCH - 1 - v } else { v }, if along { PATCH - 1 - u } else { u });
                    out[(v * PATCH + u) * 3..(v * PATCH + u) * 3 + 3].copy_from_slice(&p[(sv * PATCH + su) * 3..(sv * PATCH + su) * 3 + 3]);
                }
            }
            out
        };
        // One rectangle wider than its jaw, one with the jaw longer (its patch turned 90 deg).
        for (g, to) in [
            (Grasp::new(60.0, 45.0, 0.5, 12.0, 34.0), Grasp::new(64.0, 43.0, 0.7, 14.0, 30.0)),
            (Grasp::new(58.0, 52.0, -0.4, 30.0, 16.0), Grasp::new(55.0, 57.0, -0.2, 26.0, 18.0)),
        ] {
            let (mut a, mut b) = (vec![0f32; PATCH_LEN], vec![0f32; PATCH_LEN]);
            cut_patch(&img, &g, &mut a);
            cut_patch(&mirror, &flip(&g), &mut b);
            let err = |x: &[f32], y: &[f32]| x.iter().zip(y).map(|(p, q)| (p - q).abs()).fold(0f32, f32::max);
            let (across, along) = [(true, false), (false, true), (true, true)]
                .into_iter()
                .find(|&(c, l)| err(&reversed(&a, c, l), &b) < 1e-3)
                .expect("the mirrored rectangle's patch is a mirror of the original's");
            let want = correction(&flip(&g), &flip(&to));
            let got = mirrored(&correction(&g, &to), across, along, jaw_is_long(&g));
            assert!(want.iter().zip(got).all(|(x, y)| (x - y).abs() < 1e-5), "{g:?}: {got:?} against {want:?}");
        }
    }
}

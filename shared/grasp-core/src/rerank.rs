//! The final selection of a search, and its optional test-time re-ranking.
//!
//! A swarm ends on the candidates its scorer liked best, and a single forward pass is noisy:
//! a few of those are flukes of one patch cut. Re-ranking scores the best distinct candidates
//! once more, each cut turned by 180 degrees, and ranks them by the mean of the two scores.
//! The turned cut is the same rectangle (a grasp's angle is defined modulo pi) and is a view
//! the network was trained on (training mirrors patches across both axes), so the second
//! score is an independent look at the same grasp. It is expressed as an ordinary grasp, so
//! every scorer (in-process, the cnn-scorer service, the oracle) handles it unchanged, and
//! it costs one extra evaluation per re-ranked candidate instead of doubling every batch as
//! full test-time flips do.

use crate::geometry::{Grasp, wrap_angle};
use std::f64::consts::PI;

/// A scored candidate.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Scored {
    pub grasp: Grasp,
    pub score: f32,
}

/// Near-duplicate suppression: a candidate closer than `center_px` to one already chosen AND
/// within `angle_rad` of its angle is a duplicate of it.
#[derive(Debug, Clone, Copy)]
pub struct Distinct {
    pub center_px: f64,
    pub angle_rad: f64,
}

impl Distinct {
    fn duplicates(&self, a: &Grasp, b: &Grasp) -> bool {
        (a.x - b.x).hypot(a.y - b.y) < self.center_px && wrap_angle(a.theta - b.theta).abs() < self.angle_rad
    }

    /// The best `n` candidates of `scored`, best first, skipping near-duplicates of better
    /// ones. Ties keep the order of `scored` (the order in which they were scored).
    pub fn best(&self, scored: &[Scored], n: usize) -> Vec<Scored> {
        let mut ranked = scored.to_vec();
        ranked.sort_by(|a, b| b.score.total_cmp(&a.score));
        let mut chosen: Vec<Scored> = Vec::with_capacity(n);
        for c in ranked {
            if chosen.len() >= n {
                break;
            }
            if !chosen.iter().any(|s| self.duplicates(&s.grasp, &c.grasp)) {
                chosen.push(c);
            }
        }
        chosen
    }
}

/// The same rectangle, cut turned by 180 degrees (its patch is the original's with rows and
/// columns reversed).
pub fn turned(g: &Grasp) -> Grasp {
    Grasp { theta: g.theta + PI, ..*g }
}

/// The candidates ranked by the mean of their search score and their turned view's score
/// (`views[i]` for `candidates[i]`), best first. A NaN view counts as 0, like any NaN score.
pub fn by_mean_of_views(candidates: &[Scored], views: &[f32]) -> Vec<Scored> {
    let mut out: Vec<Scored> =
        candidates.iter().zip(views).map(|(c, &v)| Scored { grasp: c.grasp, score: 0.5 * (c.score + if v.is_nan() { 0.0 } else { v }) }).collect();
    out.sort_by(|a, b| b.score.total_cmp(&a.score));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn s(x: f64, theta: f64, score: f32) -> Scored {
        Scored { grasp: Grasp::new(x, 50.0, theta, 10.0, 30.0), score }
    }

    #[test]
    fn best_skips_near_duplicates_of_better_candidates() {
        let d = Distinct { center_px: 20.0, angle_rad: 30f64.to_radians() };
        // 1 duplicates 0 (5 px, same angle); 2 is near 0 but turned 90 deg; 3 is far away.
        let all = [s(10.0, 0.0, 0.9), s(15.0, 0.1, 0.8), s(12.0, 1.5, 0.7), s(80.0, 0.0, 0.6)];
        let got: Vec<f32> = d.best(&all, 3).iter().map(|c| c.score).collect();
        assert_eq!(got, [0.9, 0.7, 0.6]);
        assert_eq!(d.best(&all, 1).len(), 1);
    }

    #[test]
    fn a_turned_grasp_is_the_same_rectangle() {
        let g = Grasp::new(40.0, 60.0, 0.3, 12.0, 35.0);
        let t = turned(&g);
        let (a, b) = (g.corners(), t.corners());
        for (p, q) in a.iter().zip(b.iter().cycle().skip(2)) {
            assert!((p.x - q.x).abs() < 1e-9 && (p.y - q.y).abs() < 1e-9, "{a:?} vs {b:?}");
        }
        assert!(wrap_angle(t.theta - g.theta).abs() < 1e-12);
    }

    #[test]
    fn the_mean_of_views_reorders_candidates() {
        let c = [s(0.0, 0.0, 0.95), s(50.0, 0.0, 0.90)];
        // The first candidate's turned view disagrees, the second's agrees.
        let got = by_mean_of_views(&c, &[0.5, f32::NAN]);
        assert_eq!(got.iter().map(|c| c.grasp.x).collect::<Vec<_>>(), [0.0, 50.0]);
        let got = by_mean_of_views(&c, &[0.5, 0.9]);
        assert_eq!(got.iter().map(|c| c.grasp.x).collect::<Vec<_>>(), [50.0, 0.0]);
        assert!((got[0].score - 0.9).abs() < 1e-6 && (got[1].score - 0.725).abs() < 1e-6);
    }
}

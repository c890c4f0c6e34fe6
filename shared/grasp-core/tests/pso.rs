//! The PSO engine on analytic objectives whose optimum is known.

use grasp_core::geometry::{Grasp, Point, wrap_angle};
use grasp_core::pso::{BatchScorer, PsoConfig, ScoreError, SwarmPrior, run};

struct Peaks {
    peaks: Vec<(Grasp, f64)>,
    calls: usize,
}

impl Peaks {
    fn value(&self, g: &Grasp) -> f64 {
        self.peaks
            .iter()
            .map(|(p, height)| {
                let d2 = ((g.x - p.x).powi(2) + (g.y - p.y).powi(2)) / (2.0 * 15f64.powi(2));
                let a2 = wrap_angle(g.theta - p.theta).powi(2) / (2.0 * 0.3f64.powi(2));
                let s2 = ((g.w - p.w) / 15.0).powi(2) + ((g.h - p.h) / 8.0).powi(2);
                height * (-(d2 + a2 + s2)).exp()
            })
            .fold(0.0, f64::max)
    }
}

impl BatchScorer for Peaks {
    fn score(&mut self, grasps: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
        self.calls += 1;
        Ok(grasps.iter().map(|g| self.value(g) as f32).collect())
    }
}

fn prior() -> SwarmPrior {
    SwarmPrior { center: Point::new(112.0, 112.0), radius: 50.0, size: 40.0, frame_width: 224.0, frame_height: 224.0 }
}

/// The engine without early stops, shrinking or re-ranking (the tests of those set them
/// themselves).
fn cfg() -> PsoConfig {
    PsoConfig { swarm_size: 48, max_iter: 30, prob_threshold: 1.01, patience: 0, rerank: 0, shrink_after: 0, ..PsoConfig::default() }
}

#[test]
fn converges_on_a_smooth_peak() {
    let target = Grasp::new(135.0, 95.0, 0.8, 16.0, 40.0);
    let mut f = Peaks { peaks: vec![(target, 1.0)], calls: 0 };
    for seed in 0..5 {
        let res = run(&cfg(), prior(), seed, &mut f, |_| {}).unwrap();
        let b = res.grasps[0].grasp;
        assert!((b.x - target.x).abs() < 4.0 && (b.y - target.y).abs() < 4.0, "seed {seed}: {b:?}");
        assert!(wrap_angle(b.theta - target.theta).abs() < 0.1, "seed {seed}: {b:?}");
        assert!((b.w - target.w).abs() < 6.0 && (b.h - target.h).abs() < 4.0, "seed {seed}: {b:?}");
        assert!(res.grasps[0].score > 0.9);
    }
}

#[test]
fn angle_search_crosses_the_wrap_at_ninety_degrees() {
    // Optimum at -88 deg; particles that approach from +89 deg must see it as 3 deg away.
    let target = Grasp::new(112.0, 112.0, (-88f64).to_radians(), 16.0, 40.0);
    let mut f = Peaks { peaks: vec![(target, 1.0)], calls: 0 };
    let res = run(&cfg(), prior(), 3, &mut f, |_| {}).unwrap();
    assert!(wrap_angle(res.grasps[0].grasp.theta - target.theta).abs() < 0.08, "{:?}", res.grasps[0]);
}

#[test]
fn multigrasp_returns_distinct_modes_best_first() {
    let a = Grasp::new(80.0, 85.0, 0.3, 16.0, 40.0);
    let b = Grasp::new(150.0, 145.0, -1.0, 14.0, 30.0);
    let mut f = Peaks { peaks: vec![(a, 1.0), (b, 0.8)], calls: 0 };
    let c = PsoConfig { top_k: 2, nms_center_px: 40.0, nms_angle_deg: 90.0, ..cfg() };
    let res = run(&c, prior(), 11, &mut f, |_| {}).unwrap();
    assert_eq!(res.grasps.len(), 2);
    let (g0, g1) = (res.grasps[0].grasp, res.grasps[1].grasp);
    assert!((g0.x - a.x).hypot(g0.y - a.y) < 6.0, "top-1 {g0:?}");
    assert!((g1.x - b.x).hypot(g1.y - b.y) < 25.0, "top-2 {g1:?}");
    assert!(res.grasps[0].score >= res.grasps[1].score);
}

#[test]
fn counts_evaluations_and_stays_inside_limits_and_frame() {
    let mut f = Peaks { peaks: vec![(Grasp::new(200.0, 20.0, 0.0, 30.0, 70.0), 1.0)], calls: 0 };
    let c = cfg();
    let l = c.limits.clone();
    let mut seen = 0;
    let res = run(&c, prior(), 5, &mut f, |rec| {
        seen += rec.particles.len();
        assert_eq!(rec.particles.len(), rec.scores.len());
        for g in rec.particles {
            assert!(g.inside(224.0, 224.0), "particle left the frame: {g:?}");
            assert!(g.w >= l.w_min - 1e-9 && g.w <= l.w_max + 1e-9 && g.h >= l.h_min - 1e-9 && g.h <= l.h_max + 1e-9, "{g:?}");
            assert!((-std::f64::consts::FRAC_PI_2..std::f64::consts::FRAC_PI_2).contains(&g.theta));
        }
    })
    .unwrap();
    assert_eq!(res.evaluations, seen);
    assert_eq!(res.evaluations, res.iterations * c.swarm_size);
    assert_eq!(f.calls, res.iterations);
}

#[test]
fn init_loop_retries_until_max_init_when_nothing_scores() {
    struct Zero;
    impl BatchScorer for Zero {
        fn score(&mut self, g: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
            Ok(vec![0.0; g.len()])
        }
    }
    let c = PsoConfig { max_init: 4, max_iter: 6, ..cfg() };
    let mut phases = Vec::new();
    let res = run(&c, prior(), 1, &mut Zero, |r| phases.push(r.phase)).unwrap();
    assert_eq!(res.iterations, 10);
    assert_eq!(phases.iter().filter(|p| **p == grasp_core::pso::Phase::Init).count(), 4);
    assert!(!res.converged);
}

#[test]
fn stops_early_once_prob_threshold_is_reached() {
    let target = Grasp::new(112.0, 112.0, 0.0, 16.0, 30.0);
    let mut f = Peaks { peaks: vec![(target, 1.0)], calls: 0 };
    let c = PsoConfig { prob_threshold: 0.5, init_threshold: 0.1, ..cfg() };
    let res = run(&c, prior(), 2, &mut f, |_| {}).unwrap();
    assert!(res.converged);
    assert!(res.iterations < 1 + c.max_iter, "{}", res.iterations);
    assert!(res.grasps[0].score >= 0.5);
}

#[test]
fn a_stalled_search_stops_after_patience_iterations_without_gain() {
    // A flat objective never improves after the first search iteration.
    struct Flat;
    impl BatchScorer for Flat {
        fn score(&mut self, g: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
            Ok(vec![0.8; g.len()])
        }
    }
    let c = PsoConfig { patience: 3, max_init: 1, ..cfg() };
    let res = run(&c, prior(), 1, &mut Flat, |_| {}).unwrap();
    // One init batch, then search iterations 1..=3 without gain: the third ends it.
    assert_eq!(res.iterations, 1 + 3, "{res:?}");
    assert!(!res.converged);
    // A rising objective keeps going to max_iter; patience 0 never stops early.
    let target = Grasp::new(135.0, 95.0, 0.8, 16.0, 40.0);
    let mut f = Peaks { peaks: vec![(target, 1.0)], calls: 0 };
    let all = run(&PsoConfig { max_init: 1, ..cfg() }, prior(), 1, &mut f, |_| {}).unwrap();
    assert_eq!(all.iterations, 1 + cfg().max_iter);
    assert_eq!(run(&PsoConfig { patience: 0, max_init: 1, ..cfg() }, prior(), 1, &mut Flat, |_| {}).unwrap().iterations, 1 + cfg().max_iter);
}

#[test]
fn same_seed_same_result_other_seed_other_path() {
    let mut f = Peaks { peaks: vec![(Grasp::new(100.0, 120.0, 0.2, 16.0, 40.0), 1.0)], calls: 0 };
    let r1 = run(&cfg(), prior(), 42, &mut f, |_| {}).unwrap();
    let r2 = run(&cfg(), prior(), 42, &mut f, |_| {}).unwrap();
    let r3 = run(&cfg(), prior(), 43, &mut f, |_| {}).unwrap();
    assert_eq!(r1, r2);
    assert_ne!(r1.grasps[0].grasp, r3.grasps[0].grasp);
}

#[test]
fn size_correction_scales_back_into_range() {
    let l = grasp_core::pso::SizeLimits::default();
    let (h, w) = l.correct(5.0, 200.0);
    assert!(w <= l.w_max && h >= l.h_min && w / h <= l.aspect_max + 1e-9);
    let (h, w) = l.correct(60.0, 60.0);
    assert!(w * h <= l.area_max + 1e-6 && h <= l.h_max);
    let (h, w) = l.correct(16.0, 40.0);
    assert_eq!((h, w), (16.0, 40.0), "in-range sizes are untouched");
}

#[test]
fn nan_scores_never_win() {
    struct NanFirst;
    impl BatchScorer for NanFirst {
        fn score(&mut self, g: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
            Ok((0..g.len()).map(|i| if i == 0 { f32::NAN } else { 0.1 }).collect())
        }
    }
    let res = run(&PsoConfig { max_iter: 2, max_init: 1, ..cfg() }, prior(), 0, &mut NanFirst, |_| {}).unwrap();
    assert!(res.grasps.iter().all(|s| !s.score.is_nan()));
}

/// Two broad hills; the left one is a fluke of the upright cut: its patch turned by 180
/// degrees scores half as much, while the right one scores the same either way.
struct FlukeOnTheLeft {
    turned_views: usize,
}

impl BatchScorer for FlukeOnTheLeft {
    fn score(&mut self, grasps: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
        let hill = |g: &Grasp, x: f64, height: f64| height * (-((g.x - x).powi(2) + (g.y - 112.0).powi(2)) / (2.0 * 25f64.powi(2))).exp();
        Ok(grasps
            .iter()
            .map(|g| {
                // Search angles are wrapped to [-pi/2, pi/2); a turned view lies beyond.
                let turned = g.theta >= std::f64::consts::FRAC_PI_2;
                self.turned_views += usize::from(turned);
                hill(g, 70.0, if turned { 0.5 } else { 1.0 }).max(hill(g, 155.0, 0.9)) as f32
            })
            .collect())
    }
}

#[test]
fn reranking_by_turned_views_demotes_a_fluke_of_one_cut() {
    // Candidates count as distinct by position only (the hills ignore the angle).
    let plain = PsoConfig { nms_angle_deg: 180.0, ..cfg() };
    let reranked = PsoConfig { rerank: 8, ..plain.clone() };
    for seed in 0..3 {
        let mut f = FlukeOnTheLeft { turned_views: 0 };
        let without = run(&plain, prior(), seed, &mut f, |_| {}).unwrap();
        assert_eq!(f.turned_views, 0, "no re-ranking, no turned views");
        assert!(without.grasps[0].grasp.x < 112.0, "seed {seed}: the fluke wins a plain search: {:?}", without.grasps[0]);

        let mut f = FlukeOnTheLeft { turned_views: 0 };
        let mut phases = Vec::new();
        let with = run(&reranked, prior(), seed, &mut f, |r| phases.push((r.phase, r.particles.len()))).unwrap();
        let best = with.grasps[0];
        assert!(best.grasp.x > 112.0, "seed {seed}: re-ranked, the steady hill wins: {best:?}");
        assert!(best.grasp.theta < std::f64::consts::FRAC_PI_2, "the result is the searched grasp, not its turned view");
        // The last batch is the re-ranking one: max(rerank, top_k) distinct candidates, one view each.
        let (phase, n) = *phases.last().unwrap();
        assert_eq!(phase, grasp_core::pso::Phase::Rerank);
        assert_eq!((n, f.turned_views), (8, 8));
        assert_eq!(with.evaluations, without.evaluations + 8);
        assert_eq!(with.iterations, without.iterations + 1);
        assert!(with.grasps.len() == reranked.top_k && with.grasps.windows(2).all(|w| w[0].score >= w[1].score));
    }
}

#[test]
fn a_shrinking_swarm_keeps_its_particles_with_the_best_personal_bests() {
    let target = Grasp::new(135.0, 95.0, 0.8, 16.0, 40.0);
    let mut f = Peaks { peaks: vec![(target, 1.0)], calls: 0 };
    let c = PsoConfig { max_init: 1, max_iter: 10, shrink_after: 3, shrink_to: 20, ..cfg() };
    let mut batches = Vec::new();
    let res = run(&c, prior(), 4, &mut f, |rec| batches.push(rec.particles.to_vec())).unwrap();
    let sizes: Vec<usize> = batches.iter().map(Vec::len).collect();
    // The init batch and search iterations 1-3 at 48, then 20 to the end.
    assert_eq!(sizes, [vec![48; 4], vec![20; 7]].concat());
    assert_eq!(res.evaluations, 4 * 48 + 7 * 20);
    // It still finds the peak.
    let b = res.grasps[0].grasp;
    assert!((b.x - target.x).abs() < 6.0 && (b.y - target.y).abs() < 6.0, "{b:?}");
    // shrink_after 0 never shrinks.
    let full = run(&PsoConfig { shrink_after: 0, ..c.clone() }, prior(), 4, &mut f, |_| {}).unwrap();
    assert_eq!(full.evaluations, 11 * 48);
}

//! The paper's particle-swarm candidate estimator, as a transport- and model-agnostic state
//! machine: the swarm hands out one batch of particles at a time ([`Swarm::pending`]) and
//! advances when that batch's scores come back ([`Swarm::submit`]). [`run`] drives it with an
//! in-process [`BatchScorer`]; the distributed orchestrator drives the same machine over a
//! transport, so both give identical results for the same seed.

use crate::geometry::{Grasp, Point, wrap_angle};
use crate::rerank;
/// Candidates and their scores are the re-ranking's vocabulary, which the swarm speaks too.
pub use crate::rerank::Scored;
use crate::rng::Rng;
use std::f64::consts::{FRAC_PI_2, PI};

/// Scores whole swarms at once. Scores are the graspable probability in [0, 1], one per grasp,
/// for grasps in the coordinates of the prepared (224 x 224) frame.
pub trait BatchScorer {
    fn score(&mut self, grasps: &[Grasp]) -> Result<Vec<f32>, ScoreError>;

    /// `grasps` moved `steps` times by a learned correction (see [`crate::refine`]), or `None`
    /// when the scorer has no refinement (the default).
    fn refine(&mut self, _grasps: &[Grasp], _steps: usize) -> Option<Vec<Grasp>> {
        None
    }
}

/// Why a batch could not be scored.
#[derive(Debug, Clone, PartialEq)]
pub struct ScoreError(pub String);

impl std::fmt::Display for ScoreError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "scoring failed: {}", self.0)
    }
}

/// Size, aspect-ratio and area limits (224-px frame units) with the paper's correction: a
/// particle out of range is scaled back into it instead of being clipped per coordinate.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SizeLimits {
    pub w_min: f64,
    pub w_max: f64,
    pub h_min: f64,
    pub h_max: f64,
    /// Bounds on w / h.
    pub aspect_min: f64,
    pub aspect_max: f64,
    /// Bounds on w * h.
    pub area_min: f64,
    pub area_max: f64,
}

impl Default for SizeLimits {
    fn default() -> Self {
        // Opening 10-72 px and jaw 8-32 px: the 2nd-98th percentiles of the Cornell labels in
        // the 224 frame (method.md, "lessons"); wider ranges let the CNN over-rate big jaws.
        // Opening >= jaw (aspect >= 1): the patch puts the LONG axis horizontal, so a rectangle
        // and the same one with w and h swapped (theta + 90 deg) give the same patch, and the
        // net cannot tell the opening from the jaw. With aspect < 1 allowed, most top-1
        // failures were exactly that swap (angle error ~80-90 deg); 90% of labels have w >= h.
        Self { w_min: 10.0, w_max: 72.0, h_min: 8.0, h_max: 32.0, aspect_min: 1.0, aspect_max: 6.0, area_min: 100.0, area_max: 1800.0 }
    }
}

impl SizeLimits {
    /// Scales (h, w) back into the limits: aspect first (keeping the area), then area (keeping
    /// the aspect), then the per-side ranges as a final guarantee.
    pub fn correct(&self, h: f64, w: f64) -> (f64, f64) {
        let (mut h, mut w) = (h.max(1e-3), w.max(1e-3));
        let aspect = w / h;
        if aspect > self.aspect_max || aspect < self.aspect_min {
            let target = aspect.clamp(self.aspect_min, self.aspect_max);
            let k = (aspect / target).sqrt();
            w /= k;
            h *= k;
        }
        let area = w * h;
        if area > self.area_max || area < self.area_min {
            let f = (area.clamp(self.area_min, self.area_max) / area).sqrt();
            w *= f;
            h *= f;
        }
        (h.clamp(self.h_min, self.h_max), w.clamp(self.w_min, self.w_max))
    }
}

/// All hyper-parameters of the estimator. The paper gives only the thresholds; the rest are
/// what sweeps search over.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PsoConfig {
    pub swarm_size: usize,
    /// Search-loop iterations after initialisation. 11 by default: the global best is flat
    /// after about 8, and 11 instead of 15 cut 18% of the evaluations at the same
    /// cross-validated accuracy (models/MODEL_CARD.md, "Search length").
    pub max_iter: usize,
    /// Initialisation tries (each re-draws the whole swarm).
    pub max_init: usize,
    /// Initialisation ends once some particle scores above this.
    pub init_threshold: f32,
    /// Search ends once the global best reaches this (set > 1 to always run `max_iter`).
    pub prob_threshold: f32,
    pub w: f64,
    pub c1: f64,
    pub c2: f64,
    /// Velocity clamp per dimension, as a fraction of that dimension's range.
    pub vmax_frac: f64,
    pub limits: SizeLimits,
    /// How many grasps to return (multigrasp); 1 = the paper's single grasp.
    pub top_k: usize,
    /// Near-duplicate suppression for multigrasp: a candidate closer than this (px) to an
    /// already chosen one AND within `nms_angle_deg` of its angle is dropped.
    pub nms_center_px: f64,
    pub nms_angle_deg: f64,
    /// Initial particles are drawn within this multiple of the prior's radius.
    pub init_spread: f64,
    /// Early stop on a stalled search: end once the global best has not risen by more than
    /// `patience_delta` for this many search iterations (0 = never).
    pub patience: usize,
    pub patience_delta: f32,
    /// A swarm that shrinks once it has converged: after this many search iterations it keeps
    /// only its `shrink_to` particles with the best personal bests (0 = never).
    pub shrink_after: usize,
    pub shrink_to: usize,
    /// Test-time re-ranking: once the search ends, its best `max(rerank, top_k)` distinct
    /// candidates are scored again, cut turned by 180 degrees, and ranked by the mean of both
    /// scores (see [`crate::rerank`]); 0 = off.
    pub rerank: usize,
}

impl Default for PsoConfig {
    fn default() -> Self {
        Self {
            swarm_size: 48,
            max_iter: 11,
            max_init: 5,
            init_threshold: 0.7,
            prob_threshold: 1.01,
            w: 0.7,
            c1: 1.5,
            c2: 1.5,
            vmax_frac: 0.2,
            limits: SizeLimits::default(),
            top_k: 5,
            // 20 px / 30 deg (was 12 / 20): more distinct top-k, +1-2 points of CV top-5.
            nms_center_px: 20.0,
            nms_angle_deg: 30.0,
            init_spread: 1.0,
            // Off: stopping a search that has not gained 0.005 in two iterations saves 2.6x
            // evaluations but costs ~2 points of CV top-1 over 6 seeds (models/MODEL_CARD.md);
            // `--patience 2` is the fast setting.
            patience: 0,
            patience_delta: 0.005,
            // The best 24 of 48 go on after 3 search iterations: 0.64x the evaluations for the
            // same CV accuracy within one image over 12 PSO seeds, both splits (MODEL_CARD.md).
            shrink_after: 3,
            shrink_to: 24,
            // The best 5 re-ranked: +2.1 / +2.5 points of category-wise CV top-1 (PSO seeds
            // 1-3 / 4-6), +0.5 object-wise, for 5 evaluations more per image (MODEL_CARD.md).
            rerank: 5,
        }
    }
}

impl PsoConfig {
    /// Checks the values a swarm cannot run with; the message names the field.
    pub fn validate(&self) -> Result<(), String> {
        let l = &self.limits;
        let checks: [(bool, &str); 10] = [
            (self.shrink_after == 0 || self.shrink_to > 0, "shrink_to must be > 0"),
            (self.swarm_size > 0, "swarm_size must be > 0"),
            (self.max_init > 0, "max_init must be > 0"),
            (self.top_k > 0, "top_k must be > 0"),
            (self.vmax_frac > 0.0, "vmax_frac must be > 0"),
            (l.w_min > 0.0 && l.w_min <= l.w_max, "limits: need 0 < w_min <= w_max"),
            (l.h_min > 0.0 && l.h_min <= l.h_max, "limits: need 0 < h_min <= h_max"),
            (l.aspect_min > 0.0 && l.aspect_min <= l.aspect_max, "limits: need 0 < aspect_min <= aspect_max"),
            (l.area_min > 0.0 && l.area_min <= l.area_max, "limits: need 0 < area_min <= area_max"),
            (self.w.is_finite() && self.c1.is_finite() && self.c2.is_finite(), "w, c1, c2 must be finite"),
        ];
        match checks.iter().find(|(ok, _)| !ok) {
            Some((_, msg)) => Err(msg.to_string()),
            None => Ok(()),
        }
    }
}

/// What the preprocessing's histogram/foreground estimate tells the swarm: where the object
/// is and how big, in frame pixels.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SwarmPrior {
    pub center: Point,
    /// Particles start within this distance of `center`.
    pub radius: f64,
    /// The object's rough width across its main axis: the opening needs about this much.
    pub size: f64,
    pub frame_width: f64,
    pub frame_height: f64,
}

/// Which loop of the estimator a batch belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Phase {
    Init,
    Search,
    /// The final batch of turned views of the best candidates (`PsoConfig::rerank`).
    Rerank,
}

/// One scored batch, for candidate logs (Parquet) and tracing.
#[derive(Debug, Clone, Copy)]
pub struct StepRecord<'a> {
    /// 0-based index of the batch within this swarm (init tries and search iterations).
    pub iteration: usize,
    pub phase: Phase,
    pub particles: &'a [Grasp],
    pub scores: &'a [f32],
    /// Index of the particle that became the global best in this batch, if any did.
    pub new_best: Option<usize>,
}

/// The outcome of one swarm.
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct SwarmResult {
    /// Best first; the first entry is the global best.
    pub grasps: Vec<Scored>,
    /// Scored batches (init tries + search iterations).
    pub iterations: usize,
    pub evaluations: usize,
    /// Whether the search stopped on `prob_threshold` rather than on `max_iter`.
    pub converged: bool,
}

impl SwarmResult {
    /// Moves the grasps where `refine` (a scorer's refinement, given the grasps best first)
    /// puts them; their scores and order stay. Nothing moves when it gives `None`.
    pub fn refine_with(&mut self, refine: impl FnOnce(&[Grasp]) -> Option<Vec<Grasp>>) {
        let grasps: Vec<Grasp> = self.grasps.iter().map(|s| s.grasp).collect();
        if let Some(moved) = refine(&grasps) {
            self.grasps.iter_mut().zip(moved).for_each(|(s, g)| s.grasp = g);
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum State {
    Init {
        tries: usize,
    },
    /// `best_at`: the global best's score when it last rose by more than `patience_delta`, and
    /// the iteration it did.
    Search {
        iter: usize,
        best_at: (f32, usize),
    },
    /// The turned views of `Swarm::candidates` are pending.
    Rerank {
        converged: bool,
    },
    Done {
        converged: bool,
    },
}

/// One frame's swarm.
#[derive(Debug, Clone)]
pub struct Swarm {
    cfg: PsoConfig,
    prior: SwarmPrior,
    rng: Rng,
    state: State,
    pos: Vec<Grasp>,
    vel: Vec<[f64; 5]>,
    pbest: Vec<Scored>,
    gbest: Option<Scored>,
    archive: Vec<Scored>,
    batches: usize,
    /// The candidates being re-ranked, then (once their views are scored) the final ranking.
    candidates: Vec<Scored>,
}

impl Swarm {
    /// A new swarm with its first batch drawn. `cfg` must pass [`PsoConfig::validate`].
    pub fn new(cfg: PsoConfig, prior: SwarmPrior, seed: u64) -> Self {
        let n = cfg.swarm_size;
        let mut s = Swarm {
            rng: Rng::new(seed),
            state: State::Init { tries: 0 },
            pos: Vec::with_capacity(n),
            vel: vec![[0.0; 5]; n],
            pbest: Vec::with_capacity(n),
            gbest: None,
            archive: Vec::with_capacity(n * (cfg.max_iter + cfg.max_init)),
            batches: 0,
            candidates: Vec::new(),
            cfg,
            prior,
        };
        for _ in 0..n {
            let g = s.random_particle();
            s.pos.push(g);
            s.pbest.push(Scored { grasp: g, score: f32::NEG_INFINITY });
        }
        s
    }

    pub fn config(&self) -> &PsoConfig {
        &self.cfg
    }

    /// The particles waiting for scores; `None` once the swarm is done.
    pub fn pending(&self) -> Option<&[Grasp]> {
        (!self.is_done()).then_some(&self.pos[..])
    }

    pub fn is_done(&self) -> bool {
        matches!(self.state, State::Done { .. })
    }

    pub fn evaluations(&self) -> usize {
        self.archive.len() + if self.reranked() { self.candidates.len() } else { 0 }
    }

    /// Whether `candidates` holds the final ranking: every search ends through the re-ranking
    /// batch when it is configured.
    fn reranked(&self) -> bool {
        self.cfg.rerank > 0 && self.is_done()
    }

    pub fn best(&self) -> Option<Scored> {
        self.gbest
    }

    /// Takes the scores of the pending batch and advances the swarm (init loop, then search
    /// loop), drawing the next batch unless the swarm is now done.
    pub fn submit(&mut self, scores: &[f32]) -> Result<StepRecordOwned, String> {
        if self.is_done() {
            return Err("swarm is done: no batch is pending".into());
        }
        if scores.len() != self.pos.len() {
            return Err(format!("expected {} scores, got {}", self.pos.len(), scores.len()));
        }
        if let State::Rerank { converged } = self.state {
            self.candidates = rerank::by_mean_of_views(&self.candidates, scores);
            let record = StepRecordOwned { iteration: self.batches, phase: Phase::Rerank, new_best: None };
            self.batches += 1;
            self.state = State::Done { converged };
            return Ok(record);
        }
        let phase = if matches!(self.state, State::Init { .. }) { Phase::Init } else { Phase::Search };
        let mut new_best = None;
        for (i, (&g, &raw)) in self.pos.iter().zip(scores).enumerate() {
            // A NaN score (broken model) must never win: treat it as 0.
            let score = if raw.is_nan() { 0.0 } else { raw };
            let sc = Scored { grasp: g, score };
            self.archive.push(sc);
            if score > self.pbest[i].score {
                self.pbest[i] = sc;
            }
            if self.gbest.is_none_or(|b| score > b.score) {
                self.gbest = Some(sc);
                new_best = Some(i);
            }
        }
        let record = StepRecordOwned { iteration: self.batches, phase, new_best };
        self.batches += 1;
        let best = self.gbest.map_or(f32::NEG_INFINITY, |b| b.score);
        self.state = match self.state {
            State::Init { tries } => {
                let tries = tries + 1;
                if best > self.cfg.init_threshold || tries >= self.cfg.max_init {
                    if self.cfg.max_iter == 0 {
                        self.finish(best >= self.cfg.prob_threshold)
                    } else {
                        self.step_particles();
                        State::Search { iter: 0, best_at: (best, 0) }
                    }
                } else {
                    self.redraw_all();
                    State::Init { tries }
                }
            }
            State::Search { iter, best_at } => {
                let iter = iter + 1;
                let best_at = if best > best_at.0 + self.cfg.patience_delta { (best, iter) } else { best_at };
                let stalled = self.cfg.patience > 0 && iter - best_at.1 >= self.cfg.patience;
                if best >= self.cfg.prob_threshold {
                    self.finish(true)
                } else if iter >= self.cfg.max_iter || stalled {
                    self.finish(false)
                } else {
                    if iter == self.cfg.shrink_after {
                        self.shrink();
                    }
                    self.step_particles();
                    State::Search { iter, best_at }
                }
            }
            done @ (State::Done { .. } | State::Rerank { .. }) => done,
        };
        Ok(record)
    }

    /// The search has ended: re-rank its best candidates if configured, else be done.
    fn finish(&mut self, converged: bool) -> State {
        if self.cfg.rerank == 0 {
            return State::Done { converged };
        }
        self.candidates = self.distinct().best(&self.archive, self.cfg.rerank.max(self.cfg.top_k));
        self.pos = self.candidates.iter().map(|c| rerank::turned(&c.grasp)).collect();
        State::Rerank { converged }
    }

    fn distinct(&self) -> rerank::Distinct {
        rerank::Distinct { center_px: self.cfg.nms_center_px, angle_rad: self.cfg.nms_angle_deg.to_radians() }
    }

    /// The final grasps: the global best, then (multigrasp) the next best distinct candidates;
    /// by their re-ranked scores when the search re-ranked.
    pub fn result(&self) -> SwarmResult {
        let grasps = if self.reranked() {
            self.candidates.iter().take(self.cfg.top_k).copied().collect()
        } else {
            self.distinct().best(&self.archive, self.cfg.top_k)
        };
        SwarmResult {
            grasps,
            iterations: self.batches,
            evaluations: self.evaluations(),
            converged: matches!(self.state, State::Done { converged: true }),
        }
    }

    /// Keeps the `shrink_to` particles whose personal bests score highest (the lower index
    /// first among equals), with their velocities.
    fn shrink(&mut self) {
        let keep = self.cfg.shrink_to.min(self.pos.len());
        let mut order: Vec<usize> = (0..self.pos.len()).collect();
        order.sort_by(|&a, &b| self.pbest[b].score.total_cmp(&self.pbest[a].score).then(a.cmp(&b)));
        order.truncate(keep);
        order.sort_unstable();
        self.pos = order.iter().map(|&i| self.pos[i]).collect();
        self.vel = order.iter().map(|&i| self.vel[i]).collect();
        self.pbest = order.iter().map(|&i| self.pbest[i]).collect();
    }

    fn redraw_all(&mut self) {
        for i in 0..self.pos.len() {
            self.pos[i] = self.random_particle();
            self.vel[i] = [0.0; 5];
        }
    }

    /// The standard PSO update v <- w v + c1 r1 (pbest - x) + c2 r2 (gbest - x), x <- x + v,
    /// with the velocity clamp, the angle wrapped, sizes corrected and particles that left the
    /// frame replaced by fresh random ones.
    fn step_particles(&mut self) {
        let Some(gbest) = self.gbest else { return };
        let l = &self.cfg.limits;
        let ranges = [self.prior.frame_width, self.prior.frame_height, PI, l.h_max - l.h_min, l.w_max - l.w_min];
        for i in 0..self.pos.len() {
            let x = as_vec(&self.pos[i]);
            let p = as_vec(&self.pbest[i].grasp);
            let g = as_vec(&gbest.grasp);
            let mut next = [0.0; 5];
            for d in 0..5 {
                let (dp, dg) = if d == 2 { (wrap_angle(p[d] - x[d]), wrap_angle(g[d] - x[d])) } else { (p[d] - x[d], g[d] - x[d]) };
                let (r1, r2) = (self.rng.f64(), self.rng.f64());
                let vmax = (self.cfg.vmax_frac * ranges[d]).max(1e-9);
                let v = (self.cfg.w * self.vel[i][d] + self.cfg.c1 * r1 * dp + self.cfg.c2 * r2 * dg).clamp(-vmax, vmax);
                self.vel[i][d] = v;
                next[d] = x[d] + v;
            }
            let (h, w) = self.cfg.limits.correct(next[3], next[4]);
            let cand = Grasp::new(next[0], next[1], wrap_angle(next[2]), h, w);
            if cand.inside(self.prior.frame_width, self.prior.frame_height) {
                self.pos[i] = cand;
            } else {
                self.pos[i] = self.random_particle();
                self.vel[i] = [0.0; 5];
                self.pbest[i] = Scored { grasp: self.pos[i], score: f32::NEG_INFINITY };
            }
        }
    }

    /// A random particle around the prior: centre uniform in a disc, angle uniform, opening
    /// sized from the object's estimated width, jaw uniform in its range.
    fn random_particle(&mut self) -> Grasp {
        let l = self.cfg.limits.clone();
        let pr = self.prior;
        let radius = (pr.radius * self.cfg.init_spread).max(1.0);
        let w_hi = (pr.size * 1.3).clamp(l.w_min + 1.0, l.w_max);
        let mut g = Grasp::new(pr.center.x, pr.center.y, 0.0, l.h_min, l.w_min);
        for _ in 0..32 {
            let r = radius * self.rng.f64().sqrt();
            let a = self.rng.range(0.0, std::f64::consts::TAU);
            let theta = self.rng.range(-FRAC_PI_2, FRAC_PI_2);
            let w = self.rng.range(l.w_min, w_hi);
            let h = self.rng.range(l.h_min, l.h_max);
            let (h, w) = l.correct(h, w);
            g = Grasp::new(pr.center.x + r * a.cos(), pr.center.y + r * a.sin(), theta, h, w);
            if g.inside(pr.frame_width, pr.frame_height) {
                return g;
            }
        }
        // A prior at the very border: keep the last draw but pull it to the frame centre.
        g.x = pr.frame_width / 2.0;
        g.y = pr.frame_height / 2.0;
        g
    }
}

/// [`StepRecord`] without the borrowed slices (the caller still holds them).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepRecordOwned {
    pub iteration: usize,
    pub phase: Phase,
    pub new_best: Option<usize>,
}

fn as_vec(g: &Grasp) -> [f64; 5] {
    [g.x, g.y, g.theta, g.h, g.w]
}

/// Runs a swarm to completion against an in-process scorer, reporting every scored batch.
pub fn run(
    cfg: &PsoConfig,
    prior: SwarmPrior,
    seed: u64,
    scorer: &mut dyn BatchScorer,
    mut observe: impl FnMut(&StepRecord<'_>),
) -> Result<SwarmResult, ScoreError> {
    let mut swarm = Swarm::new(cfg.clone(), prior, seed);
    while let Some(batch) = swarm.pending() {
        let batch = batch.to_vec();
        let scores = scorer.score(&batch)?;
        let rec = swarm.submit(&scores).map_err(ScoreError)?;
        observe(&StepRecord { iteration: rec.iteration, phase: rec.phase, particles: &batch, scores: &scores, new_best: rec.new_best });
    }
    Ok(swarm.result())
}

impl std::error::Error for ScoreError {}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shrinking_keeps_the_particles_with_the_best_personal_bests_in_their_order() {
        let prior = SwarmPrior { center: Point::new(112.0, 112.0), radius: 40.0, size: 30.0, frame_width: 224.0, frame_height: 224.0 };
        let cfg = PsoConfig { swarm_size: 6, shrink_to: 3, ..PsoConfig::default() };
        let mut s = Swarm::new(cfg, prior, 1);
        let pos = s.pos.clone();
        // Personal bests 0.1, 0.9, 0.5, 0.9, 0.2, 0.7: the best three are 1, 3 and 5.
        for (i, score) in [0.1, 0.9, 0.5, 0.9, 0.2, 0.7].into_iter().enumerate() {
            s.pbest[i].score = score;
            s.vel[i] = [i as f64; 5];
        }
        s.shrink();
        assert_eq!(s.pos, [pos[1], pos[3], pos[5]]);
        assert_eq!(s.vel, [[1.0; 5], [3.0; 5], [5.0; 5]]);
        assert_eq!(s.pbest.iter().map(|p| p.score).collect::<Vec<_>>(), [0.9, 0.9, 0.7]);
    }
}

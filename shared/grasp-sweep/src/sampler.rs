//! Choosing trials. Every proposal is a pure function of (seed, trial number, the finished
//! trials before it), so a resumed sweep proposes what the uninterrupted one would have.
//!
//! - `grid`: the product of every setting's choices, in order.
//! - `random`: each setting drawn independently (uniform over a range or its choices).
//! - `tpe`: the Tree-structured Parzen Estimator (Bergstra et al., 2011). After a few random
//!   trials, the finished ones are split into the best quarter and the rest; each setting gets
//!   one density over the good values (l) and one over the others (g), and of 24 draws from l
//!   the one with the highest l/g is tried. Chosen over successive halving because a trial here
//!   is a whole run with its own Parquet files and row in trials.parquet; halving would make a
//!   trial's images depend on its rank, and its figures would not compare across trials.

use crate::space::{Domain, Param, Space};
use grasp_core::rng::Rng;

/// Random trials TPE starts from before it models anything.
pub const TPE_STARTUP: usize = 4;
/// Share of finished trials TPE treats as good.
const TPE_GAMMA: f64 = 0.25;
/// Draws from l per proposal.
const TPE_CANDIDATES: usize = 24;

/// How trials are chosen (parsed with `FromStr`: the core has no CLI dependency).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Search {
    Grid,
    Random,
    Tpe,
}

impl std::str::FromStr for Search {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        match s {
            "grid" => Ok(Search::Grid),
            "random" => Ok(Search::Random),
            "tpe" => Ok(Search::Tpe),
            _ => Err(format!("unknown search {s:?} (expected grid, random or tpe)")),
        }
    }
}

impl std::fmt::Display for Search {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Search::Grid => "grid",
            Search::Random => "random",
            Search::Tpe => "tpe",
        })
    }
}

/// A trial the sampler has seen: its values (in the space's order) and, once it finished,
/// its objective (None while running or when it failed).
#[derive(Debug, Clone, PartialEq)]
pub struct Trial {
    pub values: Vec<f64>,
    pub objective: Option<f64>,
}

impl Search {
    /// Whether this search can walk `space`, and how many trials it has at most.
    pub fn capacity(self, space: &Space) -> Result<Option<usize>, String> {
        match self {
            Search::Grid => {
                let mut n = 1usize;
                for (p, d) in &space.dims {
                    match d {
                        Domain::Choices(v) => n = n.saturating_mul(v.len()),
                        Domain::Range { lo, hi } => {
                            return Err(format!(
                                "a grid needs choices, and {} is the range {lo}:{hi}; list values (--{} 0.5,0.7) or use --search random|tpe",
                                p.name(),
                                p.name().replace('_', "-")
                            ));
                        }
                    }
                }
                Ok(Some(n))
            }
            Search::Random | Search::Tpe => Ok(None),
        }
    }
}

/// The values of trial `index` (0-based), or None past the end of a grid.
pub fn propose(search: Search, space: &Space, seed: u64, index: usize, history: &[Trial]) -> Option<Vec<f64>> {
    let mut rng = Rng::new(trial_seed(seed, index));
    match search {
        Search::Grid => grid_point(space, index),
        Search::Random => Some(random_point(space, &mut rng)),
        Search::Tpe => {
            let done: Vec<&Trial> = history.iter().filter(|t| t.objective.is_some()).collect();
            if done.len() < TPE_STARTUP { Some(random_point(space, &mut rng)) } else { Some(tpe_point(space, &done, &mut rng)) }
        }
    }
}

fn trial_seed(seed: u64, index: usize) -> u64 {
    grasp_core::rng::fnv1a64(format!("sweep:{seed}:{index}").as_bytes())
}

fn grid_point(space: &Space, mut index: usize) -> Option<Vec<f64>> {
    let mut out = vec![0.0; space.dims.len()];
    // The last setting varies fastest, as nested loops in flag order would.
    for (slot, (_, d)) in out.iter_mut().zip(&space.dims).rev() {
        let Domain::Choices(v) = d else { return None };
        *slot = v[index % v.len()];
        index /= v.len();
    }
    (index == 0).then_some(out)
}

fn random_point(space: &Space, rng: &mut Rng) -> Vec<f64> {
    space.dims.iter().map(|(p, d)| draw_uniform(*p, d, rng)).collect()
}

fn draw_uniform(p: Param, d: &Domain, rng: &mut Rng) -> f64 {
    match d {
        Domain::Range { lo, hi } => snap(p, lo + rng.f64() * (hi - lo), *lo, *hi),
        Domain::Choices(v) => v[rng.below(v.len())],
    }
}

fn snap(p: Param, v: f64, lo: f64, hi: f64) -> f64 {
    let v = v.clamp(lo, hi);
    if p.integer() { v.round().clamp(lo, hi) } else { v }
}

fn tpe_point(space: &Space, done: &[&Trial], rng: &mut Rng) -> Vec<f64> {
    let mut order: Vec<&Trial> = done.to_vec();
    order.sort_by(|a, b| b.objective.unwrap_or(f64::MIN).total_cmp(&a.objective.unwrap_or(f64::MIN)));
    let n_good = ((TPE_GAMMA * order.len() as f64).ceil() as usize).clamp(1, order.len());
    let (good, bad) = order.split_at(n_good);
    let models: Vec<(Parzen, Parzen)> = space
        .dims
        .iter()
        .enumerate()
        .map(|(i, (_, d))| {
            let vals = |set: &[&Trial]| set.iter().map(|t| t.values[i]).collect::<Vec<_>>();
            (Parzen::new(d, &vals(good)), Parzen::new(d, &vals(bad)))
        })
        .collect();
    let mut best: Option<(f64, Vec<f64>)> = None;
    for _ in 0..TPE_CANDIDATES {
        let x: Vec<f64> = space.dims.iter().zip(&models).map(|((p, d), (l, _))| l.sample(*p, d, rng)).collect();
        let score: f64 = x.iter().zip(&models).map(|(&v, (l, g))| l.log_density(v) - g.log_density(v)).sum();
        if best.as_ref().is_none_or(|(s, _)| score > *s) {
            best = Some((score, x));
        }
    }
    best.expect("TPE_CANDIDATES > 0").1
}

/// One setting's density over a set of observed values, mixed with the uniform prior (which
/// keeps every value possible, as in the TPE paper).
enum Parzen {
    /// Gaussians on [0, 1] (the range rescaled): (centre, width), plus the prior.
    Range { lo: f64, hi: f64, kernels: Vec<(f64, f64)> },
    /// Smoothed frequencies of each choice.
    Choices { values: Vec<f64>, weights: Vec<f64> },
}

impl Parzen {
    fn new(d: &Domain, obs: &[f64]) -> Parzen {
        match d {
            Domain::Range { lo, hi } => {
                let span = (hi - lo).max(f64::MIN_POSITIVE);
                let mut xs: Vec<f64> = obs.iter().map(|v| ((v - lo) / span).clamp(0.0, 1.0)).collect();
                xs.sort_by(f64::total_cmp);
                // Each kernel as wide as the larger gap to its neighbours (the bounds count),
                // clipped so that one point neither vanishes nor covers the whole range.
                let kernels = (0..xs.len())
                    .map(|i| {
                        let left = if i == 0 { xs[i] } else { xs[i] - xs[i - 1] };
                        let right = if i + 1 == xs.len() { 1.0 - xs[i] } else { xs[i + 1] - xs[i] };
                        (xs[i], left.max(right).clamp(0.05, 0.5))
                    })
                    .collect();
                Parzen::Range { lo: *lo, hi: *hi, kernels }
            }
            Domain::Choices(values) => {
                let weights = values.iter().map(|c| 1.0 + obs.iter().filter(|&&o| o == *c).count() as f64).collect();
                Parzen::Choices { values: values.clone(), weights }
            }
        }
    }

    fn log_density(&self, v: f64) -> f64 {
        match self {
            Parzen::Range { lo, hi, kernels } => {
                let x = ((v - lo) / (hi - lo).max(f64::MIN_POSITIVE)).clamp(0.0, 1.0);
                let sum: f64 = kernels.iter().map(|&(mu, s)| (-0.5 * ((x - mu) / s).powi(2)).exp() / (s * (2.0 * std::f64::consts::PI).sqrt())).sum();
                ((1.0 + sum) / (kernels.len() as f64 + 1.0)).ln()
            }
            Parzen::Choices { values, weights } => {
                let total: f64 = weights.iter().sum();
                values.iter().position(|&c| c == v).map_or(f64::MIN, |i| (weights[i] / total).ln())
            }
        }
    }

    fn sample(&self, p: Param, d: &Domain, rng: &mut Rng) -> f64 {
        match self {
            Parzen::Range { lo, hi, kernels } => {
                // The prior is one component among the kernels.
                let k = rng.below(kernels.len() + 1);
                let x = match kernels.get(k) {
                    None => rng.f64(),
                    Some(&(mu, s)) => (0..8).map(|_| mu + s * rng.normal()).find(|x| (0.0..=1.0).contains(x)).unwrap_or(mu),
                };
                snap(p, lo + x * (hi - lo), *lo, *hi)
            }
            Parzen::Choices { values, weights } => {
                let mut u = rng.f64() * weights.iter().sum::<f64>();
                for (v, w) in values.iter().zip(weights) {
                    if u < *w {
                        return *v;
                    }
                    u -= w;
                }
                draw_uniform(p, d, rng)
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn space() -> Space {
        let mut s = Space::default();
        s.set(Param::W, Domain::Range { lo: 0.4, hi: 0.9 });
        s.set(Param::C2, Domain::Choices(vec![1.0, 1.5, 2.0]));
        s.set(Param::SwarmSize, Domain::Range { lo: 16.0, hi: 64.0 });
        s
    }

    #[test]
    fn grid_walks_the_product_then_stops() {
        let mut s = Space::default();
        s.set(Param::W, Domain::Choices(vec![0.5, 0.7]));
        s.set(Param::C1, Domain::Choices(vec![1.0, 2.0, 3.0]));
        assert_eq!(Search::Grid.capacity(&s), Ok(Some(6)));
        let pts: Vec<Vec<f64>> = (0..7).filter_map(|i| propose(Search::Grid, &s, 0, i, &[])).collect();
        assert_eq!(pts.len(), 6);
        assert_eq!(pts[0], vec![0.5, 1.0]);
        assert_eq!(pts[1], vec![0.5, 2.0]);
        assert_eq!(pts[5], vec![0.7, 3.0]);
        assert!(Search::Grid.capacity(&space()).unwrap_err().contains("--w 0.5,0.7"));
    }

    #[test]
    fn random_trials_stay_in_the_space_and_repeat_by_seed() {
        let s = space();
        for i in 0..200 {
            let v = propose(Search::Random, &s, 5, i, &[]).unwrap();
            assert!((0.4..=0.9).contains(&v[0]), "{v:?}");
            assert!([1.0, 1.5, 2.0].contains(&v[1]), "{v:?}");
            assert!((16.0..=64.0).contains(&v[2]) && v[2].fract() == 0.0, "{v:?}");
        }
        assert_eq!(propose(Search::Random, &s, 5, 3, &[]), propose(Search::Random, &s, 5, 3, &[]));
        assert_ne!(propose(Search::Random, &s, 5, 3, &[]), propose(Search::Random, &s, 6, 3, &[]));
    }

    /// On a smooth objective with its peak at w = 0.8, c2 = 1.5, TPE's later proposals land
    /// nearer the peak than random ones with the same budget.
    #[test]
    fn tpe_concentrates_near_the_best_trials() {
        let s = space();
        let f = |v: &[f64]| -(v[0] - 0.8).powi(2) * 10.0 - (v[1] - 1.5).abs() - ((v[2] - 40.0) / 48.0).powi(2);
        let run = |search: Search, seed: u64| {
            let mut hist: Vec<Trial> = Vec::new();
            for i in 0..40 {
                let v = propose(search, &s, seed, i, &hist).unwrap();
                hist.push(Trial { objective: Some(f(&v)), values: v });
            }
            // Mean objective of the last 20 proposals.
            hist[20..].iter().map(|t| t.objective.unwrap()).sum::<f64>() / 20.0
        };
        let (mut tpe, mut random) = (0.0, 0.0);
        for seed in 0..5 {
            tpe += run(Search::Tpe, seed);
            random += run(Search::Random, seed);
        }
        assert!(tpe > random, "tpe {tpe} vs random {random}");
    }

    #[test]
    fn tpe_starts_random_and_ignores_unfinished_trials() {
        let s = space();
        let running: Vec<Trial> = (0..10).map(|i| Trial { values: propose(Search::Random, &s, 1, i, &[]).unwrap(), objective: None }).collect();
        assert_eq!(propose(Search::Tpe, &s, 1, 10, &running), propose(Search::Random, &s, 1, 10, &[]));
    }
}

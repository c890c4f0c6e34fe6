//! Kernel figures, printed: preprocessing, patch extraction, the swarm's own overhead per
//! iteration, and CNN scorer throughput per batch size and precision.

use anyhow::Result;
use grasp_core::patch::{PATCH_LEN, cut_patches_into, cut_patches_into_as, patch_len};
use grasp_core::pso::{self, BatchScorer, PsoConfig, ScoreError, SwarmPrior};
use grasp_core::rng::Rng;
use grasp_core::{Grasp, Point, RgbImage};
use grasp_model::{Architecture, GraspNet, ModelSpec, Precision};
use std::path::PathBuf;
use std::time::{Duration, Instant};

fn random_frame(rng: &mut Rng) -> RgbImage {
    let mut img = RgbImage::new(224, 224);
    for v in img.data.iter_mut() {
        *v = rng.below(256) as u8;
    }
    img
}

fn random_grasps(rng: &mut Rng, n: usize) -> Vec<Grasp> {
    (0..n)
        .map(|_| Grasp::new(rng.range(60.0, 164.0), rng.range(60.0, 164.0), rng.range(-1.5, 1.5), rng.range(8.0, 32.0), rng.range(10.0, 72.0)))
        .collect()
}

/// Repeats `f` for about `secs` seconds; returns (calls, elapsed).
fn timed(secs: f64, mut f: impl FnMut()) -> (usize, Duration) {
    f(); // warm-up
    let t0 = Instant::now();
    let mut n = 0;
    while t0.elapsed().as_secs_f64() < secs {
        f();
        n += 1;
    }
    (n, t0.elapsed())
}

/// Preprocessing (object estimate and crop) per 640x480 image.
pub fn preprocess(secs: f64) {
    let mut rng = Rng::new(4);
    let mut img = RgbImage::new(640, 480);
    for v in img.data.iter_mut() {
        *v = 180 + rng.below(40) as u8;
    }
    let bg = img.clone();
    for (label, b) in [("without background", None), ("with background image", Some(&bg))] {
        let (n, t) = timed(secs, || {
            let _ = grasp_core::preprocess::prepare(&img, b, grasp_core::preprocess::CenterSource::Image);
        });
        println!("preprocess (object estimate + 300->224 crop) {label}: {:.2} ms per 640x480 image", t.as_secs_f64() / n as f64 * 1e3);
    }
}

/// Patch extraction, on every rayon thread and on one.
pub fn patches(secs: f64) {
    let mut rng = Rng::new(1);
    let frame = random_frame(&mut rng);
    let grasps = random_grasps(&mut rng, 1024);
    let mut buf = vec![0f32; grasps.len() * PATCH_LEN];
    let threads = rayon::current_num_threads();
    let (n, t) = timed(secs, || cut_patches_into(&frame, &grasps, &mut buf));
    println!("patch extraction: {:.0} patches/s ({threads} rayon threads, batches of 1024)", (n * grasps.len()) as f64 / t.as_secs_f64());
    let mut one = vec![0f32; PATCH_LEN];
    let (n, t) = timed(secs, || {
        for g in &grasps {
            grasp_core::patch::cut_patch(&frame, g, &mut one);
        }
    });
    println!("patch extraction: {:.0} patches/s (one thread)", (n * grasps.len()) as f64 / t.as_secs_f64());
}

/// Scores with a cheap smooth function so that the measured time is the engine's own.
struct Cheap;
impl BatchScorer for Cheap {
    fn score(&mut self, g: &[Grasp]) -> Result<Vec<f32>, ScoreError> {
        Ok(g.iter().map(|g| (-((g.x - 120.0).powi(2) + (g.y - 100.0).powi(2)) / 800.0).exp() as f32).collect())
    }
}

/// The swarm's own cost per iteration, scoring excluded.
pub fn pso(secs: f64) {
    let prior = SwarmPrior { center: Point::new(112.0, 112.0), radius: 50.0, size: 40.0, frame_width: 224.0, frame_height: 224.0 };
    for (swarm, iters) in [(48usize, 15usize), (24, 10), (96, 20)] {
        let cfg = PsoConfig { swarm_size: swarm, max_iter: iters, max_init: 1, init_threshold: -1.0, rerank: 0, ..PsoConfig::default() };
        let mut seed = 0;
        let mut batches = 0;
        let (_, t_all) = timed(secs, || {
            seed += 1;
            let r = pso::run(&cfg, prior, seed, &mut Cheap, |_| {}).expect("cheap scorer");
            batches += r.iterations;
        });
        // Scoring cost of the same batches, measured alone, is subtracted.
        let g = random_grasps(&mut Rng::new(3), swarm);
        let (n_s, t_s) = timed(secs / 3.0, || {
            let _ = Cheap.score(&g);
        });
        let score_us = t_s.as_secs_f64() / n_s as f64 * 1e6;
        let per_iter_us = t_all.as_secs_f64() / batches.max(1) as f64 * 1e6 - score_us;
        println!(
            "pso overhead: {per_iter_us:.2} us per iteration excluding scoring (swarm {swarm}, {iters} iterations, top-k 5; scoring alone {score_us:.2} us)"
        );
    }
}

/// Which network the scorer bench runs: a checkpoint, or an untrained one of this shape.
pub enum Net {
    Checkpoint(PathBuf),
    Untrained(Architecture, f64),
}

/// CNN scorer throughput per batch size and precision, forward alone and with patch cutting.
pub fn scorer(net: Net, batches: &[usize], seconds: f64) -> Result<()> {
    let (mut net, label) = match net {
        Net::Checkpoint(p) => (GraspNet::load(&p)?, format!("{}", p.display())),
        Net::Untrained(arch, width) => (
            GraspNet::new(ModelSpec { arch, width, ..ModelSpec::default() }, tch::Device::cuda_if_available()),
            format!("untrained {arch} width {width}"),
        ),
    };
    println!("scorer: {label} on {:?}, {} torch threads", net.device(), tch::get_num_threads());
    let mut rng = Rng::new(5);
    let frame = random_frame(&mut rng);
    println!("cpu: {} (bf16 units: {})", grasp_model::cpu::cpu_model(), grasp_model::cpu::native_bf16().unwrap_or("none"));
    let precisions = [Precision::F32, Precision::Bf16, Precision::Int8];
    for precision in precisions {
        if let Err(e) = net.set_precision(precision) {
            println!("scorer {precision:?}: skipped ({e})");
            continue;
        }
        for &b in batches {
            let grasps = random_grasps(&mut rng, b);
            let input = net.meta.spec.input;
            let mut buf = vec![0f32; b * patch_len(input)];
            cut_patches_into_as(input, &frame, &grasps, &mut buf);
            let sizes = GraspNet::size_features(&grasps);
            let (n, t) = timed(seconds, || {
                let _ = net.score_patches(&buf, &sizes);
            });
            let fwd = (n * b) as f64 / t.as_secs_f64();
            let (n2, t2) = timed(seconds, || {
                cut_patches_into_as(input, &frame, &grasps, &mut buf);
                let _ = net.score_patches(&buf, &sizes);
            });
            let e2e = (n2 * b) as f64 / t2.as_secs_f64();
            println!("scorer {precision:?} batch {b:>5}: forward {fwd:>8.0} patches/s ({:.1} us/patch), cut+forward {e2e:>8.0} patches/s", 1e6 / fwd);
        }
    }
    Ok(())
}

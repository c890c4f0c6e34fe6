//! `grasp bench`: figures printed, not asserted. Patch-extraction throughput, PSO overhead per
//! iteration excluding scoring, and CNN scorer throughput per batch size and precision.

use anyhow::Result;
use grasp_core::patch::{PATCH_LEN, cut_patches_into};
use grasp_core::pso::{self, BatchScorer, PsoConfig, ScoreError, SwarmPrior};
use grasp_core::rng::Rng;
use grasp_core::{Grasp, Point, RgbImage};
use grasp_model::{Architecture, GraspNet, ModelSpec, Precision};
use std::path::PathBuf;
use std::time::{Duration, Instant};

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum What {
    Patches,
    Pso,
    Scorer,
    /// Round trip of one 64-particle batch between two processes (no forward pass).
    Transport,
    /// `grasp run` with 1 and 2 scorers against in-process `grasp eval`, side by side.
    Pipeline,
    /// The default in-process detector (`grasp eval`) over a dataset, beside --baseline.
    Detector,
    /// What a slow disk (each fsync --fsync-ms longer) costs the orchestrator's thread.
    Store,
    /// patches, pso and scorer (the pipeline benches run on their own).
    All,
}

#[derive(clap::Args)]
pub struct BenchArgs {
    #[arg(value_enum, default_value = "all")]
    what: What,
    /// Checkpoint for the scorer bench (default: the shipped model, else an untrained final-s2).
    #[arg(long)]
    model: Option<PathBuf>,
    /// Architecture of the untrained network when no model is given.
    #[arg(long, default_value = "final-s2")]
    arch: Architecture,
    /// Channel multiplier of the untrained network when no model is given.
    #[arg(long, default_value_t = 1.0)]
    width: f64,
    /// Batch sizes for the scorer bench.
    #[arg(long, value_delimiter = ',', default_value = "32,64,128,256,512,1024")]
    batches: Vec<usize>,
    /// Dataset for the pipeline bench (default: ../shared/datasets/cornell-sample).
    #[arg(long, value_name = "DIR")]
    dataset: Option<PathBuf>,
    /// Scorer counts for the pipeline bench.
    #[arg(long, value_delimiter = ',', default_value = "1,2")]
    scorers: Vec<usize>,
    /// Round trips for the transport bench.
    #[arg(long, default_value_t = 20000)]
    trips: usize,
    /// Cell configs for the transport and pipeline benches, each measured in turn (default:
    /// the built-in iceoryx2 cell); e.g. --config configs/local.toml,configs/zenoh-local.toml.
    /// The transport bench runs a zenoh cell's router in its own process.
    #[arg(long, value_name = "FILE", value_delimiter = ',')]
    config: Vec<PathBuf>,
    /// Transport bench: run the echo peer in this network namespace (`ip netns exec`), so the
    /// round trip crosses a veth to another "host" (scripts/bench_hosts.sh).
    #[arg(long, value_name = "NAME")]
    echo_netns: Option<String>,
    /// Seconds per measurement.
    #[arg(long, default_value_t = 1.5)]
    seconds: f64,
    /// Detector bench: another `grasp` binary (e.g. an older build) run alternately with this one.
    #[arg(long, value_name = "PATH_TO_OTHER_GRASP_BINARY")]
    baseline: Option<PathBuf>,
    /// Detector bench: rounds (each runs the baseline, then this binary).
    #[arg(long, default_value_t = 3)]
    rounds: usize,
    /// Detector bench: extra `grasp eval` arguments for this binary only (e.g. --eval-arg=--workers=1).
    #[arg(long = "eval-arg", value_name = "ARG", allow_hyphen_values = true)]
    eval_args: Vec<String>,
    /// Store bench: extra time each fsync takes, ms (one measurement each).
    #[arg(long = "fsync-ms", value_delimiter = ',', default_value = "0,20,100,250")]
    fsync_ms: Vec<u64>,
    /// Store bench: frames, and the rate they finish at (frames/s).
    #[arg(long, default_value_t = 300)]
    frames: u64,
    #[arg(long, default_value_t = 50.0)]
    rate: f64,
}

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

fn bench_preprocess(secs: f64) {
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

fn bench_patches(secs: f64) {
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

fn bench_pso(secs: f64) {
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

fn bench_scorer(a: &BenchArgs) -> Result<()> {
    let (mut net, label) = match a.model.clone().or_else(crate::defaults::default_model) {
        Some(p) => (GraspNet::load(&p)?, format!("{}", p.display())),
        None => (
            GraspNet::new(ModelSpec { arch: a.arch, width: a.width, ..ModelSpec::default() }, tch::Device::cuda_if_available()),
            format!("untrained {} width {}", a.arch, a.width),
        ),
    };
    println!("scorer: {label} on {:?}, {} torch threads", net.device(), tch::get_num_threads());
    let mut rng = Rng::new(5);
    let frame = random_frame(&mut rng);
    println!("cpu: {} (bf16 units: {})", grasp_model::cpu::cpu_model(), grasp_model::cpu::native_bf16().unwrap_or("none"));
    for precision in [Precision::F32, Precision::Bf16] {
        net.set_precision(precision);
        for &b in &a.batches {
            let grasps = random_grasps(&mut rng, b);
            let mut buf = vec![0f32; b * PATCH_LEN];
            cut_patches_into(&frame, &grasps, &mut buf);
            let sizes = GraspNet::size_features(&grasps);
            let (n, t) = timed(a.seconds, || {
                let _ = net.score_patches(&buf, &sizes);
            });
            let fwd = (n * b) as f64 / t.as_secs_f64();
            let (n2, t2) = timed(a.seconds, || {
                cut_patches_into(&frame, &grasps, &mut buf);
                let _ = net.score_patches(&buf, &sizes);
            });
            let e2e = (n2 * b) as f64 / t2.as_secs_f64();
            println!("scorer {precision:?} batch {b:>5}: forward {fwd:>8.0} patches/s ({:.1} us/patch), cut+forward {e2e:>8.0} patches/s", 1e6 / fwd);
        }
    }
    Ok(())
}

pub fn run(a: BenchArgs) -> Result<()> {
    if matches!(a.what, What::Patches | What::All) {
        bench_preprocess(a.seconds);
        bench_patches(a.seconds);
    }
    if matches!(a.what, What::Pso | What::All) {
        bench_pso(a.seconds);
    }
    if matches!(a.what, What::Scorer | What::All) {
        bench_scorer(&a)?;
    }
    match a.what {
        What::Transport => crate::bench_pipeline::transports(a.trips, &a.config, a.echo_netns.as_deref())?,
        What::Pipeline => crate::bench_pipeline::pipeline(a.dataset.clone(), &a.scorers, &a.config)?,
        What::Detector => crate::bench_detector::run(a.dataset.clone(), a.baseline.clone(), a.rounds, &a.eval_args)?,
        What::Store => crate::bench_store::run_bench(a.frames, a.rate, &a.fsync_ms)?,
        _ => {}
    }
    Ok(())
}

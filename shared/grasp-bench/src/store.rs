//! `grasp bench store`: what a slow disk costs the orchestrator. Frames arrive at a steady
//! rate with their candidate rows, as the orchestrator records them, and every fsync of a part
//! takes `--fsync-ms` longer (an injected delay). Two ways of writing, side by side: the
//! store's own (parts written by a background thread, frames held back only when a whole part
//! waits behind a slow write) against waiting for each write where it is started, which is
//! what writing on the orchestrator's thread cost.

use anyhow::Result;
use grasp_core::Grasp;
use grasp_core::outcome::FrameOutcome;
use grasp_store::faults::{Faults, FileOp};
use grasp_store::{CandidateBatch, Flush, RunMeta, RunWriter};
use std::path::Path;
use std::time::{Duration, Instant};

/// A disk whose fsyncs take `delay` longer.
struct SlowSync {
    delay: Duration,
}

impl Faults for SlowSync {
    fn check(&mut self, op: FileOp, _: &Path) -> std::io::Result<()> {
        if matches!(op, FileOp::SyncFile | FileOp::SyncDir) {
            std::thread::sleep(self.delay);
        }
        Ok(())
    }
}

/// Per frame: 16 batches of 48 particles, about the default detector's 793 evaluations.
const BATCHES: u32 = 16;
const PARTICLES: usize = 48;

struct Figures {
    /// Longest and mean time the caller spent recording one frame (in the writer's calls).
    stall_max: Duration,
    stall_mean: Duration,
    /// Time the caller took no frame because the writer was a part behind.
    held_back: Duration,
    /// Most finished frames not yet on disk at once.
    peak_unwritten: usize,
    wall: Duration,
}

fn run(dir: &Path, frames: u64, rate: f64, delay: Duration, wait_each: bool) -> Result<Figures> {
    let meta = RunMeta { run: 1, w: 0.7, c1: 1.4, c2: 1.6, swarm_size: PARTICLES as u32, kv: vec![] };
    // The cell's defaults.
    let flush = Flush { candidate_group: 65_536, result_group: 1024, every: Duration::from_millis(2000) };
    let mut w = RunWriter::create(dir, meta, flush, true)?;
    w.inject_faults(Box::new(SlowSync { delay }));
    let particles: Vec<Grasp> = (0..PARTICLES).map(|i| Grasp::new(60.0 + i as f64, 80.0, 0.1 * i as f64, 20.0, 40.0)).collect();
    let scores: Vec<f32> = (0..PARTICLES).map(|i| i as f32 / PARTICLES as f32).collect();
    let (mut stall_max, mut stall_sum, mut held_back, mut peak) = (Duration::ZERO, Duration::ZERO, Duration::ZERO, 0);
    let start = Instant::now();
    for seq in 0..frames {
        // Frames come at `rate`; one that is due while the writer is a part behind waits.
        let due = start + Duration::from_secs_f64(seq as f64 / rate);
        std::thread::sleep(due.saturating_duration_since(Instant::now()));
        let t = Instant::now();
        while w.is_backlogged() {
            w.tick(false)?;
            std::thread::sleep(Duration::from_millis(1));
        }
        held_back += t.elapsed();
        let image = format!("img{seq}");
        let t = Instant::now();
        for it in 0..BATCHES {
            w.add_candidates(&CandidateBatch {
                frame: seq,
                image: &image,
                camera: 0,
                iteration: it,
                phase: "search",
                particles: &particles,
                scores: &scores,
                new_best: None,
            });
        }
        w.add_result(&outcome(seq, &image))?;
        if wait_each {
            w.wait()?;
        }
        let s = t.elapsed();
        stall_max = stall_max.max(s);
        stall_sum += s;
        peak = peak.max(w.unwritten());
    }
    w.finish()?;
    Ok(Figures { stall_max, stall_mean: stall_sum / frames as u32, held_back, peak_unwritten: peak, wall: start.elapsed() })
}

fn outcome(seq: u64, image: &str) -> FrameOutcome {
    FrameOutcome {
        seq,
        image: image.to_string(),
        path: format!("/data/{image}.png"),
        camera: 0,
        grasps: vec![],
        iterations: BATCHES as usize,
        evaluations: BATCHES as usize * PARTICLES,
        converged: false,
        latency_ms: 1.0,
        compute_ms: 1.0,
        verdict: None,
        error: None,
    }
}

pub fn run_bench(frames: u64, rate: f64, delays_ms: &[u64]) -> Result<()> {
    println!("store: {frames} frames at {rate} frames/s, {} candidate rows each, parts at the cell's defaults", BATCHES as usize * PARTICLES);
    println!(
        "{:>9} {:>22} {:>14} {:>14} {:>14} {:>10} {:>8}",
        "fsync+ms", "writes", "stall max ms", "stall mean ms", "held back ms", "peak held", "wall s"
    );
    for &d in delays_ms {
        for (label, wait_each) in [("background (the store)", false), ("waited where started", true)] {
            let dir = tempfile::tempdir()?;
            let f = run(dir.path(), frames, rate, Duration::from_millis(d), wait_each)?;
            println!(
                "{d:>9} {label:>22} {:>14.1} {:>14.2} {:>14.0} {:>10} {:>8.2}",
                f.stall_max.as_secs_f64() * 1e3,
                f.stall_mean.as_secs_f64() * 1e3,
                f.held_back.as_secs_f64() * 1e3,
                f.peak_unwritten,
                f.wall.as_secs_f64()
            );
        }
    }
    Ok(())
}

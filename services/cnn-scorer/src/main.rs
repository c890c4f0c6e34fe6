//! cnn-scorer: holds GraspingNet (CPU, or CUDA when available), caches the prepared frames the
//! orchestrator sends it, and answers each particle batch with one score per particle. The
//! batches waiting when it is free (of any frames) go through one forward pass together; a
//! patch's score does not depend on its neighbours in the pass (tested in grasp-model).

mod cache;
mod workers;

use cache::FrameCache;
use clap::Parser;
use grasp_core::{Grasp, RgbImage};
use grasp_model::{Cutting, GraspNet, PrecisionChoice, ScoreBuffers};
use grasp_service::{Idle, ServiceArgs, ServiceError};
use grasp_wire::codec::{get_grasps_exact, put_f32s};
use grasp_wire::messages::{ScoresHeader, WorkHeader, score_status, work_kind};
use grasp_wire::{Receiver, Sender, Transport, topics};
use std::path::PathBuf;
use std::sync::Arc;
use std::time::Duration;
use workers::{Batch, Done, Workers};

#[derive(Parser)]
#[command(name = "cnn-scorer", about = "Scores particle batches for a grasp cell (started by `grasp up`; start more to scale)")]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// Scorer id, unique in the cell (default: the process id).
    #[arg(long)]
    id: Option<String>,
    /// Checkpoint (overrides the cell config's `model`).
    #[arg(long, value_name = "FILE")]
    model: Option<PathBuf>,
    /// Cores to use (overrides `[scorer] threads`; 0 divides the cores among the cell's
    /// scorers). More than one on a CPU: a worker per core, one torch thread each.
    #[arg(long)]
    threads: Option<usize>,
}

fn main() {
    grasp_service::main("cnn-scorer", run)
}

struct Pending {
    header: WorkHeader,
    grasps: Vec<Grasp>,
}

fn run(args: &Args) -> Result<(), ServiceError> {
    let cfg = args.service.cell_config().map_err(ServiceError::Config)?;
    let model = args.model.clone().unwrap_or_else(|| cfg.model.clone());
    if model.as_os_str().is_empty() {
        return Err(ServiceError::Config("no model: set `model` in the cell config or pass --model".into()));
    }
    let bytes = std::fs::read(&model).map_err(|e| ServiceError::Config(format!("cannot read model {}: {e}", model.display())))?;
    let fingerprint = grasp_core::rng::fnv1a64(&bytes);
    let mut net = GraspNet::load(&model).map_err(|e| ServiceError::Config(e.to_string()))?;
    if net.refines() {
        // The cell's scorer protocol carries scores only.
        tracing::warn!(model = %model.display(), "the model has a refinement head: a cell does not apply it (grasp eval, detect and an in-process live do)");
    }
    let choice: PrecisionChoice = cfg.scorer.precision.parse().map_err(|e| ServiceError::Config(format!("[scorer] precision: {e}")))?;
    net.choose_precision(choice).map_err(|e| ServiceError::Config(format!("{}: {e}", model.display())))?;
    let threads = match args.threads.unwrap_or(cfg.scorer.threads) {
        0 => (std::thread::available_parallelism().map_or(1, |n| n.get()) / cfg.scorers).max(1),
        n => n,
    };
    // More than one core: a worker per core, one torch thread each (see workers.rs); one
    // core (or CUDA): passes on this thread, with the torch threads and cutting pool it has.
    let mut workers = match threads {
        n if n > 1 && net.device() == tch::Device::Cpu => Some(Workers::start(&net, n).map_err(ServiceError::Failed)?),
        _ => {
            tch::set_num_threads(threads as i32);
            let _ = rayon::ThreadPoolBuilder::new().num_threads(threads).build_global();
            None
        }
    };
    let id = args.id.clone().unwrap_or_else(|| std::process::id().to_string());
    let t = grasp_transport::join(&cfg, &format!("{}{id}", topics::SCORER_NODE_PREFIX))?;
    let mut work = t.receiver::<WorkHeader>(&topics::work(&id), topics::WORK_QOS)?;
    let mut scores = t.sender::<ScoresHeader>(&topics::scores(&id), topics::SCORES_QOS)?;
    tracing::info!(cell = cfg.cell, id, model = %model.display(), fingerprint = format!("{fingerprint:016x}"), threads, device = ?net.device(), precision = %net.precision(), "cnn-scorer ready");

    let mut cache = FrameCache::new(cfg.scorer.cache_frames);
    let mut pending: Vec<Pending> = Vec::new();
    let mut replies: Vec<(ScoresHeader, Vec<f32>)> = Vec::new();
    let mut buffers = ScoreBuffers::default();
    // One thread: cut on it (a one-thread rayon pool only adds a hand-off per batch).
    let cutting = if threads > 1 { Cutting::Parallel } else { Cutting::Serial };
    let mut idle =
        Idle::new(Duration::from_micros(100), Duration::from_micros(cfg.scorer.idle_sleep_us), Duration::from_micros(cfg.scorer.idle_sleep_max_us));
    // Asked to stop: no new work is taken, but the batches already taken are scored and
    // answered before exiting, so stopping a scorer (scaling down) sends none of them elsewhere.
    let mut stopping = false;
    loop {
        while !stopping && pending.len() < cfg.scorer.max_merged_batches {
            let got = work.recv(|h, p| take(h, p, &mut cache, &mut pending, &mut replies, fingerprint))?;
            if got.is_none() {
                break;
            }
        }
        match workers.as_mut() {
            Some(w) => {
                if !pending.is_empty() && w.has_idle() {
                    let batches = with_frames(&mut cache, &mut pending, &mut replies, fingerprint);
                    if !batches.is_empty() {
                        w.submit(batches);
                    }
                }
                while let Some(d) = w.next_done(Duration::ZERO) {
                    answer(d, &mut replies, fingerprint);
                }
            }
            None if !pending.is_empty() => score(&net, &mut cache, &mut pending, &mut buffers, cutting, &mut replies, fingerprint),
            None => {}
        }
        if replies.is_empty() {
            match workers.as_mut().filter(|w| !w.has_idle() || (stopping && w.busy() > 0)) {
                // Every worker computes (or, stopping, some still do): new work could only
                // queue, so wait for a pass to end (new batches merge meanwhile), checking for a
                // stop first.
                Some(w) => {
                    stopping |= t.wait(Duration::ZERO).is_err();
                    if let Some(d) = w.next_done(Duration::from_micros(cfg.scorer.idle_sleep_max_us)) {
                        answer(d, &mut replies, fingerprint);
                    }
                }
                None if stopping => {
                    if pending.is_empty() {
                        return Ok(());
                    }
                }
                None => stopping = idle.pause(&t).is_err(),
            }
            if replies.is_empty() {
                continue;
            }
        }
        idle.worked();
        // A pass's replies travel together over a network (one bundle), sent before anything
        // waits on the orchestrator's next batches.
        let held = replies.len();
        for (h, s) in replies.drain(..) {
            send_reply(&t, &mut scores, &h, &s);
        }
        if let Err(e) = scores.flush() {
            tracing::error!("sending scores: {e}");
        }
        if stopping {
            tracing::info!(batches = held, "stopping: answered the batches it held");
        }
    }
}

/// Handles one work message: frames are cached or forgotten at once, batches queue for the
/// next forward pass (or are answered UNKNOWN_FRAME).
fn take(h: &WorkHeader, p: &[u8], cache: &mut FrameCache, pending: &mut Vec<Pending>, replies: &mut Vec<(ScoresHeader, Vec<f32>)>, model: u64) {
    let key = (h.run, h.frame);
    let reply = |status| reply_to(h, status, 0, 0, model);
    match h.kind {
        work_kind::FRAME => match RgbImage::from_raw(h.width as usize, h.height as usize, p.to_vec()) {
            Some(img) => cache.insert(key, img),
            None => tracing::error!(frame = h.frame, "frame payload is not {}x{} RGB; ignored", h.width, h.height),
        },
        work_kind::FORGET => cache.remove(key),
        work_kind::BATCH => {
            // The count is checked against the payload before anything is allocated.
            let mut grasps = Vec::new();
            if !get_grasps_exact(h.n, p, &mut grasps) {
                tracing::warn!(batch = h.batch, n = h.n, bytes = p.len(), "batch payload does not hold its particle count; rejected");
                replies.push((reply(score_status::REJECTED), Vec::new()));
            } else if cache.contains(key) {
                cache.touch(key);
                pending.push(Pending { header: *h, grasps });
            } else {
                replies.push((reply(score_status::UNKNOWN_FRAME), Vec::new()));
            }
        }
        k => tracing::error!("unknown work kind {k}; ignored"),
    }
}

/// One forward pass over every pending batch, on this thread.
fn score(
    net: &GraspNet,
    cache: &mut FrameCache,
    pending: &mut Vec<Pending>,
    buffers: &mut ScoreBuffers,
    cutting: Cutting,
    replies: &mut Vec<(ScoresHeader, Vec<f32>)>,
    model: u64,
) {
    let batches = with_frames(cache, pending, replies, model);
    if !batches.is_empty() {
        answer(workers::pass(net, batches, cutting, buffers), replies, model);
    }
}

/// The pending batches with their frames. A frame evicted from the cache after its batch was
/// queued (more frames in flight than `cache_frames`) is answered UNKNOWN_FRAME, and the
/// orchestrator sends the frame again.
fn with_frames(cache: &mut FrameCache, pending: &mut Vec<Pending>, replies: &mut Vec<(ScoresHeader, Vec<f32>)>, model: u64) -> Vec<Batch> {
    pending
        .drain(..)
        .filter_map(|b| match cache.get((b.header.run, b.header.frame)) {
            Some(frame) => Some(Batch { header: b.header, grasps: b.grasps, frame: Arc::clone(frame) }),
            None => {
                replies.push((reply_to(&b.header, score_status::UNKNOWN_FRAME, 0, 0, model), Vec::new()));
                None
            }
        })
        .collect()
}

/// The replies of a finished pass.
fn answer(d: Done, replies: &mut Vec<(ScoresHeader, Vec<f32>)>, model: u64) {
    let total: usize = d.batches.iter().map(|b| b.grasps.len()).sum();
    let mut from = 0;
    for b in &d.batches {
        let n = b.grasps.len();
        let busy = d.busy_ns * n as u64 / total.max(1) as u64;
        replies.push((reply_to(&b.header, score_status::OK, n, busy, model), d.scores[from..from + n].to_vec()));
        from += n;
    }
}

fn reply_to(h: &WorkHeader, status: u32, n: usize, busy_ns: u64, model: u64) -> ScoresHeader {
    ScoresHeader { status, n: n as u32, run: h.run, frame: h.frame, batch: h.batch, model, busy_ns }
}

/// Sends one reply, waiting while the orchestrator has no room. Once the process is asked to
/// stop, it waits at most a second more: the orchestrator sends again what was not answered.
fn send_reply(t: &impl Transport, out: &mut impl Sender<ScoresHeader>, h: &ScoresHeader, s: &[f32]) {
    let mut deadline = None;
    loop {
        if out.receivers() == 0 {
            // The orchestrator is gone (or restarting): it resends what it still needs.
            return;
        }
        match out.send_coalesced(h, s.len() * 4, |buf| put_f32s(buf, s)) {
            Ok(n) if n > 0 => return,
            Ok(_) => {
                if t.wait(Duration::from_micros(50)).is_err() {
                    let until = *deadline.get_or_insert_with(|| std::time::Instant::now() + Duration::from_secs(1));
                    if std::time::Instant::now() > until {
                        return;
                    }
                    std::thread::sleep(Duration::from_micros(50));
                }
            }
            Err(e) => {
                tracing::error!("sending scores of batch {}: {e}", h.batch);
                return;
            }
        }
    }
}

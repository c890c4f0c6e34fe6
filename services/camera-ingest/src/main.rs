//! camera-ingest: waits for jobs and replays each job's source folder as frames, stamped with
//! (run, camera, sequence, source id, time), as fast as preprocess accepts them or at the job's
//! rate. An image that cannot be read becomes an UNREADABLE frame naming the file, so the run
//! reports it and goes on.

mod live;
mod message;

use clap::Parser;
use grasp_data::frame_source::frames_in;
use grasp_service::{Idle, ServiceArgs, ServiceError};
use grasp_wire::job::{JobSpec, frame_key};
use grasp_wire::messages::{FrameHeader, JobHeader};
use grasp_wire::{Receiver, Sender, Stop, Transport, topics};
use message::{FrameMessage, SentBackgrounds};
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(name = "camera-ingest", about = "Replays image folders into a grasp cell as frames (started by `grasp up`)")]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
    /// This camera's id: it replays the jobs that name it (a one-camera job names camera 0).
    #[arg(long, default_value_t = 0)]
    camera: u32,
    /// Folder this camera replays, instead of the job's (a camera host's own images).
    #[arg(long, value_name = "DIR")]
    source: Option<String>,
}

fn main() {
    grasp_service::main("camera-ingest", run)
}

fn run(args: &Args) -> Result<(), ServiceError> {
    let cfg = args.service.cell_config().map_err(ServiceError::Config)?;
    let t = grasp_transport::join(&cfg, &topics::ingest_node(args.camera))?;
    let mut jobs = t.receiver::<JobHeader>(topics::JOBS, topics::JOBS_QOS)?;
    let mut frames = t.sender::<FrameHeader>(topics::FRAMES, topics::FRAMES_QOS)?;
    tracing::info!(cell = cfg.cell, camera = args.camera, "camera-ingest ready");
    let mut idle = Idle::new(Duration::from_micros(50), Duration::from_millis(1), Duration::from_millis(5));
    loop {
        let job = jobs.recv(|_, payload| serde_json::from_slice::<JobSpec>(payload))?;
        match job {
            Some(Ok(job)) if !job.cameras().contains(&args.camera) => {
                tracing::info!(run = job.run, camera = args.camera, "the job is for other cameras");
            }
            Some(Ok(mut job)) => {
                idle.worked();
                job.camera = args.camera;
                if let Some(s) = &args.source {
                    job.source = s.clone();
                }
                if replay(&t, &mut frames, &job).is_err() {
                    return Ok(());
                }
            }
            Some(Err(e)) => tracing::error!("ignoring a malformed job: {e}"),
            None => {
                if idle.pause(&t).is_err() {
                    return Ok(());
                }
            }
        }
    }
}

/// One job's frames, then the END marker. `Err(Stop)` when the process was asked to stop.
fn replay(t: &impl Transport, out: &mut impl Sender<FrameHeader>, job: &JobSpec) -> Result<(), Stop> {
    let items = match frames_in(std::path::Path::new(&job.source)) {
        Ok(items) => items,
        Err(e) => {
            // A job whose source cannot be listed still ends, so `grasp run` reports it.
            tracing::error!(run = job.run, "cannot list frames: {e}");
            Vec::new()
        }
    };
    tracing::info!(run = job.run, frames = items.len(), source = job.source, live = job.live, "replaying");
    if job.live {
        return live::replay_live(t, out, job, &items);
    }
    let period = (job.rate_hz > 0.0).then(|| Duration::from_secs_f64(1.0 / job.rate_hz));
    let start = Instant::now();
    let backgrounds = grasp_data::BackgroundCache::default();
    let mut sent = SentBackgrounds::new();
    // Sends preprocess refused for want of room: how often back-pressure made this replay wait.
    let mut refused = 0u64;
    // A resumed run: frames already on disk are not sent again.
    let skip: std::collections::HashSet<u64> = job.skip_frames.iter().copied().collect();
    for (seq, item) in items.iter().enumerate() {
        if skip.contains(&frame_key(job.camera, seq as u64)) {
            continue;
        }
        if let Some(p) = period {
            let due = start + p * seq as u32;
            while Instant::now() < due {
                t.wait(due.saturating_duration_since(Instant::now()).min(Duration::from_millis(5)))?;
            }
        }
        let born = Instant::now();
        let frame = FrameMessage::load(job, frame_key(job.camera, seq as u64), item, &backgrounds);
        refused += deliver(t, out, &frame, born, &mut sent)?;
    }
    refused += deliver(t, out, &FrameMessage::end(job, items.len() as u64, 0), Instant::now(), &mut sent)?;
    tracing::info!(run = job.run, frames = items.len(), refused, "replayed");
    Ok(())
}

/// Sends once preprocess is connected and has room: its full buffer is the back-pressure that
/// paces the replay.
/// The frame's age is what this process held it, from `born` (before it was read) to the send.
/// Returns how many sends were refused (preprocess had no room) before one went through.
fn deliver(
    t: &impl Transport,
    out: &mut impl Sender<FrameHeader>,
    frame: &FrameMessage,
    born: Instant,
    sent: &mut SentBackgrounds,
) -> Result<u64, Stop> {
    let mut refused = 0;
    let seq = frame.header.seq;
    let mut warned = Instant::now();
    // Waiting on a full buffer is most of a replay: back off instead of polling hot.
    let mut idle = Idle::new(Duration::ZERO, Duration::from_micros(100), Duration::from_millis(5));
    loop {
        if out.receivers() > 0 {
            match frame.send(out, born.elapsed().as_nanos() as u64, sent) {
                Ok(n) if n > 0 => return Ok(refused),
                Ok(_) => refused += 1,
                Err(e) => tracing::error!("sending frame {seq}: {e}"),
            }
        } else if warned.elapsed() > Duration::from_secs(5) {
            tracing::warn!("waiting for preprocess to connect");
            warned = Instant::now();
        }
        idle.pause(t)?;
    }
}

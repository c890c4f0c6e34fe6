//! Live mode: the camera runs at the job's rate whatever the cell's pace. The frame that waits
//! for room is always the newest: a newer frame replaces it, and the replaced one counts as
//! dropped (reported in the END marker). Batch mode (`replay`) instead sends every frame,
//! paced by back-pressure.

use crate::deliver;
use crate::message::{FrameMessage, SentBackgrounds};
use grasp_data::frame_source::FrameItem;
use grasp_wire::job::{JobSpec, frame_key};
use grasp_wire::messages::FrameHeader;
use grasp_wire::{Sender, Stop, Transport};
use std::time::{Duration, Instant};

pub fn replay_live(t: &impl Transport, out: &mut impl Sender<FrameHeader>, job: &JobSpec, items: &[FrameItem]) -> Result<(), Stop> {
    let period = Duration::from_secs_f64(1.0 / job.rate_hz.max(1e-3));
    let backgrounds = grasp_data::BackgroundCache::default();
    // A replaced frame's background counts as sent only once some frame carried it.
    let mut sent_backgrounds = SentBackgrounds::new();
    let start = Instant::now();
    let mut held: Option<(FrameMessage, Instant)> = None;
    let (mut next, mut sent, mut dropped) = (0usize, 0u64, 0u32);
    loop {
        if next < items.len() && Instant::now() >= start + period * next as u32 {
            let born = Instant::now();
            let frame = FrameMessage::load(job, frame_key(job.camera, next as u64), &items[next], &backgrounds);
            if held.replace((frame, born)).is_some() {
                dropped += 1;
            }
            next += 1;
        }
        if let Some((frame, born)) = &held
            && out.receivers() > 0
            && frame.send(out, born.elapsed().as_nanos() as u64, &mut sent_backgrounds).unwrap_or(0) > 0
        {
            sent += 1;
            held = None;
            continue;
        }
        if next >= items.len() && held.is_none() {
            break;
        }
        let due = start + period * next as u32;
        t.wait(due.saturating_duration_since(Instant::now()).clamp(Duration::from_micros(100), Duration::from_millis(2)))?;
    }
    tracing::info!(run = job.run, camera = job.camera, sent, dropped, "live replay done");
    deliver(t, out, &FrameMessage::end(job, sent, dropped), Instant::now(), &mut sent_backgrounds).map(|_| ())
}

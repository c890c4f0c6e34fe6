//! preprocess: each frame's object estimate (Otsu on the difference to the background),
//! the 300 x 300 crop around it scaled to 224 x 224, and the swarm prior — the core's
//! `prepare`, the same call `grasp eval` makes in-process.

use clap::Parser;
use grasp_core::config::DetectorConfig;
use grasp_core::preprocess::{Threads, prepare_input};
use grasp_core::{InputChannels, RgbImage};
use grasp_service::{Idle, ServiceArgs, ServiceError};
use grasp_wire::codec::bytes_to_rects;
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{FrameHeader, JobHeader, PreparedHeader, frame_status};
use grasp_wire::{Receiver, Sender, Transport, sections, topics};
use std::collections::HashMap;
use std::sync::Arc;
use std::time::{Duration, Instant};

#[derive(Parser)]
#[command(name = "preprocess", about = "Prepares a grasp cell's frames for the swarm (started by `grasp up`)")]
struct Args {
    #[command(flatten)]
    service: ServiceArgs,
}

fn main() {
    grasp_service::main("preprocess", run)
}

fn run(args: &Args) -> Result<(), ServiceError> {
    let cfg = args.service.cell_config().map_err(ServiceError::Config)?;
    let t = grasp_transport::join(&cfg, topics::PREPROCESS_NODE)?;
    let mut jobs = t.receiver::<JobHeader>(topics::JOBS, topics::JOBS_QOS)?;
    let mut frames = t.receiver::<FrameHeader>(topics::FRAMES, topics::FRAMES_QOS)?;
    let mut out = t.sender::<PreparedHeader>(topics::PREPARED, topics::PREPARED_QOS)?;
    let mut detectors: HashMap<u64, (DetectorConfig, InputChannels)> = HashMap::new();
    let mut cameras_left: HashMap<u64, usize> = HashMap::new();
    // A prepared frame the orchestrator had no room for yet: held (and no new frame taken)
    // until it goes, which passes the back-pressure on to ingest.
    let mut held: Option<(PreparedHeader, Vec<u8>, Instant)> = None;
    let mut backgrounds = Backgrounds::new();
    let mut idle = Idle::new(Duration::from_micros(50), Duration::from_micros(200), Duration::from_millis(2));
    // While a prepared frame waits for room, the orchestrator already holds the frame before
    // it in its one-frame buffer and takes one about every 30 ms: checking every 2 ms would be
    // a dozen wake-ups per frame on a scorer's core, for nothing.
    let mut held_idle = Idle::new(Duration::ZERO, Duration::from_millis(1), Duration::from_millis(8));
    tracing::info!(cell = cfg.cell, "preprocess ready");
    loop {
        // Jobs first: a job is published to every stage at once, so draining jobs before
        // frames guarantees a run's config is known before its first frame.
        while let Some(job) = jobs.recv(|_, p| serde_json::from_slice::<JobSpec>(p))? {
            match job {
                Ok(j) => {
                    cameras_left.insert(j.run, j.cameras().len());
                    detectors.insert(j.run, (j.detector, j.input));
                }
                Err(e) => tracing::error!("ignoring a malformed job: {e}"),
            }
        }
        if let Some((h, p, since)) = &held {
            // The frame's age grows by what this process held it: preparing, then waiting.
            let h = &PreparedHeader { age_ns: h.age_ns + since.elapsed().as_nanos() as u64, ..*h };
            if out.receivers() > 0 && out.send_bytes(h, p)? > 0 {
                // A run's config goes once every camera's replay has ended.
                if h.status == frame_status::END {
                    let left = cameras_left.entry(h.run).or_insert(1);
                    *left = left.saturating_sub(1);
                    if *left == 0 {
                        cameras_left.remove(&h.run);
                        detectors.remove(&h.run);
                    }
                }
                held = None;
                idle.worked();
                held_idle.worked();
            } else if held_idle.pause(&t).is_err() {
                return Ok(());
            }
            continue;
        }
        let prepared = frames.recv(|h, p| {
            let received = Instant::now();
            (prepare_frame(h, p, &detectors, &mut backgrounds), received)
        })?;
        match prepared {
            Some(((h, p), received)) => {
                held = Some((h, p, received));
                idle.worked();
            }
            None => {
                if idle.pause(&t).is_err() {
                    return Ok(());
                }
            }
        }
    }
}

/// Backgrounds received, by (run, camera, key): a camera sends each one with the first frame
/// of a run that uses it (`FrameHeader::background_key`); kept until that camera's END.
type Backgrounds = HashMap<(u64, u32, u64), Arc<RgbImage>>;

/// The prepared message for one frame message (a failed frame keeps its source and error).
fn prepare_frame(
    h: &FrameHeader,
    payload: &[u8],
    detectors: &HashMap<u64, (DetectorConfig, InputChannels)>,
    backgrounds: &mut Backgrounds,
) -> (PreparedHeader, Vec<u8>) {
    let t0 = Instant::now();
    let mut out =
        PreparedHeader { run: h.run, seq: h.seq, age_ns: h.age_ns, camera: h.camera, status: h.status, dropped: h.dropped, ..Default::default() };
    if h.status == frame_status::END {
        backgrounds.retain(|&(run, camera, _), _| (run, camera) != (h.run, h.camera));
        return (out, Vec::new());
    }
    let sec = |i| sections::get(payload, &h.sections, i);
    let id = sec(FrameHeader::SOURCE_ID).map(|b| String::from_utf8_lossy(b).to_string()).unwrap_or_default();
    let path = sec(FrameHeader::SOURCE_PATH).map(|b| b.to_vec()).unwrap_or_default();
    let labels = sec(FrameHeader::LABELS).map(|b| b.to_vec()).unwrap_or_default();
    let fail = |mut out: PreparedHeader, err: String| {
        out.status = frame_status::UNREADABLE;
        let parts: [&[u8]; 5] = [b"", &labels, id.as_bytes(), &path, err.as_bytes()];
        let buf;
        (out.sections, buf) = sections::pack(&parts);
        (out, buf)
    };
    if h.status != frame_status::OK {
        let err = sec(FrameHeader::ERROR).map(|b| String::from_utf8_lossy(b).to_string()).unwrap_or_else(|e| e);
        return fail(out, err);
    }
    let (w, hgt) = (h.width as usize, h.height as usize);
    // Kept before anything else can fail this frame: later frames count on it.
    let key = (h.run, h.camera, h.background_key);
    let background = match sec(FrameHeader::BACKGROUND) {
        Ok(b) if !b.is_empty() => RgbImage::from_raw(w, hgt, b.to_vec()).map(Arc::new).inspect(|b| {
            if h.background_key != 0 {
                backgrounds.insert(key, b.clone());
            }
        }),
        _ if h.background_key != 0 => match backgrounds.get(&key) {
            Some(b) => Some(b.clone()),
            None => return fail(out, format!("frame {} ({id}): its background (key {:x}) never reached preprocess", h.seq, h.background_key)),
        },
        _ => None,
    };
    let Some((det, input)) = detectors.get(&h.run) else {
        return fail(out, format!("no job {} known to preprocess", h.run));
    };
    let image = match sec(FrameHeader::IMAGE).ok().and_then(|b| RgbImage::from_raw(w, hgt, b.to_vec())) {
        Some(i) => i,
        None => return fail(out, format!("frame {} ({id}): image section is not {w}x{hgt} RGB", h.seq)),
    };
    let positives = bytes_to_rects(&labels);
    let center = match det.center_source(&positives) {
        Ok(c) => c,
        Err(e) => return fail(out, format!("{id}: {e}")),
    };
    let depth = match sec(FrameHeader::DEPTH) {
        Ok([]) | Err(_) => None,
        Ok(b) => match grasp_wire::codec::depth_from_bytes(w, hgt, b) {
            Some(d) => Some(d),
            None => return fail(out, format!("frame {} ({id}): depth section of {} bytes is not {w}x{hgt} f32", h.seq, b.len())),
        },
    };
    // One thread: in a cell the other cores are the scorers'.
    let frame = match prepare_input(&image, depth.as_ref(), *input, background.as_deref(), center, Threads::One) {
        Ok(f) => f,
        Err(e) => return fail(out, format!("{id}: {e}")),
    };
    out.width = frame.image.width as u32;
    out.height = frame.image.height as u32;
    out.origin = [frame.transform.origin.x, frame.transform.origin.y];
    out.scale = frame.transform.scale;
    let p = frame.prior;
    out.prior = [p.center.x, p.center.y, p.radius, p.size, p.frame_width, p.frame_height];
    let parts: [&[u8]; 5] = [&frame.image.data, &labels, id.as_bytes(), &path, b""];
    let buf;
    (out.sections, buf) = sections::pack(&parts);
    out.prep_ns = t0.elapsed().as_nanos() as u64;
    (out, buf)
}

#[cfg(test)]
mod tests {
    use super::*;

    const W: usize = 64;
    const H: usize = 48;

    /// An OK frame of camera 2 in run 7, with the background's bytes or only its key.
    fn frame(seq: u64, with_background: bool) -> (FrameHeader, Vec<u8>) {
        let image = RgbImage::filled(W, H, [200, 200, 200]);
        let bg = RgbImage::filled(W, H, [90, 90, 90]);
        let parts: [&[u8]; 7] = [&image.data, if with_background { &bg.data } else { b"" }, b"", b"pcd0001", b"", b"", b""];
        let mut h = FrameHeader {
            run: 7,
            seq,
            camera: 2,
            status: frame_status::OK,
            width: W as u32,
            height: H as u32,
            background_key: 0x51,
            ..Default::default()
        };
        let payload;
        (h.sections, payload) = sections::pack(&parts);
        (h, payload)
    }

    fn error_of(out: &(PreparedHeader, Vec<u8>)) -> String {
        String::from_utf8_lossy(sections::get(&out.1, &out.0.sections, PreparedHeader::ERROR).unwrap()).to_string()
    }

    #[test]
    fn a_background_is_kept_for_the_cameras_later_frames_until_its_end() {
        let detectors: HashMap<u64, (DetectorConfig, InputChannels)> = [(7, (DetectorConfig::default(), InputChannels::Rgb))].into();
        let mut backgrounds = Backgrounds::new();
        let (h, p) = frame(0, true);
        prepare_frame(&h, &p, &detectors, &mut backgrounds);
        assert_eq!(backgrounds.len(), 1, "the first frame's background is kept");
        let (h, p) = frame(1, false);
        let out = prepare_frame(&h, &p, &detectors, &mut backgrounds);
        assert!(!error_of(&out).contains("background"), "a later frame finds it: {}", error_of(&out));
        // Camera 2's END ends run 7's backgrounds of that camera.
        let end = FrameHeader { run: 7, camera: 2, status: frame_status::END, ..Default::default() };
        prepare_frame(&end, &[], &detectors, &mut backgrounds);
        assert!(backgrounds.is_empty());
        let (h, p) = frame(2, false);
        let out = prepare_frame(&h, &p, &detectors, &mut backgrounds);
        assert_eq!(out.0.status, frame_status::UNREADABLE);
        let e = error_of(&out);
        assert!(e.contains("frame 2 (pcd0001)") && e.contains("background") && e.contains("never reached preprocess"), "{e}");
    }
}

//! A frame ready to send. Its sections stay where they were loaded until a send writes them
//! straight into the transport's buffer (shared memory over iceoryx2): a camera frame with its
//! background and depth is ~3 MB, and packing it into a payload first cost a 3 MB allocation,
//! its zeroing and a copy per frame (with page faults: 4% of a pipeline run's CPU in perf).
//! Its background goes only with the first frame of the run that uses it ([`SentBackgrounds`]).

use grasp_data::dataset::BackgroundCache;
use grasp_data::frame_source::FrameItem;
use grasp_wire::codec::{depth_to_bytes, rects_to_bytes};
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{FrameHeader, frame_status};
use grasp_wire::{Sender, WireError, sections};
use std::collections::HashSet;
use std::sync::Arc;

/// The backgrounds that preprocess already has for this run and camera: one replay's.
pub type SentBackgrounds = HashSet<u64>;

/// A background's key: the shared image's address, which is stable while the replay's
/// background cache holds it, and never 0.
fn background_key(b: &Arc<grasp_core::RgbImage>) -> u64 {
    Arc::as_ptr(b) as usize as u64 | 1
}

#[derive(Default)]
pub struct FrameMessage {
    pub header: FrameHeader,
    image: Vec<u8>,
    background: Option<Arc<grasp_core::RgbImage>>,
    labels: Vec<u8>,
    id: String,
    path: String,
    error: String,
    depth: Vec<u8>,
}

impl FrameMessage {
    /// Frame `seq` of `job` from `item`; an image that cannot be read becomes an UNREADABLE
    /// frame naming the file and the reason.
    pub fn load(job: &JobSpec, seq: u64, item: &FrameItem, backgrounds: &BackgroundCache) -> FrameMessage {
        let mut m = FrameMessage {
            header: FrameHeader { run: job.run, seq, camera: job.camera, ..Default::default() },
            id: item.id.clone(),
            path: item.path.display().to_string(),
            ..Default::default()
        };
        match item.load_rgbd(backgrounds, job.input.needs_depth()) {
            Ok(s) => {
                m.header.status = frame_status::OK;
                (m.header.width, m.header.height) = (s.image.width as u32, s.image.height as u32);
                m.image = s.image.data;
                m.background = if job.detector.use_backgrounds { s.background } else { None };
                m.header.background_key = m.background.as_ref().map_or(0, background_key);
                m.labels = rects_to_bytes(&s.positives);
                m.depth = s.depth.as_ref().map_or_else(Vec::new, depth_to_bytes);
            }
            Err(e) => {
                tracing::warn!(run = job.run, file = m.path, "unreadable frame: {e}");
                m.header.status = frame_status::UNREADABLE;
                m.error = e.to_string();
            }
        }
        m
    }

    /// The END marker of `job` after `frames` frames, with the frames a live replay dropped.
    pub fn end(job: &JobSpec, frames: u64, dropped: u32) -> FrameMessage {
        let header = FrameHeader { run: job.run, seq: frames, camera: job.camera, status: frame_status::END, dropped, ..Default::default() };
        FrameMessage { header, ..Default::default() }
    }

    /// The sections in [`FrameHeader`]'s order, with or without the background's bytes.
    fn parts(&self, with_background: bool) -> [&[u8]; 7] {
        let bg = self.background.as_ref().filter(|_| with_background).map_or(&[][..], |b| &b.data[..]);
        [&self.image, bg, &self.labels, self.id.as_bytes(), self.path.as_bytes(), self.error.as_bytes(), &self.depth]
    }

    /// Sends the frame with its age so far, filling the transport's buffer in place, and its
    /// background's bytes only if `sent` does not have them yet; the number of receivers
    /// reached (0: none had room, try again).
    /// The header's section lengths are set here, per send, since the background's depend on
    /// `sent`.
    pub fn send(&self, out: &mut impl Sender<FrameHeader>, age_ns: u64, sent: &mut SentBackgrounds) -> Result<usize, WireError> {
        let key = self.header.background_key;
        let with_background = key != 0 && !sent.contains(&key);
        let parts = self.parts(with_background);
        let header = FrameHeader { age_ns, sections: sections::lens(&parts), ..self.header };
        let n = out.send(&header, sections::total(&header.sections), |buf| sections::write(buf, &parts))?;
        if n > 0 && with_background {
            sent.insert(key);
        }
        Ok(n)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A transport end that records what was sent, and has room only when told.
    struct Recorder {
        room: bool,
        sent: Vec<(FrameHeader, Vec<u8>)>,
    }

    impl Sender<FrameHeader> for Recorder {
        fn send(&mut self, header: &FrameHeader, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
            if !self.room {
                return Ok(0);
            }
            let mut buf = vec![0; len];
            fill(&mut buf);
            self.sent.push((*header, buf));
            Ok(1)
        }

        fn receivers(&self) -> usize {
            1
        }
    }

    fn frame(seq: u64, background: &Arc<grasp_core::RgbImage>) -> FrameMessage {
        FrameMessage {
            header: FrameHeader {
                seq,
                status: frame_status::OK,
                width: 4,
                height: 3,
                background_key: background_key(background),
                ..Default::default()
            },
            image: vec![seq as u8; 4 * 3 * 3],
            background: Some(background.clone()),
            id: format!("f{seq}"),
            ..Default::default()
        }
    }

    #[test]
    fn a_background_goes_with_the_first_frame_that_reaches_preprocess_only() {
        let bg = Arc::new(grasp_core::RgbImage::filled(4, 3, [9, 8, 7]));
        let mut out = Recorder { room: false, sent: Vec::new() };
        let mut sent = SentBackgrounds::new();
        // No room: nothing went, so the background is still to be sent.
        assert_eq!(frame(0, &bg).send(&mut out, 5, &mut sent).unwrap(), 0);
        assert!(sent.is_empty());
        out.room = true;
        for seq in 0..3 {
            assert_eq!(frame(seq, &bg).send(&mut out, 5, &mut sent).unwrap(), 1);
        }
        let bg_bytes = |out: &Recorder, i: usize| {
            let (h, p) = &out.sent[i];
            sections::get(p, &h.sections, FrameHeader::BACKGROUND).unwrap().len()
        };
        assert_eq!((bg_bytes(&out, 0), bg_bytes(&out, 1), bg_bytes(&out, 2)), (36, 0, 0));
        for (h, p) in &out.sent {
            assert_eq!((h.age_ns, h.background_key), (5, background_key(&bg)));
            assert_eq!(sections::get(p, &h.sections, FrameHeader::IMAGE).unwrap(), &[h.seq as u8; 36][..]);
        }
        // Another replay (a new set) sends it again.
        frame(3, &bg).send(&mut out, 5, &mut SentBackgrounds::new()).unwrap();
        assert_eq!(bg_bytes(&out, 3), 36);
    }
}

//! A frame ready to send. Its sections stay where they were loaded until a send writes them
//! straight into the transport's buffer (shared memory over iceoryx2): a camera frame with its
//! background and depth is ~3 MB, and packing it into a payload first cost a 3 MB allocation,
//! its zeroing and a copy per frame (with page faults: 4% of a pipeline run's CPU in perf).

use grasp_data::dataset::BackgroundCache;
use grasp_data::frame_source::FrameItem;
use grasp_wire::codec::{depth_to_bytes, rects_to_bytes};
use grasp_wire::job::JobSpec;
use grasp_wire::messages::{FrameHeader, frame_status};
use grasp_wire::{Sender, WireError, sections};
use std::sync::Arc;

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
            image: Vec::new(),
            background: None,
            labels: Vec::new(),
            id: item.id.clone(),
            path: item.path.display().to_string(),
            error: String::new(),
            depth: Vec::new(),
        };
        match item.load_rgbd(backgrounds, job.input.needs_depth()) {
            Ok(s) => {
                m.header.status = frame_status::OK;
                (m.header.width, m.header.height) = (s.image.width as u32, s.image.height as u32);
                m.image = s.image.data;
                m.background = if job.detector.use_backgrounds { s.background } else { None };
                m.labels = rects_to_bytes(&s.positives);
                m.depth = s.depth.as_ref().map_or_else(Vec::new, depth_to_bytes);
            }
            Err(e) => {
                tracing::warn!(run = job.run, file = m.path, "unreadable frame: {e}");
                m.header.status = frame_status::UNREADABLE;
                m.error = e.to_string();
            }
        }
        m.header.sections = sections::lens(&m.parts());
        m
    }

    /// The END marker of `job` after `frames` frames, with the frames a live replay dropped.
    pub fn end(job: &JobSpec, frames: u64, dropped: u32) -> FrameMessage {
        let header = FrameHeader { run: job.run, seq: frames, camera: job.camera, status: frame_status::END, dropped, ..Default::default() };
        FrameMessage {
            header,
            image: Vec::new(),
            background: None,
            labels: Vec::new(),
            id: String::new(),
            path: String::new(),
            error: String::new(),
            depth: Vec::new(),
        }
    }

    /// The sections in [`FrameHeader`]'s order.
    fn parts(&self) -> [&[u8]; 7] {
        let bg = self.background.as_ref().map_or(&[][..], |b| &b.data[..]);
        [&self.image, bg, &self.labels, self.id.as_bytes(), self.path.as_bytes(), self.error.as_bytes(), &self.depth]
    }

    /// Sends the frame under `header` (this frame's, restamped), filling the transport's buffer
    /// in place; the number of receivers reached (0: none had room, try again).
    pub fn send(&self, out: &mut impl Sender<FrameHeader>, header: &FrameHeader) -> Result<usize, WireError> {
        let parts = self.parts();
        out.send(header, sections::total(&self.header.sections), |buf| sections::write(buf, &parts))
    }
}

//! Prepared frames in: each becomes a swarm in every run of the job that still wants it, or a
//! failed frame; each camera's END tells how many frames the job has.

use crate::orchestrator::Orchestrator;
use crate::shared::{self, SharedFrame};
use grasp_wire::codec::bytes_to_rects;
use grasp_wire::messages::{PreparedHeader, frame_status};
use grasp_wire::{Transport, sections};

impl<T: Transport> Orchestrator<T> {
    pub(crate) fn take_prepared(&mut self, h: &PreparedHeader, p: &[u8]) {
        let Some(a) = self.active.as_mut() else { return };
        if h.run != a.stream {
            tracing::warn!(run = h.run, "dropping a frame of a job this orchestrator is not running");
            return;
        }
        let text = |i| sections::get(p, &h.sections, i).map(|b| String::from_utf8_lossy(b).to_string()).unwrap_or_default();
        if h.status == frame_status::END {
            if h.dropped > 0 {
                self.metrics.frames_dropped(h.camera, u64::from(h.dropped));
            }
            // Each camera's END carries its frame count; the job's total is known once every
            // camera of the job has ended. Camera-ingest skipped the frames already on disk
            // (the job's skip list).
            for r in a.runs.values_mut() {
                r.ends.insert(h.camera, h.seq);
                r.dropped += u64::from(h.dropped);
                if r.job.cameras().iter().all(|c| r.ends.contains_key(c)) {
                    r.total = Some(r.ends.values().sum::<u64>().saturating_sub(r.resumed));
                    a.ended = true;
                }
            }
            return;
        }
        if a.runs.values().any(|r| r.wants(h.seq)) {
            self.metrics.frame_in(h.camera);
        }
        let (id, path) = (text(PreparedHeader::SOURCE_ID), text(PreparedHeader::SOURCE_PATH));
        let image = sections::get(p, &h.sections, PreparedHeader::IMAGE)
            .ok()
            .filter(|b| grasp_core::RgbImage::byte_len(h.width as usize, h.height as usize) == Some(b.len()));
        let unscorable = a.runs.values().find_map(|r| r.unscorable.clone());
        let failure = match (h.status, image, unscorable) {
            (frame_status::OK, _, Some(msg)) => Some(msg),
            (frame_status::OK, None, None) => Some(format!("frame {} ({id}): the prepared image is not {}x{} RGB", h.seq, h.width, h.height)),
            (frame_status::OK, Some(_), None) => None,
            _ => Some(text(PreparedHeader::ERROR)),
        };
        match (failure, image) {
            (None, Some(frame)) => {
                let labels = sections::get(p, &h.sections, PreparedHeader::LABELS).map(bytes_to_rects).unwrap_or_default();
                // A resumed job's runs each skip what they already finished (the cameras skip
                // only what every run has).
                let wanted = a.runs.values().filter(|r| r.wants(h.seq)).count();
                if wanted == 0 {
                    return;
                }
                // Hashing the frame costs a pass over it: only jobs that share scores need it.
                let content = a.share.then(|| {
                    let model = a.runs.values().next().map_or("", |r| r.job.model_fingerprint.as_str());
                    shared::content_key(frame, model)
                });
                let mut shared = SharedFrame::new(h.width, h.height, frame.to_vec(), wanted, content);
                if let Some(c) = content.and_then(|c| self.carried.get(c)) {
                    shared.remember(c);
                }
                a.frames.insert(h.seq, shared);
                for (&run, r) in a.runs.iter_mut().filter(|(_, r)| r.wants(h.seq)) {
                    r.mark_first_frame();
                    r.add_frame(h.seq, id.clone(), path.clone(), h.camera, h.age_ns, h.prep_ns, h.origin, h.scale, h.prior, labels.clone());
                    self.ready.push_back((run, h.seq));
                }
            }
            (failure, _) => {
                for (&run, r) in a.runs.iter_mut().filter(|(_, r)| r.wants(h.seq)) {
                    r.mark_first_frame();
                    let o = r.fail_frame(h.seq, id.clone(), path.clone(), h.camera, h.age_ns, failure.clone().unwrap_or_default());
                    self.outbox.push_frame(run, &o);
                }
            }
        }
    }
}

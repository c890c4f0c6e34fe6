//! A live cell served by a batch cell's scorers: the live service joins the cell (starting it
//! when none runs), submits one standing job for the session, and feeds it frames as a camera
//! does; the cell's preprocess and orchestrator search them over its scorers, and the job's
//! results come back on the cell's results topic. The orchestrator resends the batches of a
//! scorer that dies, and its run is the session's Parquet record (crash-safe parts, a
//! `camera` column, `run.json` when the session ends).
//!
//! The service keeps at most `in_flight` frames in the cell: the others wait in their
//! camera's slot, where a newer frame replaces them, instead of in the cell's queues.

use crate::detector::{Detector, Done, Found, Job, Meta};
use crate::keys::CameraNumbers;
use anyhow::{Context, Result, bail};
use grasp_cell::session::{CellResult, Session};
use grasp_cell_config::CellConfig;
use grasp_core::config::DetectorConfig;
use grasp_transport::AnyTransport;
use grasp_wire::codec::depth_to_bytes;
use grasp_wire::job::{JobSpec, frame_key};
use grasp_wire::messages::{FrameHeader, frame_status};
use grasp_wire::{Sender, Transport, sections, topics};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

/// The job's one camera: no camera-ingest has this id, so none replays anything for the job;
/// only the service's END for it ends the run.
const SESSION_CAMERA: u32 = 0xFF_FFFF;
/// The camera number of detect queries' frames.
const QUERY_CAMERA: u32 = 0xFF_FFFE;
/// A frame the cell has not answered in this long is given up, with an error for its camera:
/// a restarted orchestrator resumes the run but not the frames it held, and without this the
/// slots they took would never free.
const FRAME_TIMEOUT: Duration = Duration::from_secs(30);

/// Which cell, and where its run goes.
pub struct CellOptions {
    pub cfg: CellConfig,
    pub config_path: Option<PathBuf>,
    /// The checkpoint the cell's scorers run (and the job names).
    pub model: PathBuf,
    /// The run directory's parent: the session's run is `<runs>/<name>`.
    pub runs: PathBuf,
    /// Frames in the cell at once.
    pub in_flight: usize,
    /// The cell's log when the live service starts the cell.
    pub log: PathBuf,
    /// The client build's git revision, recorded in the session's run.
    pub revision: String,
}

pub struct ThroughCell {
    session: Session,
    frames: <AnyTransport as Transport>::Sender<FrameHeader>,
    job: JobSpec,
    cameras: CameraNumbers,
    positions: BTreeMap<u32, u64>,
    /// Frames in the cell, by key.
    pending: BTreeMap<u64, Meta>,
    /// A frame the cell had no room for yet: it goes before any other.
    held: Option<(FrameHeader, Vec<u8>)>,
    sent: u64,
    in_flight: usize,
    supervised: Instant,
}

impl ThroughCell {
    /// Joins the cell (starting it when it is not running) and submits the session's job.
    pub fn open(o: &CellOptions, detector: &DetectorConfig, input: grasp_core::InputChannels) -> Result<Self> {
        let bytes = std::fs::read(&o.model).with_context(|| format!("cannot read model {}", o.model.display()))?;
        let session = Session::open(&o.cfg, o.config_path.clone(), &o.model, &o.log)?;
        let frames = session.transport().sender::<FrameHeader>(topics::FRAMES, topics::FRAMES_QOS)?;
        let (run, name) = grasp_cell::new_run_name("live")?;
        let out = o.runs.join(&name);
        let job = JobSpec {
            run,
            name,
            source: "live".into(),
            rate_hz: 0.0,
            camera: SESSION_CAMERA,
            cameras: vec![SESSION_CAMERA],
            out_dir: out.display().to_string(),
            detector: detector.clone(),
            model: o.model.display().to_string(),
            model_fingerprint: format!("{:016x}", grasp_core::rng::fnv1a64(&bytes)),
            input,
            revision: o.revision.clone(),
            log_candidates: false,
            live: true,
            resume: false,
            skip_frames: Vec::new(),
            trials: Vec::new(),
            share_scores: false,
        };
        let mut s = ThroughCell {
            session,
            frames,
            job,
            cameras: CameraNumbers::default(),
            positions: BTreeMap::new(),
            pending: BTreeMap::new(),
            held: None,
            sent: 0,
            in_flight: o.in_flight.max(1),
            supervised: Instant::now(),
        };
        s.session.submit(&s.job)?;
        tracing::info!(run = s.job.name, out = s.job.out_dir, "live session's run in the cell");
        Ok(s)
    }

    /// The session's run directory.
    pub fn run_dir(&self) -> &Path {
        Path::new(&self.job.out_dir)
    }

    fn camera_number(&mut self, camera: &str) -> u32 {
        if camera.is_empty() {
            return QUERY_CAMERA;
        }
        self.cameras.number(camera)
    }

    /// Sends the held frame if the cell has room for it now.
    fn send_held(&mut self) -> Result<()> {
        if let Some((h, p)) = &self.held
            && self.frames.receivers() > 0
            && self.frames.send_bytes(h, p)? > 0
        {
            self.held = None;
        }
        Ok(())
    }

    fn supervise(&mut self) -> Result<()> {
        if self.supervised.elapsed() > Duration::from_millis(250) {
            self.supervised = Instant::now();
            self.session.supervise()?;
        }
        Ok(())
    }
}

impl Detector for ThroughCell {
    fn has_room(&self) -> bool {
        self.held.is_none() && self.pending.len() < self.in_flight
    }

    fn busy(&self) -> bool {
        !self.pending.is_empty()
    }

    fn submit(&mut self, job: Job) -> Result<()> {
        let camera = self.camera_number(&job.meta.camera);
        let position = self.positions.entry(camera).or_default();
        let key = frame_key(camera, *position);
        *position += 1;
        let path = format!("zenoh:camera/{}", job.meta.camera);
        let depth = job.depth.as_ref().map_or_else(Vec::new, depth_to_bytes);
        let parts: [&[u8]; 7] = [&job.colour.data, &[], &[], job.meta.id.as_bytes(), path.as_bytes(), &[], &depth];
        let header = FrameHeader {
            run: self.job.run,
            seq: key,
            camera,
            status: frame_status::OK,
            width: job.colour.width as u32,
            height: job.colour.height as u32,
            sections: sections::lens(&parts),
            age_ns: job.meta.frame.at.elapsed().as_nanos() as u64,
            ..Default::default()
        };
        let len = sections::total(&header.sections);
        // Straight into the transport's buffer; only a frame that must wait for room is copied.
        let sent = self.frames.receivers() > 0 && self.frames.send(&header, len, |b| sections::write(b, &parts))? > 0;
        if !sent {
            let mut payload = vec![0; len];
            sections::write(&mut payload, &parts);
            self.held = Some((header, payload));
        }
        self.pending.insert(key, job.meta);
        self.sent += 1;
        Ok(())
    }

    fn poll(&mut self, wait: Duration) -> Result<Vec<Done>> {
        self.send_held()?;
        self.supervise()?;
        let mut done = Vec::new();
        while let Some(r) = self.session.next_result()? {
            match r {
                CellResult::Frame(run, o) if run == self.job.run => {
                    // A frame searched again after a restarted orchestrator resumed the run
                    // arrives twice; the first answer was the one that counted.
                    let Some(meta) = self.pending.remove(&o.seq) else { continue };
                    let found = match o.error {
                        Some(e) => Err(e),
                        None => Ok(Found { grasps: o.grasps, iterations: o.iterations, evaluations: o.evaluations }),
                    };
                    done.push(Done { meta, found });
                }
                CellResult::Done(run, s) if run == self.job.run => {
                    bail!("the cell ended the live session's run early: {}", s.error.unwrap_or_else(|| "no error given".into()))
                }
                _ => {}
            }
        }
        let lost: Vec<u64> = self.pending.iter().filter(|(_, m)| m.submitted.elapsed() > FRAME_TIMEOUT).map(|(&k, _)| k).collect();
        for key in lost {
            let meta = self.pending.remove(&key).expect("listed above");
            let error = format!("the cell gave no result within {} s (did its orchestrator restart?)", FRAME_TIMEOUT.as_secs());
            done.push(Done { meta, found: Err(error) });
        }
        if done.is_empty() && self.busy() {
            let _ = self.session.transport().wait(wait);
        }
        Ok(done)
    }

    /// Ends the run: the END marker after the frames sent, then its summary (run.json).
    fn finish(mut self: Box<Self>) -> Result<()> {
        let end = FrameHeader { run: self.job.run, seq: self.sent, camera: SESSION_CAMERA, status: frame_status::END, ..Default::default() };
        let summary = Path::new(&self.job.out_dir).join(grasp_store::SUMMARY_FILE);
        let start = Instant::now();
        let mut ended = false;
        while start.elapsed() < Duration::from_secs(30) {
            if self.held.is_some() {
                self.send_held()?;
            } else if !ended {
                ended = self.frames.receivers() > 0 && self.frames.send_bytes(&end, &[])? > 0;
            }
            if summary.is_file() {
                return Ok(());
            }
            while self.session.next_result()?.is_some() {}
            // Not the transport's wait: it returns at once once the process is asked to stop,
            // which is how a session ends.
            std::thread::sleep(Duration::from_millis(5));
        }
        bail!("the live session's run did not end within 30 s: {} has its results so far", self.job.out_dir)
    }
}

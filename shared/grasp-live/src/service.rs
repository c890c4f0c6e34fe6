//! The live service: one zenoh session that listens for cameras and controllers, and one
//! detector loop. A subscriber's callback only files each frame in its camera's slot (newest
//! wins); the loop answers detect queries first (a controller is waiting), then serves the
//! cameras in turn, and publishes each frame's grasps as JSON.

use crate::keys;
use crate::message::{GraspsMessage, decode_depth, decode_frame};
use crate::slots::Slots;
use anyhow::{Context, Result};
use grasp_core::config::DetectorConfig;
use grasp_core::outcome::FrameOutcome;
use grasp_eval::scorers::Scorers;
use grasp_store::{Flush, RunMeta, RunWriter};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::Encoding;

/// Where the service listens and what it records.
#[derive(Debug, Clone)]
pub struct LiveOptions {
    /// The cell's name: the second chunk of every key.
    pub cell: String,
    /// zenoh endpoints to listen on (`tcp/127.0.0.1:7450`) and to connect to (a router).
    pub listen: Vec<String>,
    pub connect: Vec<String>,
    /// Record every served frame's result in this run directory (Parquet, `camera` column).
    pub record: Option<PathBuf>,
}

/// A frame as it arrived: undecoded, since a newer one may replace it before it is served.
struct Arrived {
    payload: Vec<u8>,
    encoding: String,
    name: Option<String>,
    seq: u64,
    at: Instant,
}

#[derive(Default)]
struct Inbox {
    slots: Slots<Arrived>,
    received: BTreeMap<String, u64>,
    /// Each camera's newest depth frame, waiting for its colour frame.
    depth: BTreeMap<String, Arrived>,
}

fn arrived(s: &zenoh::sample::Sample, seq: u64) -> Arrived {
    Arrived {
        payload: s.payload().to_bytes().into_owned(),
        encoding: s.encoding().to_string(),
        name: s.attachment().and_then(|a| a.try_to_string().ok()).map(|n| n.to_string()),
        seq,
        at: Instant::now(),
    }
}

/// Serves until `stop` says so; `ready` is called once the keys are declared.
pub fn serve(opts: &LiveOptions, cfg: &DetectorConfig, scorers: &Scorers, stop: impl Fn() -> bool, ready: impl FnOnce()) -> Result<()> {
    let session = zenoh::open(zenoh_config(opts)?).wait().map_err(|e| anyhow::anyhow!("cannot open the live cell's zenoh session: {e}"))?;
    let inbox: Arc<(Mutex<Inbox>, Condvar)> = Arc::default();
    let cell = opts.cell.clone();
    let filed = inbox.clone();
    let _images = session
        .declare_subscriber(keys::images(&opts.cell))
        .callback(move |s| {
            let Some(camera) = keys::camera_of(&cell, s.key_expr().as_str(), "image") else { return };
            let (lock, wake) = &*filed;
            let mut inbox = lock.lock().expect("inbox lock");
            let seq = {
                let n = inbox.received.entry(camera.to_string()).or_default();
                *n += 1;
                *n
            };
            inbox.slots.put(camera, arrived(&s, seq));
            wake.notify_one();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", keys::images(&opts.cell)))?;
    let (cell, filed) = (opts.cell.clone(), inbox.clone());
    let _depths = session
        .declare_subscriber(keys::depths(&opts.cell))
        .callback(move |s| {
            let Some(camera) = keys::camera_of(&cell, s.key_expr().as_str(), "depth") else { return };
            filed.0.lock().expect("inbox lock").depth.insert(camera.to_string(), arrived(&s, 0));
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {}: {e}", keys::depths(&opts.cell)))?;
    let queries = session
        .declare_queryable(keys::detect(&opts.cell))
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare {}: {e}", keys::detect(&opts.cell)))?;
    let mut recorder = opts.record.as_ref().map(|dir| Recorder::create(dir, cfg)).transpose()?;
    tracing::info!(cell = opts.cell, listen = ?opts.listen, "live cell serving {} and {}", keys::images(&opts.cell), keys::detect(&opts.cell));
    ready();
    let (lock, wake) = &*inbox;
    while !stop() {
        while let Ok(Some(q)) = queries.try_recv() {
            let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
            let encoding = q.encoding().map(|e| e.to_string()).unwrap_or_default();
            let name = q.attachment().and_then(|a| a.try_to_string().ok()).map(|n| n.to_string());
            let arrived = Arrived { payload, encoding, name, seq: 0, at: Instant::now() };
            let m = answer("", arrived, None, 0, cfg, scorers);
            let json = serde_json::to_vec(&m)?;
            if let Err(e) = q.reply(q.key_expr().clone(), json).encoding(Encoding::APPLICATION_JSON).wait() {
                tracing::warn!("a detect reply was lost: {e}");
            }
        }
        let next = {
            let mut inbox = lock.lock().expect("inbox lock");
            if inbox.slots.is_empty() {
                inbox = wake.wait_timeout(inbox, Duration::from_millis(20)).expect("inbox lock").0;
            }
            inbox.slots.take_next().map(|(camera, a)| {
                let dropped = inbox.slots.dropped(&camera);
                let depth = inbox.depth.remove(&camera);
                (camera, a, depth, dropped)
            })
        };
        let Some((camera, arrived, depth, dropped)) = next else { continue };
        let m = answer(&camera, arrived, depth, dropped, cfg, scorers);
        if let Some(r) = recorder.as_mut() {
            r.record(&m);
        }
        let json = serde_json::to_vec(&m)?;
        if let Err(e) = session.put(keys::grasps(&opts.cell, &camera), json).encoding(Encoding::APPLICATION_JSON).wait() {
            tracing::warn!(camera, "grasps not published: {e}");
        }
    }
    if let Some(r) = recorder {
        r.finish()?;
    }
    Ok(())
}

/// One frame's grasps, or why it has none. `depth`: the camera's newest depth frame, which a
/// model that reads depth needs, put before the colour frame with the same name.
fn answer(camera: &str, a: Arrived, depth: Option<Arrived>, dropped: u64, cfg: &DetectorConfig, scorers: &Scorers) -> GraspsMessage {
    let image = a.name.clone().map_or_else(|| format!("{camera}-{}", a.seq), |n| grasp_eval::engine::image_id(&n));
    let t0 = Instant::now();
    let found = decode_frame(&a.payload, &a.encoding).and_then(|img| {
        let depth = if scorers.input().needs_depth() { Some(paired_depth(camera, &a, depth)?) } else { None };
        grasp_eval::engine::detect_one(&image, img, depth, cfg, scorers).map_err(|e| format!("{e:#}"))
    });
    let (grasps, iterations, evaluations, error) = match found {
        Ok(r) => (r.grasps, r.iterations, r.evaluations, None),
        Err(e) => (Vec::new(), 0, 0, Some(e)),
    };
    GraspsMessage {
        camera: camera.to_string(),
        image,
        seq: a.seq,
        grasps,
        iterations,
        evaluations,
        latency_ms: a.at.elapsed().as_secs_f64() * 1e3,
        compute_ms: t0.elapsed().as_secs_f64() * 1e3,
        dropped,
        error,
    }
}

/// The depth for colour frame `a`: the camera's newest, if it has the frame's name (or neither
/// is named), decoded.
fn paired_depth(camera: &str, a: &Arrived, depth: Option<Arrived>) -> Result<grasp_core::DepthMap, String> {
    let key = if camera.is_empty() {
        "no depth key: a detect query carries colour only".to_string()
    } else {
        format!("grasp/<cell>/camera/{camera}/depth")
    };
    let d = depth.ok_or_else(|| format!("the cell's model reads depth: put the frame's depth (image/tiff, float32 metres) on {key} before its colour frame, with the same attachment"))?;
    if d.name != a.name {
        return Err(format!(
            "the camera's newest depth is {:?}, not this frame's ({:?}): put each frame's depth just before its colour frame",
            d.name, a.name
        ));
    }
    decode_depth(&d.payload, &d.encoding)
}

/// The live session's results as a run (results only), one frame after another.
struct Recorder {
    writer: RunWriter,
    next: u64,
    cameras: BTreeMap<String, u32>,
}

impl Recorder {
    fn create(dir: &std::path::Path, cfg: &DetectorConfig) -> Result<Self> {
        let p = &cfg.pso;
        let kv = vec![("grasp.detector".to_string(), serde_json::to_string(cfg)?), ("grasp.source".to_string(), "live".to_string())];
        let meta = RunMeta { run: 0, w: p.w, c1: p.c1, c2: p.c2, swarm_size: p.swarm_size as u32, kv };
        let flush = Flush { candidate_group: 65_536, result_group: 1024, every: Duration::from_secs(2) };
        let writer = RunWriter::create(dir, meta, flush, false).with_context(|| format!("cannot record the live session in {}", dir.display()))?;
        Ok(Recorder { writer, next: 0, cameras: BTreeMap::new() })
    }

    fn record(&mut self, m: &GraspsMessage) {
        // The table's camera column is a number: a camera's own when its id is one, else the
        // order it first appeared in.
        let n = self.cameras.len() as u32;
        let camera = *self.cameras.entry(m.camera.clone()).or_insert_with(|| m.camera.parse().unwrap_or(n));
        let o = FrameOutcome {
            seq: self.next,
            image: m.image.clone(),
            path: format!("zenoh:camera/{}", m.camera),
            camera,
            grasps: m.grasps.clone(),
            iterations: m.iterations,
            evaluations: m.evaluations,
            converged: false,
            latency_ms: m.latency_ms,
            compute_ms: m.compute_ms,
            verdict: None,
            error: m.error.clone(),
        };
        self.next += 1;
        // A failed write keeps its rows for the next one (the store's guarantee); the session
        // goes on serving and says so.
        if let Err(e) = self.writer.add_result(&o) {
            tracing::error!("recording the live session: {e}");
        }
    }

    fn finish(self) -> Result<()> {
        self.writer.finish()?;
        Ok(())
    }
}

fn zenoh_config(opts: &LiveOptions) -> Result<zenoh::Config> {
    let mut c = zenoh::Config::default();
    let list = |v: &[String]| format!("[{}]", v.iter().map(|s| format!("{s:?}")).collect::<Vec<_>>().join(", "));
    for (key, value) in [
        ("mode", "\"peer\"".to_string()),
        ("scouting/multicast/enabled", "false".to_string()),
        ("listen/endpoints", list(&opts.listen)),
        ("connect/endpoints", list(&opts.connect)),
    ] {
        c.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key} = {value}: {e}"))?;
    }
    Ok(c)
}

//! The live service: one zenoh session that listens for cameras and controllers, and one loop.
//! zenoh's callbacks only file each frame and query ([`Inbox`]: newest colour frame wins, a few
//! depth frames wait to pair); the loop hands the detector ([`Detector`]) detect queries first
//! (a controller is waiting), then the cameras' frames in turn, whenever it has room, and
//! publishes each frame's grasps as JSON.

use crate::cameras::CameraKeys;
use crate::decode;
use crate::detector::{Detector, Done, Job, Meta};
use crate::inbox::{Arrived, Inbox, PAIRING_WAIT, decoded_depth, describe};
use crate::keys;
use crate::message::GraspsMessage;
use crate::recorder::Recorder;
use crate::session_mcap::McapRecorder;
use anyhow::Result;
use grasp_core::config::DetectorConfig;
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
    /// Cameras on keys of their own (ROS 2 topics), besides `grasp/<cell>/camera/*/image`.
    pub cameras: Vec<CameraKeys>,
    /// Record every served frame's result in this run directory (Parquet, `camera` column).
    pub record: Option<PathBuf>,
    /// Record every served frame and its grasps in this MCAP file.
    pub mcap: Option<PathBuf>,
    /// zenoh's users file: only its users connect, each doing what its name allows
    /// ([`crate::access`]).
    pub users: Option<PathBuf>,
}

type Shared = Arc<(Mutex<Inbox>, Condvar)>;

#[derive(Clone, Copy)]
enum Kind {
    Colour,
    Depth,
}

fn arrived(s: &zenoh::sample::Sample) -> Arrived {
    let ros_type = keys::ros_type(s.key_expr().as_str()).map(str::to_string);
    // A ROS 2 publisher's attachment is rmw_zenoh's (sequence number, time, gid), no name.
    let name = if ros_type.is_some() { None } else { s.attachment().and_then(|a| a.try_to_string().ok()).map(|n| n.to_string()) };
    Arrived::new(s.payload().to_bytes().into_owned(), s.encoding().to_string(), ros_type, name)
}

fn file(inbox: &Shared, camera: &str, kind: Kind, a: Arrived) {
    let (lock, wake) = &**inbox;
    let mut inbox = lock.lock().expect("inbox lock");
    match kind {
        Kind::Colour => inbox.put_colour(camera, a),
        Kind::Depth => inbox.put_depth(camera, a),
    }
    wake.notify_one();
}

/// Subscribes `key`; each sample is filed for the camera `camera` names from its key.
fn subscribe(
    session: &zenoh::Session,
    key: &str,
    inbox: &Shared,
    kind: Kind,
    camera: impl Fn(&str) -> Option<String> + Send + Sync + 'static,
) -> Result<zenoh::pubsub::Subscriber<()>> {
    let inbox = inbox.clone();
    session
        .declare_subscriber(key.to_string())
        .callback(move |s| {
            if let Some(c) = camera(s.key_expr().as_str()) {
                file(&inbox, &c, kind, arrived(&s));
            }
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot subscribe to {key}: {e}"))
}

/// Serves until `stop` says so, searching with `detector`; `ready` is called once the keys are
/// declared. `needs_depth`: the model reads depth.
pub fn serve(
    opts: &LiveOptions,
    cfg: &DetectorConfig,
    needs_depth: bool,
    mut detector: Box<dyn Detector + '_>,
    stop: impl Fn() -> bool,
    ready: impl FnOnce(),
) -> Result<()> {
    let session = zenoh::open(zenoh_config(opts)?).wait().map_err(|e| anyhow::anyhow!("cannot open the live cell's zenoh session: {e}"))?;
    let inbox: Shared = Arc::default();
    let mut subscribers = Vec::new();
    for (kind, what, key) in [(Kind::Colour, "image", keys::images(&opts.cell)), (Kind::Depth, "depth", keys::depths(&opts.cell))] {
        let cell = opts.cell.clone();
        subscribers.push(subscribe(&session, &key, &inbox, kind, move |k| keys::camera_of(&cell, k, what).map(str::to_string))?);
    }
    for c in &opts.cameras {
        let id = c.id.clone();
        subscribers.push(subscribe(&session, &c.image, &inbox, Kind::Colour, move |_| Some(id.clone()))?);
        if let Some(depth) = &c.depth {
            let id = c.id.clone();
            subscribers.push(subscribe(&session, depth, &inbox, Kind::Depth, move |_| Some(id.clone()))?);
        }
    }
    let filed = inbox.clone();
    let _queries = session
        .declare_queryable(keys::detect(&opts.cell))
        .callback(move |q| {
            let (lock, wake) = &*filed;
            lock.lock().expect("inbox lock").queries.push_back(q);
            wake.notify_one();
        })
        .wait()
        .map_err(|e| anyhow::anyhow!("cannot declare {}: {e}", keys::detect(&opts.cell)))?;
    let mut recorder = opts.record.as_ref().map(|dir| Recorder::create(dir, cfg)).transpose()?;
    let mut mcap = opts.mcap.as_deref().map(McapRecorder::create).transpose().map_err(anyhow::Error::msg)?;
    tracing::info!(cell = opts.cell, listen = ?opts.listen, "live cell serving {} and {}", keys::images(&opts.cell), keys::detect(&opts.cell));
    ready();
    let depth_key = |camera: &str| {
        opts.cameras.iter().find(|c| c.id == camera).and_then(|c| c.depth.clone()).unwrap_or_else(|| format!("grasp/<cell>/camera/{camera}/depth"))
    };
    let (lock, wake) = &*inbox;
    while !stop() {
        let mut out: Vec<(Arrived, GraspsMessage, Option<zenoh::query::Query>)> = Vec::new();
        let mut handed = false;
        {
            let mut inbox = lock.lock().expect("inbox lock");
            // Depth that no colour frame claimed in time: the camera is told.
            for (camera, d) in inbox.stale_depths(Instant::now()) {
                let seq = inbox.received.get(&camera).copied().unwrap_or(0);
                let error = format!(
                    "depth frame {} got no colour frame within {} ms: put colour frames on the camera's image key",
                    describe(&d),
                    PAIRING_WAIT.as_millis()
                );
                let m = GraspsMessage::failed(&camera, d.name.clone().unwrap_or_default(), seq, d.stamp, inbox.slots.dropped(&camera), error);
                out.push((d, m, None));
            }
        }
        // Work for the detector while it has room: detect queries first (a controller is
        // waiting on each), then the cameras in turn.
        while detector.has_room() {
            let mut inbox = lock.lock().expect("inbox lock");
            let job = if let Some(q) = inbox.queries.pop_front() {
                drop(inbox);
                query_job(q, needs_depth)
            } else if let Some((camera, colour, depth)) = next_frame(&mut inbox, needs_depth) {
                let dropped = inbox.slots.dropped(&camera);
                drop(inbox);
                let key = depth_key(&camera);
                frame_job(&camera, colour, dropped, None, needs_depth, || decoded_depth(depth, &key))
            } else {
                break;
            };
            match job {
                Ok(job) => {
                    detector.submit(job)?;
                    handed = true;
                }
                Err(failed) => out.push(*failed),
            }
        }
        for d in detector.poll(Duration::from_millis(2))? {
            let m = message(&d);
            out.push((d.meta.frame, m, d.meta.reply));
        }
        if out.is_empty() && !handed && !detector.busy() {
            let inbox = lock.lock().expect("inbox lock");
            if inbox.queries.is_empty() {
                // Frames that wait for their depth are looked at again soon.
                let wait = if inbox.slots.is_empty() { 20 } else { 5 };
                let _ = wake.wait_timeout(inbox, Duration::from_millis(wait)).expect("inbox lock");
            }
        }
        for (a, m, reply) in out {
            // A recording that fails says so and the cell goes on serving.
            if let Some(r) = mcap.as_mut()
                && let Err(e) = r.record(&a, &m)
            {
                tracing::error!("{e}");
            }
            let json = serde_json::to_vec(&m)?;
            match reply {
                Some(q) => {
                    if let Err(e) = q.reply(q.key_expr().clone(), json).encoding(Encoding::APPLICATION_JSON).wait() {
                        tracing::warn!("a detect reply was lost: {e}");
                    }
                }
                None => {
                    if let Some(r) = recorder.as_mut() {
                        r.record(&m);
                    }
                    if let Err(e) = session.put(keys::grasps(&opts.cell, &m.camera), json).encoding(Encoding::APPLICATION_JSON).wait() {
                        tracing::warn!(camera = m.camera, "grasps not published: {e}");
                    }
                }
            }
        }
    }
    drop(subscribers);
    detector.finish()?;
    if let Some(r) = recorder {
        r.finish()?;
    }
    if let Some(r) = mcap {
        r.finish().map_err(anyhow::Error::msg)?;
    }
    Ok(())
}

/// The next colour frame to serve, cameras in turn, with its depth when the model reads depth.
/// A frame whose depth has not arrived waits up to [`PAIRING_WAIT`] (colour and depth are two
/// topics; either may come first), then is served without it, to an error.
fn next_frame(inbox: &mut Inbox, needs_depth: bool) -> Option<(String, Arrived, Option<Arrived>)> {
    let mut waiting = Vec::new();
    let mut found = None;
    for _ in 0..inbox.slots.len() {
        let Some((camera, colour)) = inbox.slots.take_next() else { break };
        if !needs_depth {
            found = Some((camera, colour, None));
            break;
        }
        if inbox.has_depth_for(&camera, &colour) || colour.at.elapsed() > PAIRING_WAIT {
            let depth = inbox.take_depth(&camera, &colour);
            found = Some((camera, colour, depth));
            break;
        }
        waiting.push((camera, colour));
    }
    for (camera, colour) in waiting {
        inbox.slots.put_back(&camera, colour);
    }
    found
}

/// A frame that could not be searched, with its error answer (boxed: it is the rare case).
type Failed = Box<(Arrived, GraspsMessage, Option<zenoh::query::Query>)>;

/// A detect query as a job: its payload is the colour frame; its attachment, when it is a
/// TIFF or a CDR message, the frame's depth, else the frame's name; `?name=` names it too.
fn query_job(q: zenoh::query::Query, needs_depth: bool) -> Result<Job, Failed> {
    let payload = q.payload().map(|p| p.to_bytes().into_owned()).unwrap_or_default();
    let encoding = q.encoding().map(|e| e.to_string()).unwrap_or_default();
    let attachment = q.attachment().map(|a| a.to_bytes().into_owned());
    let (depth, attached_name) = match attachment {
        Some(b) if let Some(format) = decode::depth_format_of(&b) => (Some((b, format)), None),
        Some(b) => (None, String::from_utf8(b).ok()),
        None => (None, None),
    };
    let name = q.parameters().get("name").map(str::to_string).or(attached_name);
    let colour = Arrived::new(payload, encoding, None, name);
    frame_job("", colour, 0, Some(q), needs_depth, || {
        let (d, format) = depth.ok_or_else(|| {
            format!(
                "the cell's model reads depth: attach the frame's depth to the query ({}), and name the frame with ?name=",
                decode::DEPTH_ENCODINGS
            )
        })?;
        decode::decode_depth(&d, format)
    })
}

/// A frame decoded into a job, or its error answer. `depth` gives the frame's depth, asked
/// only when the model reads depth.
fn frame_job(
    camera: &str,
    a: Arrived,
    dropped: u64,
    reply: Option<zenoh::query::Query>,
    needs_depth: bool,
    depth: impl FnOnce() -> Result<decode::Depth, String>,
) -> Result<Job, Failed> {
    let id = match (&a.name, a.stamp) {
        (Some(n), _) => grasp_eval::engine::image_id(n),
        (None, Some(s)) => format!("{camera}@{s}"),
        (None, None) => format!("{camera}-{}", a.seq),
    };
    let decoded = a.format().and_then(|f| decode::decode_colour(&a.payload, f)).and_then(|c| {
        let d = if needs_depth { Some(depth()?.depth) } else { None };
        Ok((c.image, d))
    });
    match decoded {
        Ok((colour, depth)) => {
            Ok(Job { meta: Meta { camera: camera.to_string(), frame: a, id, dropped, reply, submitted: Instant::now() }, colour, depth })
        }
        Err(e) => {
            let mut m = GraspsMessage::failed(camera, id, a.seq, a.stamp, dropped, e);
            m.latency_ms = a.at.elapsed().as_secs_f64() * 1e3;
            Err(Box::new((a, m, reply)))
        }
    }
}

/// The answer for a searched frame.
fn message(d: &Done) -> GraspsMessage {
    let f = &d.meta.frame;
    let mut m = GraspsMessage::failed(&d.meta.camera, d.meta.id.clone(), f.seq, f.stamp, d.meta.dropped, String::new());
    match &d.found {
        Ok(r) => (m.grasps, m.iterations, m.evaluations, m.error) = (r.grasps.clone(), r.iterations, r.evaluations, None),
        Err(e) => m.error = Some(e.clone()),
    }
    m.latency_ms = f.at.elapsed().as_secs_f64() * 1e3;
    m.compute_ms = d.meta.submitted.elapsed().as_secs_f64() * 1e3;
    m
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
    if let Some(path) = &opts.users {
        let users = crate::access::users(path).map_err(anyhow::Error::msg)?;
        let acl = crate::access::access_control(&opts.cell, &users, &opts.cameras);
        for (key, value) in [("transport/auth/usrpwd/dictionary_file", format!("{:?}", path.display().to_string())), ("access_control", acl)] {
            c.insert_json5(key, &value).map_err(|e| anyhow::anyhow!("zenoh config {key}: {e}"))?;
        }
    }
    Ok(c)
}

//! The cell's Prometheus metrics, kept by the orchestrator (the one process that sees every
//! frame and batch) and served as OpenMetrics text on `GET /metrics` when `[metrics] listen`
//! is set. The counters are atomics the loop bumps in place; the HTTP thread only encodes them.
//! The per-camera and per-scorer counters are also listed by label ([`Members`]), for the
//! status message.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::encoding::text::encode;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;
use std::collections::BTreeMap;
use std::io::{Read, Write};
use std::sync::atomic::AtomicU64;
use std::sync::{Arc, Mutex};

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Camera {
    pub camera: u32,
}

#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct Scorer {
    pub scorer: String,
}

/// One camera's counters: the atomics its metric families hold, shared.
#[derive(Clone, Default)]
pub struct CameraCounters {
    pub frames_in: Counter,
    pub frames_done: Counter,
    pub frames_failed: Counter,
    pub frames_dropped: Counter,
}

/// One scorer's counters, shared with their families likewise.
#[derive(Clone, Default)]
pub struct ScorerCounters {
    pub batches: Counter,
    pub busy_s: Counter<f64, AtomicU64>,
    pub busy_cores: Gauge<f64, AtomicU64>,
}

/// The families' members by label, for the status message (a family cannot list its
/// members). Looked up by label on the hot path, so a batch allocates no label.
#[derive(Default)]
pub struct Members {
    pub cameras: BTreeMap<u32, CameraCounters>,
    pub scorers: BTreeMap<String, ScorerCounters>,
}

/// Every metric, cheap to clone (each is an `Arc` of atomics).
#[derive(Clone)]
pub struct Metrics {
    pub frames_in: Family<Camera, Counter>,
    pub frames_done: Family<Camera, Counter>,
    pub frames_failed: Family<Camera, Counter>,
    pub frames_dropped: Family<Camera, Counter>,
    pub batches: Counter,
    pub batches_resent: Counter,
    pub frame_latency: Histogram,
    pub batch_round_trip: Histogram,
    pub scorers: Gauge,
    pub frames_in_flight: Gauge,
    pub batches_out: Gauge,
    pub results_queued: Gauge,
    pub scorer_batches: Family<Scorer, Counter>,
    pub scorer_busy: Family<Scorer, Counter<f64, AtomicU64>>,
    pub scorer_busy_cores: Family<Scorer, Gauge<f64, AtomicU64>>,
    pub members: Arc<Mutex<Members>>,
}

impl Metrics {
    /// The metrics and the registry that encodes them.
    pub fn new() -> (Metrics, Registry) {
        let m = Metrics {
            frames_in: Family::default(),
            frames_done: Family::default(),
            frames_failed: Family::default(),
            frames_dropped: Family::default(),
            batches: Counter::default(),
            batches_resent: Counter::default(),
            // 1 ms to 16 s, doubling: a live frame to a slow batch job's queued one.
            frame_latency: Histogram::new(exponential_buckets(0.001, 2.0, 15)),
            // 100 us to 1.6 s: one batch's trip to a scorer and back.
            batch_round_trip: Histogram::new(exponential_buckets(0.0001, 2.0, 15)),
            scorers: Gauge::default(),
            frames_in_flight: Gauge::default(),
            batches_out: Gauge::default(),
            results_queued: Gauge::default(),
            scorer_batches: Family::default(),
            scorer_busy: Family::default(),
            scorer_busy_cores: Family::default(),
            members: Arc::default(),
        };
        let mut r = Registry::with_prefix("grasp");
        r.register("frames_in", "Frames that reached the swarms, per camera", m.frames_in.clone());
        r.register("frames_done", "Frame results, failed ones included, per camera", m.frames_done.clone());
        r.register("frames_failed", "Frames that could not be searched, per camera", m.frames_failed.clone());
        r.register("frames_dropped", "Frames a live camera replaced before the cell took them, per camera", m.frames_dropped.clone());
        r.register("batches", "Particle batches sent to scorers", m.batches.clone());
        r.register("batches_resent", "Batches sent again (their scorer died, hung or lost the frame)", m.batches_resent.clone());
        r.register("frame_latency_seconds", "From a frame's capture to its result", m.frame_latency.clone());
        r.register("batch_round_trip_seconds", "From a batch's send to its scores", m.batch_round_trip.clone());
        r.register("scorers", "Scorers that may take work", m.scorers.clone());
        r.register("frames_in_flight", "Frames whose swarms are searching", m.frames_in_flight.clone());
        r.register("batches_out", "Batches sent and not yet answered", m.batches_out.clone());
        r.register("results_queued", "Results waiting for room on the results topic", m.results_queued.clone());
        r.register("scorer_batches", "Particle batches sent to each scorer", m.scorer_batches.clone());
        r.register("scorer_busy_seconds", "Time each scorer spent cutting patches and scoring them", m.scorer_busy.clone());
        r.register("scorer_busy_cores", "Each scorer's busy seconds per second over the last status interval", m.scorer_busy_cores.clone());
        (m, r)
    }

    /// The members' list, also after a panic elsewhere (it holds only counter handles).
    pub fn members(&self) -> std::sync::MutexGuard<'_, Members> {
        self.members.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn camera(&self, camera: u32) -> CameraCounters {
        let mut m = self.members();
        m.cameras
            .entry(camera)
            .or_insert_with(|| {
                let c = Camera { camera };
                CameraCounters {
                    frames_in: self.frames_in.get_or_create(&c).clone(),
                    frames_done: self.frames_done.get_or_create(&c).clone(),
                    frames_failed: self.frames_failed.get_or_create(&c).clone(),
                    frames_dropped: self.frames_dropped.get_or_create(&c).clone(),
                }
            })
            .clone()
    }

    fn scorer(&self, id: &str) -> ScorerCounters {
        let mut m = self.members();
        if let Some(s) = m.scorers.get(id) {
            return s.clone();
        }
        let l = Scorer { scorer: id.to_string() };
        let s = ScorerCounters {
            batches: self.scorer_batches.get_or_create(&l).clone(),
            busy_s: self.scorer_busy.get_or_create(&l).clone(),
            busy_cores: self.scorer_busy_cores.get_or_create(&l).clone(),
        };
        m.scorers.insert(l.scorer, s.clone());
        s
    }

    pub fn frame_in(&self, camera: u32) {
        self.camera(camera).frames_in.inc();
    }

    pub fn frames_dropped(&self, camera: u32, n: u64) {
        self.camera(camera).frames_dropped.inc_by(n);
    }

    pub fn frame_result(&self, camera: u32, failed: bool, latency_ms: f64) {
        let c = self.camera(camera);
        c.frames_done.inc();
        if failed {
            c.frames_failed.inc();
        }
        self.frame_latency.observe(latency_ms / 1e3);
    }

    pub fn batch_sent(&self, scorer: &str) {
        self.batches.inc();
        self.scorer(scorer).batches.inc();
    }

    pub fn scored(&self, scorer: &str, busy_ns: u64) {
        self.scorer(scorer).busy_s.inc_by(busy_ns as f64 / 1e9);
    }
}

/// Serves `registry` on `listen` from a thread of its own: `GET /metrics` answers the metrics,
/// anything else 404. A scrape that fails only fails that scrape.
pub fn serve(listen: &str, registry: Registry) -> std::io::Result<std::net::SocketAddr> {
    let listener = std::net::TcpListener::bind(listen)?;
    let addr = listener.local_addr()?;
    let registry = Arc::new(registry);
    std::thread::Builder::new().name("metrics".into()).spawn(move || {
        for stream in listener.incoming().flatten() {
            if let Err(e) = answer(stream, &registry) {
                tracing::debug!("a metrics scrape failed: {e}");
            }
        }
    })?;
    Ok(addr)
}

fn answer(mut stream: std::net::TcpStream, registry: &Registry) -> std::io::Result<()> {
    stream.set_read_timeout(Some(std::time::Duration::from_secs(5)))?;
    // The request line and headers (a scrape sends no body); 8 KiB is plenty.
    let mut request = Vec::new();
    let mut buf = [0u8; 1024];
    while !request.windows(4).any(|w| w == b"\r\n\r\n") && request.len() < 8192 {
        let n = stream.read(&mut buf)?;
        if n == 0 {
            break;
        }
        request.extend_from_slice(&buf[..n]);
    }
    let line = String::from_utf8_lossy(&request);
    let path = line.split_whitespace().nth(1).unwrap_or("");
    let (status, kind, body) = if line.starts_with("GET ") && (path == "/metrics" || path.starts_with("/metrics?")) {
        let mut text = String::new();
        encode(&mut text, registry).map_err(std::io::Error::other)?;
        ("200 OK", "application/openmetrics-text; version=1.0.0; charset=utf-8", text)
    } else {
        ("404 Not Found", "text/plain; charset=utf-8", "only GET /metrics is served here\n".to_string())
    };
    write!(stream, "HTTP/1.1 {status}\r\nContent-Type: {kind}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n{body}", body.len())
}

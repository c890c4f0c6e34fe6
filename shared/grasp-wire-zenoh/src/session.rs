//! A member's zenoh session and its ports.

use crate::credit::{ReceiverCredits, SenderCredits};
use crate::keys;
use crate::router::client_config;
use crate::tls::Forwarder;
use grasp_cell_config::CellConfig;
use grasp_wire::bundle::{self, BundleWriter};
use grasp_wire::envelope;
use grasp_wire::signals;
use grasp_wire::transport::{Peer, Qos, Receiver, Sender, Stop, Transport, WireError, WireHeader};
use std::collections::{BTreeMap, VecDeque};
use std::marker::PhantomData;
use std::ops::Range;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};
use zenoh::Wait;
use zenoh::bytes::ZBytes;
use zenoh::liveliness::LivelinessToken;
use zenoh::pubsub::{Publisher, Subscriber};
use zenoh::qos::CongestionControl;
use zenoh::sample::SampleKind;

/// How often a receiver repeats its grants while idle (a grant lost with a broken link).
const REGRANT_EVERY: Duration = Duration::from_millis(500);

/// Messages a sender may have in flight to one receiver: the topic's buffer plus three, because
/// over a network a grant takes a round trip through the router before the sender sees it. With
/// the buffer alone, the one-frame queues (FRAMES, PREPARED) left a zenoh cell waiting on grants:
/// cores idle 21% of a run (perf), 0.59 of in-process throughput; with one more, 0.65 in two
/// runs (0.65-0.76 with direct links). Once the detector and the orchestrator's queue got
/// deeper, three more gave 42.0 / 42.9 images/s against 40.9 / 38.6 with one (2 scorers,
/// through the router; direct links 45.5 / 47.3 against 43.5 / 44.5: `grasp bench pipeline
/// --scorers 2 --config configs/zenoh-local.toml,ZPEER.toml`, each value twice, alternating;
/// ZPEER as in BENCHMARKS.md). The same deeper queue
/// over shared memory cost iceoryx2 throughput, so it is zenoh's only (BENCHMARKS.md, "zenoh on
/// one host").
const EXTRA_CREDIT: usize = 3;

/// Messages up to this size may wait in a bundle ([`Sender::send_coalesced`]): batches (48
/// particles) and scores; frames go at once.
const COALESCE_MAX: usize = 16 * 1024;

/// A bundle is sent once it holds this much: below zenoh's 64 KB batch, so it is never
/// fragmented on the link.
const BUNDLE_MAX: usize = 48 * 1024;

fn credit_window(qos: Qos) -> usize {
    qos.buffer.max(1) + EXTRA_CREDIT
}

fn err(what: impl std::fmt::Display, e: impl std::fmt::Display) -> WireError {
    WireError::Transport(format!("{what}: {e}"))
}

fn topic_err(topic: &str, what: &str, e: impl std::fmt::Display) -> WireError {
    WireError::Topic { topic: topic.into(), message: format!("{what}: {e}") }
}

/// Wakes a waiting member when a message arrives, so idling costs no latency.
#[derive(Default)]
struct Wake {
    generation: Mutex<u64>,
    cv: Condvar,
}

impl Wake {
    fn notify(&self) {
        *self.generation.lock().expect("wake lock") += 1;
        self.cv.notify_all();
    }
}

/// Ids unique to this process's ports: the incarnation plus a counter.
static NEXT_PORT: AtomicU64 = AtomicU64::new(1);

/// One process's membership of a zenoh cell.
pub struct Zenoh {
    session: zenoh::Session,
    cell: String,
    incarnation: u64,
    _token: Option<LivelinessToken>,
    peers: Arc<Mutex<BTreeMap<u64, Peer>>>,
    _peer_watch: Subscriber<()>,
    wake: Arc<Wake>,
    seen: AtomicU64,
    /// `[zenoh] coalesce`, for the senders.
    coalesce: bool,
    /// TLS for `tls/` endpoints (dropped after the session).
    _tls: Vec<Forwarder>,
}

fn new_incarnation() -> u64 {
    let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_nanos() as u64);
    // Time and pid, mixed: distinct for every process start on every host in practice.
    grasp_core::rng::fnv1a64(&[t.to_le_bytes(), u64::from(std::process::id()).to_le_bytes()].concat())
}

/// This process as a member named `name`.
fn this_process(name: &str, incarnation: u64) -> Peer {
    Peer { name: name.to_string(), incarnation, host: grasp_wire::host_name(), pid: std::process::id(), joined_ms: grasp_wire::unix_ms() }
}

impl Zenoh {
    /// Joins the cell of `cfg` as `name` (e.g. "cnn-scorer/3"): connects to its router, waiting
    /// up to `[zenoh] connect_timeout_ms`, and announces itself.
    pub fn join(cfg: &CellConfig, name: &str) -> Result<Self, WireError> {
        grasp_cell_config::validate_cell_name(&cfg.cell).map_err(WireError::Transport)?;
        let (config, tls) = client_config(&cfg.zenoh, cfg.zenoh.connect_timeout_ms)?;
        let session = crate::runtime::open(config).map_err(|e| {
            // zenoh sees only a closed link when our TLS handshake fails: name the reason.
            let tls_error = tls.iter().find_map(|f| f.last_error.lock().unwrap_or_else(|p| p.into_inner()).clone());
            let why = tls_error.map_or(String::new(), |t| format!(" (TLS: {t})"));
            err(format!("cannot reach cell {:?}'s router at {:?}{why}", cfg.cell, cfg.zenoh.connect), e)
        })?;
        Self::on(session, cfg, Some(name), tls)
    }

    /// Watches the cell's members without being one: `None` at once when no router answers
    /// (the cell is not up). A configuration that cannot work (an unreadable password file, a
    /// bad endpoint) is an error naming it, never taken for a cell that is down.
    pub fn observe(cfg: &CellConfig) -> Result<Option<Self>, WireError> {
        grasp_cell_config::validate_cell_name(&cfg.cell).map_err(WireError::Transport)?;
        // A client of the router even in a cell of direct links: it only watches, and as a
        // peer it saw none of the members' tokens (a running cell read as down).
        let watcher = grasp_cell_config::ZenohConfig { peer_listen: Vec::new(), ..cfg.zenoh.clone() };
        let (config, tls) = client_config(&watcher, 0)?;
        match crate::runtime::open(config) {
            Ok(session) => Self::on(session, cfg, None, tls).map(Some),
            Err(_) => Ok(None),
        }
    }

    /// The cell over a session connected to its router; a member when `name` is given.
    fn on(session: zenoh::Session, cfg: &CellConfig, name: Option<&str>, tls: Vec<Forwarder>) -> Result<Self, WireError> {
        signals::handle_termination_signals();
        let cell = cfg.cell.clone();
        let incarnation = new_incarnation();
        let wake = Arc::new(Wake::default());
        let peers: Arc<Mutex<BTreeMap<u64, Peer>>> = Arc::default();
        let (p, w, c) = (peers.clone(), wake.clone(), cell.clone());
        let peer_watch = session
            .liveliness()
            .declare_subscriber(keys::peers(&cell))
            .history(true)
            .callback(move |s| {
                let Some(peer) = keys::parse_peer(&c, s.key_expr().as_str()) else { return };
                let mut peers = p.lock().expect("peers lock");
                match s.kind() {
                    SampleKind::Put => peers.insert(peer.incarnation, peer),
                    SampleKind::Delete => peers.remove(&peer.incarnation),
                };
                w.notify();
            })
            .wait()
            .map_err(|e| err("cannot watch the cell's members", e))?;
        // The watch's history arrives in the background; ask once and wait for the answer, so
        // the first `peers()` already knows who is up (a client deciding whether to start a cell
        // must not see an empty cell that is not empty).
        let replies = session
            .liveliness()
            .get(keys::peers(&cell))
            .timeout(Duration::from_secs(5))
            .wait()
            .map_err(|e| err("cannot list the cell's members", e))?;
        while let Ok(reply) = replies.recv() {
            if let Ok(s) = reply.result()
                && let Some(peer) = keys::parse_peer(&cell, s.key_expr().as_str())
            {
                peers.lock().expect("peers lock").insert(peer.incarnation, peer);
            }
        }
        let token = match name {
            Some(n) => Some(
                session
                    .liveliness()
                    .declare_token(keys::peer(&cell, &this_process(n, incarnation)))
                    .wait()
                    .map_err(|e| err(format!("cannot join cell {cell:?} as {n:?}"), e))?,
            ),
            None => None,
        };
        Ok(Zenoh {
            session,
            cell,
            incarnation,
            _token: token,
            peers,
            _peer_watch: peer_watch,
            wake,
            seen: AtomicU64::new(0),
            coalesce: cfg.zenoh.coalesce,
            _tls: tls,
        })
    }

    pub fn incarnation(&self) -> u64 {
        self.incarnation
    }

    fn port_id(&self) -> u64 {
        self.incarnation.wrapping_add(NEXT_PORT.fetch_add(1, Ordering::Relaxed).wrapping_mul(0x9e37_79b9_7f4a_7c15))
    }
}

pub struct ZenohSender<H: WireHeader> {
    publisher: Publisher<'static>,
    /// Messages of `send_coalesced` not yet sent, in order.
    held: BundleWriter,
    /// `[zenoh] coalesce`: false sends every message at once.
    coalesce: bool,
    credits: Arc<Mutex<SenderCredits>>,
    id: u64,
    topic: String,
    _receivers: Subscriber<()>,
    _grants: Subscriber<()>,
    _header: PhantomData<H>,
}

/// A received message: where it lies in the zenoh payload that carried it (one bundle).
type Received = (ZBytes, Range<usize>);

pub struct ZenohReceiver<H: WireHeader> {
    session: zenoh::Session,
    queue: Arc<Mutex<VecDeque<Received>>>,
    refused: Arc<AtomicU64>,
    credits: ReceiverCredits,
    cell: String,
    topic: String,
    id: u64,
    dropped: u64,
    last_grants: Instant,
    _data: Subscriber<()>,
    _token: LivelinessToken,
    _header: PhantomData<H>,
}

impl<H: WireHeader> ZenohSender<H> {
    /// Takes a credit of every receiver and adds the message to `held`; 0 (nothing taken or
    /// held) when a receiver has none left or nobody listens.
    fn hold(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> usize {
        let Some(n) = self.credits.lock().expect("credits lock").take() else { return 0 };
        if n > 0 {
            let id = self.id;
            self.held.push(envelope::prefix_len::<H>() + len, |out| envelope::write(out, id, header, fill));
        }
        n
    }
}

impl<H: WireHeader> Sender<H> for ZenohSender<H> {
    fn send(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        // What is held goes first, in its own put: order is kept and a large message is not
        // copied into a bundle.
        self.flush()?;
        let n = self.hold(header, len, fill);
        self.flush()?;
        Ok(n)
    }

    fn send_coalesced(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        if !self.coalesce || len > COALESCE_MAX {
            return self.send(header, len, fill);
        }
        let n = self.hold(header, len, fill);
        if n == 0 || self.held.len() >= BUNDLE_MAX {
            // Out of credit: what is held must reach the receiver, or its grants never come.
            self.flush()?;
        }
        Ok(n)
    }

    fn flush(&mut self) -> Result<(), WireError> {
        if self.held.is_empty() {
            return Ok(());
        }
        self.publisher.put(self.held.take()).wait().map_err(|e| topic_err(&self.topic, "send failed", e))
    }

    fn receivers(&self) -> usize {
        self.credits.lock().expect("credits lock").receivers()
    }
}

impl<H: WireHeader> ZenohReceiver<H> {
    fn grant(&self, tx: u64, total: u64) {
        let key = keys::credit(&self.cell, &self.topic, self.id, tx);
        if let Err(e) = self.session.put(key, total.to_le_bytes().to_vec()).congestion_control(CongestionControl::Block).wait() {
            tracing::warn!(topic = self.topic, "cannot send a credit grant: {e}");
        }
    }
}

impl<H: WireHeader> Receiver<H> for ZenohReceiver<H> {
    fn recv<R>(&mut self, f: impl FnOnce(&H, &[u8]) -> R) -> Result<Option<R>, WireError> {
        loop {
            let next = self.queue.lock().expect("queue lock").pop_front();
            let Some(z) = next else {
                if self.last_grants.elapsed() > REGRANT_EVERY {
                    self.last_grants = Instant::now();
                    for (tx, total) in self.credits.grants() {
                        self.grant(tx, total);
                    }
                }
                return Ok(None);
            };
            let (z, range) = z;
            let bytes = z.to_bytes();
            match envelope::parse::<H>(&bytes[range]) {
                Ok((tx, h, payload)) => {
                    if let Some(total) = self.credits.consumed(tx) {
                        self.grant(tx, total);
                    }
                    return Ok(Some(f(&h, payload)));
                }
                Err(e) => {
                    self.dropped += 1;
                    tracing::warn!(topic = self.topic, "dropped a malformed message: {e:?}");
                }
            }
        }
    }

    fn dropped(&self) -> u64 {
        self.dropped + self.refused.load(Ordering::Relaxed)
    }
}

impl<H: WireHeader> Drop for ZenohSender<H> {
    fn drop(&mut self) {
        // Best effort, like any message sent just before a sender goes.
        let _ = self.flush();
    }
}

/// The messages of one received bundle, each as its bytes and where it lies in them; `None`
/// when it is not a bundle. A lone (often large) message is found from its first four bytes
/// and kept as zenoh gave it. A bundle of several is made contiguous once, here, so that
/// reading each of its messages later borrows the bytes instead of gathering them again.
fn messages_of(payload: &ZBytes) -> Option<Vec<Received>> {
    let mut head = [0u8; bundle::RECORD_PREFIX];
    std::io::Read::read_exact(&mut payload.reader(), &mut head).ok()?;
    if let Some(one) = bundle::single(head, payload.len()) {
        return Some(vec![(payload.clone(), one)]);
    }
    let bytes = payload.to_bytes();
    let ranges = bundle::split(&bytes).ok()?;
    let whole = match bytes {
        std::borrow::Cow::Borrowed(_) => payload.clone(),
        std::borrow::Cow::Owned(gathered) => ZBytes::from(gathered),
    };
    Some(ranges.into_iter().map(|r| (whole.clone(), r)).collect())
}

impl Transport for Zenoh {
    type Sender<H: WireHeader> = ZenohSender<H>;
    type Receiver<H: WireHeader> = ZenohReceiver<H>;

    fn sender<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<ZenohSender<H>, WireError> {
        let id = self.port_id();
        let credits = Arc::new(Mutex::new(SenderCredits::new(credit_window(qos))));
        let c = credits.clone();
        let receivers = self
            .session
            .liveliness()
            .declare_subscriber(keys::receivers(&self.cell, topic))
            .history(true)
            .callback(move |s| {
                let Some(rx) = keys::id_chunk(s.key_expr().as_str(), 0) else { return };
                let mut c = c.lock().expect("credits lock");
                match s.kind() {
                    SampleKind::Put => c.joined(rx),
                    SampleKind::Delete => c.left(rx),
                }
            })
            .wait()
            .map_err(|e| topic_err(topic, "cannot watch receivers", e))?;
        let (c, w) = (credits.clone(), self.wake.clone());
        let grants = self
            .session
            .declare_subscriber(keys::credits_for(&self.cell, topic, id))
            .callback(move |s| {
                let (Some(rx), Ok(total)) = (keys::id_chunk(s.key_expr().as_str(), 1), <[u8; 8]>::try_from(&*s.payload().to_bytes())) else { return };
                c.lock().expect("credits lock").granted(rx, u64::from_le_bytes(total));
                w.notify();
            })
            .wait()
            .map_err(|e| topic_err(topic, "cannot watch credit grants", e))?;
        let publisher = self
            .session
            .declare_publisher(keys::data(&self.cell, topic))
            .congestion_control(CongestionControl::Block)
            .express(true)
            .wait()
            .map_err(|e| topic_err(topic, "cannot create sender", e))?;
        Ok(ZenohSender {
            publisher,
            held: BundleWriter::default(),
            coalesce: self.coalesce,
            credits,
            id,
            topic: topic.into(),
            _receivers: receivers,
            _grants: grants,
            _header: PhantomData,
        })
    }

    fn receiver<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<ZenohReceiver<H>, WireError> {
        let id = self.port_id();
        let queue: Arc<Mutex<VecDeque<Received>>> = Arc::default();
        let refused = Arc::new(AtomicU64::new(0));
        // Credits bound the queue at `buffer` per sender; this cap only guards against a peer
        // that ignores them.
        let cap = credit_window(qos) * (qos.max_senders.max(1) + 1) + 16;
        let (q, o, w, t) = (queue.clone(), refused.clone(), self.wake.clone(), topic.to_string());
        let data = self
            .session
            .declare_subscriber(keys::data(&self.cell, topic))
            .callback(move |s| {
                let Some(messages) = messages_of(s.payload()) else {
                    o.fetch_add(1, Ordering::Relaxed);
                    tracing::warn!(topic = t, "dropped a malformed bundle");
                    return;
                };
                let mut q = q.lock().expect("queue lock");
                if q.len() + messages.len() > cap {
                    o.fetch_add(messages.len() as u64, Ordering::Relaxed);
                    tracing::warn!(topic = t, "a sender overran its credits; messages dropped");
                    return;
                }
                q.extend(messages);
                drop(q);
                w.notify();
            })
            .wait()
            .map_err(|e| topic_err(topic, "cannot create receiver", e))?;
        // Announced after the subscriber exists, so a sender that sees the token reaches it.
        let token = self
            .session
            .liveliness()
            .declare_token(keys::receiver(&self.cell, topic, id))
            .wait()
            .map_err(|e| topic_err(topic, "cannot announce receiver", e))?;
        Ok(ZenohReceiver {
            session: self.session.clone(),
            queue,
            refused,
            credits: ReceiverCredits::new(credit_window(qos)),
            cell: self.cell.clone(),
            topic: topic.into(),
            id,
            dropped: 0,
            last_grants: Instant::now(),
            _data: data,
            _token: token,
            _header: PhantomData,
        })
    }

    fn peers(&self) -> Result<Vec<Peer>, WireError> {
        Ok(self.peers.lock().expect("peers lock").values().cloned().collect())
    }

    fn wait(&self, d: Duration) -> Result<(), Stop> {
        // Signals are checked at least this often while waiting.
        const SLICE: Duration = Duration::from_millis(20);
        let deadline = Instant::now() + d;
        let mut g = self.wake.generation.lock().expect("wake lock");
        loop {
            if signals::interrupted() {
                return Err(Stop);
            }
            // A message that came since the last wait ends this one at once.
            if *g != self.seen.load(Ordering::Relaxed) {
                self.seen.store(*g, Ordering::Relaxed);
                return Ok(());
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(());
            }
            g = self.wake.cv.wait_timeout(g, (deadline - now).min(SLICE)).expect("wake lock").0;
        }
    }

    fn wakes_on_arrival(&self) -> bool {
        true
    }
}

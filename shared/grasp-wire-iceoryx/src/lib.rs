//! The iceoryx2 backend of the grasp wire: zero-copy shared memory between the processes of
//! one host.
//!
//! Each cell gets its own iceoryx2 file prefix, so cells (and parallel tests) never see each
//! other's services. A message is one `[u8]` sample laid out by [`grasp_wire::envelope`] (the
//! payload is read in place, in shared memory). Senders never block and never overwrite: safe
//! overflow is off, so a receiver's queue of [`Qos::buffer`] samples is the credit it grants,
//! and a full receiver is reported to the caller.

use grasp_wire::envelope::{self, prefix_len};
use grasp_wire::signals;
use grasp_wire::transport::{Peer, Qos, Receiver, Sender, Stop, Transport, WireError, WireHeader};
use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::marker::PhantomData;
use std::time::Duration;

/// One process's node in a cell.
pub struct Iceoryx {
    node: Node<ipc::Service>,
    config: Config,
    incarnation: u64,
}

fn err(e: impl std::fmt::Debug) -> WireError {
    WireError::Transport(format!("{e:?}"))
}

/// The file-name prefix of everything iceoryx2 keeps for `cell`.
fn cell_prefix(cell: &str) -> String {
    format!("grasp_{cell}_")
}

fn cell_config(cell: &str) -> Result<Config, WireError> {
    grasp_cell_config::validate_cell_name(cell).map_err(WireError::Transport)?;
    let mut config = Config::default();
    config.global.prefix = FileName::new(cell_prefix(cell).as_bytes()).map_err(err)?;
    // Dead nodes are reclaimed at known points only: by the launcher before it starts and
    // after it stopped a cell, and by the orchestrator when a scorer dies. Several processes
    // cleaning the same dead node at once (every node does it on creation by default) race
    // and can leave half-removed nodes that no one can reclaim later.
    config.global.node.cleanup_dead_nodes_on_creation = false;
    config.global.node.cleanup_dead_nodes_on_destruction = false;
    Ok(config)
}

impl Iceoryx {
    /// Joins `cell` as the node `name` (e.g. "cnn-scorer/3"). Termination signals are caught so
    /// [`Transport::wait`] can report them and the process can leave cleanly.
    pub fn join(cell: &str, name: &str) -> Result<Self, WireError> {
        signals::handle_termination_signals();
        let config = cell_config(cell)?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(name).map_err(err)?)
            .config(&config)
            // grasp_wire::signals is the process's one handler.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| WireError::Transport(format!("cannot join cell {cell:?} as {name:?}: {e:?}")))?;
        let incarnation = fold(node.id().value());
        Ok(Iceoryx { node, config, incarnation })
    }

    /// Removes what crashed processes of `cell` left behind; returns how many dead nodes were
    /// cleaned. Run before a cell starts.
    pub fn clean_dead_nodes(cell: &str) -> Result<usize, WireError> {
        Ok(scan(&cell_config(cell)?, true)?.1)
    }

    /// With no process of `cell` alive, removes every file iceoryx2 still keeps for it (its
    /// persistent 16-byte node counter aside). A safety net after [`Self::clean_dead_nodes`]:
    /// iceoryx2 can leave a half-removed dead node (no details file, so no config to clean it
    /// with) that its API no longer reclaims. Returns the files removed; does nothing while any
    /// node of the cell is alive.
    pub fn purge_idle_cell(cell: &str) -> Result<usize, WireError> {
        let config = cell_config(cell)?;
        if !scan(&config, false)?.0.is_empty() {
            return Ok(0);
        }
        let prefix = cell_prefix(cell);
        let root = std::path::PathBuf::from(config.global.root_path().as_string().to_string());
        let mut removed = 0;
        for dir in [root.as_path(), std::path::Path::new("/dev/shm")] {
            removed += purge(dir, &prefix);
        }
        Ok(removed)
    }

    /// Live node names of `cell`, without joining it (and without reclaiming dead ones).
    pub fn live_nodes(cell: &str) -> Result<Vec<Peer>, WireError> {
        Ok(scan(&cell_config(cell)?, false)?.0)
    }
}

/// The cell's live nodes and, with `reclaim_dead`, how many dead ones had their stale
/// resources removed.
fn scan(config: &Config, reclaim_dead: bool) -> Result<(Vec<Peer>, usize), WireError> {
    let mut peers = Vec::new();
    let mut dead = Vec::new();
    // Shared memory never leaves this host: every node is on it.
    let host = grasp_wire::host_name();
    Node::<ipc::Service>::list(config, |state| {
        match state {
            NodeState::Alive(view) => {
                if let Some(d) = view.details() {
                    peers.push(peer(d.name().as_str(), view.id(), &host));
                }
            }
            NodeState::Dead(view) if reclaim_dead => dead.push(view),
            _ => {}
        }
        CallbackProgression::Continue
    })
    .map_err(err)?;
    let mut cleaned = 0;
    for view in dead {
        // A peer that crashed (kill -9) leaves its ports and shared memory: reclaim them now so
        // its services can be reopened and its senders stop counting.
        match view.try_remove_stale_resources() {
            Ok(()) => cleaned += 1,
            Err(e) => tracing::warn!("could not clean up a dead node: {e:?}"),
        }
    }
    Ok((peers, cleaned))
}

/// Removes files named `prefix*` below `dir` (and node folders left empty by that).
fn purge(dir: &std::path::Path, prefix: &str) -> usize {
    let mut removed = 0;
    for e in std::fs::read_dir(dir).into_iter().flatten().flatten() {
        let path = e.path();
        let name = e.file_name().to_string_lossy().to_string();
        if path.is_dir() {
            let inner = purge(&path, prefix);
            removed += inner;
            if inner > 0 && name.bytes().all(|b| b.is_ascii_digit()) {
                // A node's folder (named by its id) that held this cell's files: removed once
                // empty. Folders we took nothing from are another cell's business.
                let _ = std::fs::remove_dir(&path);
            }
        } else if name.starts_with(prefix) && !name.ends_with(".global_mgmt") && std::fs::remove_file(&path).is_ok() {
            removed += 1;
        }
    }
    removed
}

/// A live node on `host` as a [`Peer`]: its id holds the pid and the creation time of the
/// process that made it.
fn peer(name: &str, id: &iceoryx2::identifiers::UniqueNodeId, host: &str) -> Peer {
    let pid = id.pid::<ipc::Service>().map_or(0, |p| p.value() as u32);
    let joined_ms = id.creation_time::<ipc::Service>().ok().map_or(0, |t| wall_ms(&t));
    Peer { name: name.to_string(), incarnation: fold(id.value()), host: host.to_string(), pid, joined_ms }
}

/// The wall-clock time of an iceoryx2 time stamp, which is taken on the monotonic clock where
/// the host has one: now, less how long ago it was on its own clock.
fn wall_ms(t: &iceoryx2_bb_posix::clock::Time) -> u64 {
    let now = iceoryx2_bb_posix::clock::Time::now_with_clock(t.clock_type()).map_or(t.as_duration(), |n| n.as_duration());
    grasp_wire::unix_ms().saturating_sub(now.saturating_sub(t.as_duration()).as_millis() as u64)
}

/// A node's 128-bit unique id as the 64-bit incarnation of [`Peer`].
fn fold(id: u128) -> u64 {
    (id as u64) ^ ((id >> 64) as u64)
}

/// Opens (or creates) a topic's service. A process killed while creating one leaves it "hanging
/// in creation" for good, and every later open fails: then the cell's unfinished services are
/// removed ([`remove_unfinished_services`]) and the open is tried once more.
fn open_service(node: &Node<ipc::Service>, config: &Config, topic: &str, qos: Qos) -> Result<PubSubFactory<ipc::Service, [u8], ()>, WireError> {
    let name: ServiceName = topic.try_into().map_err(|e| WireError::Topic { topic: topic.into(), message: format!("bad name: {e:?}") })?;
    let opened = build_service(node, &name, qos);
    let opened = match opened {
        Err(e) if format!("{e:?}").contains("HangsInCreation") => {
            let removed = remove_unfinished_services(config);
            tracing::warn!(topic, removed, "a service was left half-created by a process that died; its files were removed");
            build_service(node, &name, qos)
        }
        other => other,
    };
    opened.map_err(|e| WireError::Topic { topic: topic.into(), message: format!("cannot open: {e:?}") })
}

fn build_service(
    node: &Node<ipc::Service>,
    name: &ServiceName,
    qos: Qos,
) -> Result<PubSubFactory<ipc::Service, [u8], ()>, iceoryx2::service::builder::publish_subscribe::PublishSubscribeOpenOrCreateError> {
    node.service_builder(name)
        .publish_subscribe::<[u8]>()
        .enable_safe_overflow(false)
        .history_size(0)
        .subscriber_max_buffer_size(qos.buffer)
        .max_publishers(qos.max_senders)
        .max_subscribers(qos.max_receivers)
        .max_nodes(qos.max_senders + qos.max_receivers + 2)
        .open_or_create()
}

/// Removes the files of this cell's services whose creation never finished: a finished
/// service's static config is made read-only by iceoryx2, one still being written is not. Only
/// files untouched for longer than iceoryx2's creation timeout (1 s) go, so a creation that is
/// merely slow is left alone. Returns how many files went.
fn remove_unfinished_services(config: &Config) -> usize {
    let root = std::path::PathBuf::from(config.global.root_path().as_string().to_string());
    let services = root.join(config.global.service.directory.as_string().to_string());
    let prefix = config.global.prefix.as_string().to_string();
    let mut removed = 0;
    for e in std::fs::read_dir(&services).into_iter().flatten().flatten() {
        let name = e.file_name().to_string_lossy().to_string();
        let Some(stem) = name.strip_prefix(prefix.as_str()).and_then(|_| name.strip_suffix(".service")) else { continue };
        let Ok(meta) = e.metadata() else { continue };
        let writable = std::os::unix::fs::PermissionsExt::mode(&meta.permissions()) & 0o200 != 0;
        let stale = meta.modified().ok().and_then(|m| m.elapsed().ok()).is_some_and(|age| age > std::time::Duration::from_secs(1));
        if writable && stale {
            // Its static config, dynamic config and data segments all start with the stem.
            for dir in [root.as_path(), std::path::Path::new("/dev/shm")] {
                removed += purge(dir, stem);
            }
        }
    }
    removed
}

pub struct IoxSender<H: WireHeader> {
    publisher: Publisher<ipc::Service, [u8], ()>,
    service: PubSubFactory<ipc::Service, [u8], ()>,
    topic: String,
    sender: u64,
    _header: PhantomData<H>,
}

pub struct IoxReceiver<H: WireHeader> {
    subscriber: Subscriber<ipc::Service, [u8], ()>,
    _service: PubSubFactory<ipc::Service, [u8], ()>,
    topic: String,
    dropped: u64,
    _header: PhantomData<H>,
}

impl<H: WireHeader> Sender<H> for IoxSender<H> {
    fn send(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        let topic = &self.topic;
        let total = prefix_len::<H>() + len;
        let sample = self
            .publisher
            .loan_slice_uninit(total)
            .map_err(|e| WireError::Topic { topic: topic.clone(), message: format!("cannot loan {total} bytes: {e:?}") })?;
        let mut sample = sample.write_from_fn(|_| 0u8);
        let buf = sample.payload_mut();
        envelope::write_prefix(buf, self.sender, header);
        fill(&mut buf[prefix_len::<H>()..]);
        sample.send().map_err(|e| WireError::Topic { topic: topic.clone(), message: format!("send failed: {e:?}") })
    }

    fn receivers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

impl<H: WireHeader> Receiver<H> for IoxReceiver<H> {
    fn recv<R>(&mut self, f: impl FnOnce(&H, &[u8]) -> R) -> Result<Option<R>, WireError> {
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => match envelope::parse::<H>(sample.payload()) {
                    Ok((_, h, payload)) => return Ok(Some(f(&h, payload))),
                    Err(e) => {
                        self.dropped += 1;
                        tracing::warn!(topic = self.topic, "dropped a malformed message: {e:?}");
                    }
                },
                Ok(None) => return Ok(None),
                Err(e) => return Err(WireError::Topic { topic: self.topic.clone(), message: format!("receive failed: {e:?}") }),
            }
        }
    }

    fn dropped(&self) -> u64 {
        self.dropped
    }
}

impl Transport for Iceoryx {
    type Sender<H: WireHeader> = IoxSender<H>;
    type Receiver<H: WireHeader> = IoxReceiver<H>;

    fn sender<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<IoxSender<H>, WireError> {
        let service = open_service(&self.node, &self.config, topic, qos)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(qos.initial_bytes.max(1) + prefix_len::<H>())
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| WireError::Topic { topic: topic.into(), message: format!("cannot create sender: {e:?}") })?;
        Ok(IoxSender { publisher, service, topic: topic.into(), sender: self.incarnation, _header: PhantomData })
    }

    fn receiver<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<IoxReceiver<H>, WireError> {
        let service = open_service(&self.node, &self.config, topic, qos)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map_err(|e| WireError::Topic { topic: topic.into(), message: format!("cannot create receiver: {e:?}") })?;
        Ok(IoxReceiver { subscriber, _service: service, topic: topic.into(), dropped: 0, _header: PhantomData })
    }

    fn peers(&self) -> Result<Vec<Peer>, WireError> {
        Ok(scan(&self.config, true)?.0)
    }

    fn wait(&self, d: Duration) -> Result<(), Stop> {
        // Slices, so a signal ends a long wait soon.
        const SLICE: Duration = Duration::from_millis(20);
        let deadline = std::time::Instant::now() + d;
        loop {
            if signals::interrupted() {
                return Err(Stop);
            }
            let left = deadline.saturating_duration_since(std::time::Instant::now());
            if left.is_zero() {
                return Ok(());
            }
            std::thread::sleep(left.min(SLICE));
        }
    }
}

//! The iceoryx2 backend: zero-copy shared memory between the processes of one host.
//!
//! Each cell gets its own iceoryx2 file prefix, so cells (and parallel tests) never see each
//! other's services. Senders never block and never overwrite: safe overflow is off and a full
//! receiver is reported to the caller (see [`Qos::buffer`]).

use crate::transport::{Peer, Qos, Receiver, Sender, Stop, Transport, WireError, WireHeader};
use iceoryx2::node::NodeView;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;
use std::time::Duration;

/// SIGINT or SIGTERM seen by this process (by [`interrupted`] or by a node's wait, which both
/// consume iceoryx2's record of the signal): latched, so every later check sees it too.
static INTERRUPTED: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);

/// Installs iceoryx2's SIGINT/SIGTERM handler now, before this process has a node: a client
/// that starts a cell (which takes seconds) stops in order on Ctrl-C instead of dying with
/// the cell half started.
pub fn handle_termination_signals() {
    let _ = iceoryx2_bb_posix::signal::SignalHandler::last_signal();
}

/// Whether SIGINT or SIGTERM arrived (after [`handle_termination_signals`]).
pub fn interrupted() -> bool {
    use std::sync::atomic::Ordering::Relaxed;
    if iceoryx2_bb_posix::signal::SignalHandler::termination_requested() {
        INTERRUPTED.store(true, Relaxed);
    }
    INTERRUPTED.load(Relaxed)
}

/// One process's node in a cell.
pub struct Iceoryx {
    node: Node<ipc::Service>,
    config: Config,
}

fn err(e: impl std::fmt::Debug) -> WireError {
    WireError::Transport(format!("{e:?}"))
}

/// Cell names become file-name prefixes (`grasp_<cell>_`): short and plain, and without `_`,
/// which ends the prefix: with it allowed, cleaning cell `a` (prefix `grasp_a_`) would delete
/// the shared memory of a live cell `a_b`.
pub fn validate_cell_name(cell: &str) -> Result<(), WireError> {
    if cell.is_empty() || cell.len() > 40 || !cell.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-') {
        return Err(WireError::Transport(format!("cell name {cell:?} must be 1-40 characters of A-Z a-z 0-9 and -")));
    }
    Ok(())
}

/// The file-name prefix of everything iceoryx2 keeps for `cell`.
fn cell_prefix(cell: &str) -> String {
    format!("grasp_{cell}_")
}

fn cell_config(cell: &str) -> Result<Config, WireError> {
    validate_cell_name(cell)?;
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
        let config = cell_config(cell)?;
        let node = NodeBuilder::new()
            .name(&NodeName::new(name).map_err(err)?)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::HandleTerminationRequests)
            .create::<ipc::Service>()
            .map_err(|e| WireError::Transport(format!("cannot join cell {cell:?} as {name:?}: {e:?}")))?;
        Ok(Iceoryx { node, config })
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
    Node::<ipc::Service>::list(config, |state| {
        match state {
            NodeState::Alive(view) => {
                if let Some(d) = view.details() {
                    peers.push(Peer { name: d.name().as_str().to_string(), pid: view_pid(d) });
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

fn view_pid(d: &iceoryx2::node::NodeDetails) -> i32 {
    d.process_id().value()
}

fn open_service<H: WireHeader>(node: &Node<ipc::Service>, topic: &str, qos: Qos) -> Result<PubSubFactory<ipc::Service, [u8], H>, WireError> {
    let name: ServiceName = topic.try_into().map_err(|e| WireError::Topic { topic: topic.into(), message: format!("bad name: {e:?}") })?;
    node.service_builder(&name)
        .publish_subscribe::<[u8]>()
        .user_header::<H>()
        .enable_safe_overflow(false)
        .history_size(0)
        .subscriber_max_buffer_size(qos.buffer)
        .max_publishers(qos.max_senders)
        .max_subscribers(qos.max_receivers)
        .max_nodes(qos.max_senders + qos.max_receivers + 2)
        .open_or_create()
        .map_err(|e| WireError::Topic { topic: topic.into(), message: format!("cannot open: {e:?}") })
}

pub struct IoxSender<H: WireHeader> {
    publisher: Publisher<ipc::Service, [u8], H>,
    service: PubSubFactory<ipc::Service, [u8], H>,
    topic: String,
}

pub struct IoxReceiver<H: WireHeader> {
    subscriber: Subscriber<ipc::Service, [u8], H>,
    _service: PubSubFactory<ipc::Service, [u8], H>,
    topic: String,
}

impl<H: WireHeader> Sender<H> for IoxSender<H> {
    fn send(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        let topic = &self.topic;
        let mut sample = self
            .publisher
            .loan_slice(len)
            .map_err(|e| WireError::Topic { topic: topic.clone(), message: format!("cannot loan {len} bytes: {e:?}") })?;
        *sample.user_header_mut() = *header;
        fill(sample.payload_mut());
        sample.send().map_err(|e| WireError::Topic { topic: topic.clone(), message: format!("send failed: {e:?}") })
    }

    fn receivers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

impl<H: WireHeader> Receiver<H> for IoxReceiver<H> {
    fn recv<R>(&mut self, f: impl FnOnce(&H, &[u8]) -> R) -> Result<Option<R>, WireError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(f(sample.user_header(), sample.payload()))),
            Ok(None) => Ok(None),
            Err(e) => Err(WireError::Topic { topic: self.topic.clone(), message: format!("receive failed: {e:?}") }),
        }
    }
}

impl Transport for Iceoryx {
    type Sender<H: WireHeader> = IoxSender<H>;
    type Receiver<H: WireHeader> = IoxReceiver<H>;

    fn sender<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<IoxSender<H>, WireError> {
        let service = open_service::<H>(&self.node, topic, qos)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(qos.initial_bytes.max(1))
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .backpressure_strategy(BackpressureStrategy::DiscardData)
            .create()
            .map_err(|e| WireError::Topic { topic: topic.into(), message: format!("cannot create sender: {e:?}") })?;
        Ok(IoxSender { publisher, service, topic: topic.into() })
    }

    fn receiver<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<IoxReceiver<H>, WireError> {
        let service = open_service::<H>(&self.node, topic, qos)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(qos.buffer)
            .create()
            .map_err(|e| WireError::Topic { topic: topic.into(), message: format!("cannot create receiver: {e:?}") })?;
        Ok(IoxReceiver { subscriber, _service: service, topic: topic.into() })
    }

    fn peers(&self) -> Result<Vec<Peer>, WireError> {
        Ok(scan(&self.config, true)?.0)
    }

    fn wait(&self, d: Duration) -> Result<(), Stop> {
        if INTERRUPTED.load(std::sync::atomic::Ordering::Relaxed) {
            return Err(Stop);
        }
        self.node.wait(d).map_err(|_| {
            INTERRUPTED.store(true, std::sync::atomic::Ordering::Relaxed);
            Stop
        })
    }
}

//! The one transport trait: publish/subscribe of header + bytes messages, request/reply built
//! from a pair of topics, and the liveness of peer processes.

use std::time::Duration;

/// A header type that may cross process boundaries: plain `#[repr(C)]` data, no pointers.
pub trait WireHeader: iceoryx2::prelude::ZeroCopySend + Default + std::fmt::Debug + Copy + Send + 'static {}

impl<T: iceoryx2::prelude::ZeroCopySend + Default + std::fmt::Debug + Copy + Send + 'static> WireHeader for T {}

/// Quality of service of one topic. Both ends of a topic must ask for the same values, so they
/// are defined once per topic in [`crate::topics`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Messages a receiver holds before a sender sees it as full. Never overwritten: a full
    /// receiver makes `send` deliver to nobody, and the sender keeps the message and retries.
    pub buffer: usize,
    pub max_senders: usize,
    pub max_receivers: usize,
    /// Payload bytes reserved up front; larger payloads grow the pool.
    pub initial_bytes: usize,
}

/// Why a transport call failed.
#[derive(Debug, thiserror::Error)]
pub enum WireError {
    #[error("transport: {0}")]
    Transport(String),
    #[error("topic {topic}: {message}")]
    Topic { topic: String, message: String },
}

/// The process was asked to stop (SIGINT / SIGTERM).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Stop;

/// Another process of the cell as the transport sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Peer {
    pub name: String,
    pub pid: i32,
}

/// Sends messages on one topic.
pub trait Sender<H: WireHeader> {
    /// Sends `header` and a payload of `len` bytes that `fill` writes in place. Returns how many
    /// receivers got it: fewer than [`Sender::receivers`] means a receiver was full and the
    /// message did not reach it.
    fn send(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError>;

    /// Sends a payload that is already in memory.
    fn send_bytes(&mut self, header: &H, bytes: &[u8]) -> Result<usize, WireError> {
        self.send(header, bytes.len(), |out| out.copy_from_slice(bytes))
    }

    /// Receivers connected now.
    fn receivers(&self) -> usize;
}

/// Receives messages of one topic, oldest first.
pub trait Receiver<H: WireHeader> {
    /// Hands the oldest waiting message to `f` (a view, valid only inside `f`) and returns what
    /// `f` returns; `None` when nothing waits.
    fn recv<R>(&mut self, f: impl FnOnce(&H, &[u8]) -> R) -> Result<Option<R>, WireError>;
}

/// A process's connection to its cell.
pub trait Transport {
    type Sender<H: WireHeader>: Sender<H>;
    type Receiver<H: WireHeader>: Receiver<H>;

    fn sender<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<Self::Sender<H>, WireError>;
    fn receiver<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<Self::Receiver<H>, WireError>;

    /// The live processes of the cell. Processes found dead have their stale resources
    /// removed, so a crashed peer never blocks the cell.
    fn peers(&self) -> Result<Vec<Peer>, WireError>;

    /// Sleeps for `d` unless a termination signal arrived.
    fn wait(&self, d: Duration) -> Result<(), Stop>;
}

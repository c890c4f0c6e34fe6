//! The one transport trait: publish/subscribe of header + bytes messages with flow control
//! granted by the receiver, and the liveness of peer processes. Backends live in their own
//! crates (grasp-wire-iceoryx, grasp-wire-zenoh); services only see this trait.

use std::time::Duration;

/// A header type that may cross process boundaries as its bytes.
///
/// # Safety
/// The type is `#[repr(C)]`, made only of integers, floats and arrays of them, with no
/// implicit padding (explicit `reserved` fields instead, sizes asserted at compile time):
/// every byte of it is initialised and every bit pattern is a valid value. Implement it with
/// [`crate::wire_header!`].
pub unsafe trait WireHeader: Default + std::fmt::Debug + Copy + Send + Sync + 'static {
    /// Name and layout version (`grasp.FrameHeader.v2`): a receiver drops, and counts,
    /// messages whose sender speaks another version, instead of misreading them.
    const TYPE_NAME: &'static str;

    /// Tag of [`Self::TYPE_NAME`] that travels in every message.
    fn type_tag() -> u64 {
        grasp_core::rng::fnv1a64(Self::TYPE_NAME.as_bytes())
    }
}

/// Implements [`WireHeader`] for a `#[repr(C)]` header with no implicit padding.
#[macro_export]
macro_rules! wire_header {
    ($t:ty, $name:literal) => {
        // SAFETY: the header is #[repr(C)] plain numbers with explicit padding; its size is
        // asserted equal to the sum of its fields beside its definition.
        unsafe impl $crate::transport::WireHeader for $t {
            const TYPE_NAME: &'static str = $name;
        }
    };
}

/// Quality of service of one topic. Both ends of a topic must ask for the same values, so they
/// are defined once per topic in [`crate::topics`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Qos {
    /// Credits a receiver grants each sender: how many of its messages the receiver holds
    /// unread before that sender sees it as full. Never overwritten: a full receiver makes
    /// `send` deliver to nobody, and the sender keeps the message and retries. Over shared
    /// memory the receiver's queue enforces it; over a network the receiver sends grants back.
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
    /// Unique per process start: a peer that restarts under the same name is a new peer (a pid
    /// would not do across hosts, and can be reused).
    pub incarnation: u64,
    /// Where an operator finds the process: its host's name, its pid there, and when it
    /// joined the cell (ms since the Unix epoch, by that host's clock).
    pub host: String,
    pub pid: u32,
    pub joined_ms: u64,
}

/// This machine's host name (a container's is its own), `localhost` when it has none. Only
/// the characters a host name may hold are kept, so it can travel inside a key.
pub fn host_name() -> String {
    let mut buf = [0u8; 256];
    // SAFETY: the buffer is valid for its length, and gethostname writes at most that much.
    let ok = unsafe { libc::gethostname(buf.as_mut_ptr().cast(), buf.len()) } == 0;
    let raw = if ok { String::from_utf8_lossy(&buf[..buf.iter().position(|&b| b == 0).unwrap_or(buf.len())]).into_owned() } else { String::new() };
    let name: String = raw.chars().filter(|c| c.is_ascii_alphanumeric() || *c == '-' || *c == '.').collect();
    if name.is_empty() { "localhost".into() } else { name }
}

/// Milliseconds since the Unix epoch now.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// Sends messages on one topic.
pub trait Sender<H: WireHeader> {
    /// Sends `header` and a payload of `len` bytes that `fill` writes in place. Returns how many
    /// receivers got it: 0 when a receiver had no credit left (nothing was sent; try again).
    fn send(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError>;

    /// Sends a payload that is already in memory.
    fn send_bytes(&mut self, header: &H, bytes: &[u8]) -> Result<usize, WireError> {
        self.send(header, bytes.len(), |out| out.copy_from_slice(bytes))
    }

    /// Like [`Sender::send`], but a network backend may hold a small message back to travel
    /// with the next ones in one network send ([`crate::bundle`]), until [`Sender::flush`],
    /// the next `send`, or a full bundle. Credit is taken at once, and a sender out of credit
    /// sends what it holds before it reports 0, so what it holds never waits on credit it took
    /// itself. Order is kept. Shared memory sends at once.
    fn send_coalesced(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        self.send(header, len, fill)
    }

    /// Sends what [`Sender::send_coalesced`] holds back. Call it before waiting on anything
    /// the held messages' receivers would answer.
    fn flush(&mut self) -> Result<(), WireError> {
        Ok(())
    }

    /// Receivers connected now.
    fn receivers(&self) -> usize;
}

/// Receives messages of one topic, oldest first.
pub trait Receiver<H: WireHeader> {
    /// Hands the oldest waiting message to `f` (a view, valid only inside `f`) and returns what
    /// `f` returns; `None` when nothing waits. Malformed messages are dropped and counted.
    fn recv<R>(&mut self, f: impl FnOnce(&H, &[u8]) -> R) -> Result<Option<R>, WireError>;

    /// Messages dropped as malformed (too short, another layout version) so far.
    fn dropped(&self) -> u64;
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

    /// Sleeps for up to `d` (less when a message arrives, on backends that can tell) unless a
    /// termination signal arrived.
    fn wait(&self, d: Duration) -> Result<(), Stop>;

    /// Whether [`Transport::wait`] ends when a message (or a credit grant) arrives. Then a
    /// service waiting for messages need not poll in short sleeps to answer soon.
    fn wakes_on_arrival(&self) -> bool {
        false
    }
}

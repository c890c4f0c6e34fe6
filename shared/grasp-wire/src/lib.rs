//! The wire of the grasp pipeline: the messages the services exchange and the one
//! [`Transport`] trait they exchange them through.
//!
//! Every message is a `#[repr(C)]` header (fixed-size numbers) followed by a byte payload made of
//! sections whose lengths the header carries ([`sections`]). On every backend a message is one
//! byte buffer ([`envelope`]): over iceoryx2 the receiving process gets a view straight into
//! shared memory, over zenoh the same bytes cross the network. The backends live in their own
//! crates beside this one; services only see [`Transport`]. Its waits end with [`Stop`] once the
//! process is asked to stop ([`signals`]): that flag is part of the trait's contract, so it lives
//! here.

pub mod bundle;
pub mod codec;
pub mod envelope;
pub mod job;
pub mod memory;
pub mod messages;
pub mod sections;
pub mod signals;
pub mod status;
pub mod topics;
pub mod transport;

pub use transport::{Peer, Qos, Receiver, Sender, Stop, Transport, WireError, WireHeader, host_name, unix_ms};

//! The wire of the grasp pipeline: the messages the services exchange and the one
//! [`Transport`] trait they exchange them through.
//!
//! Every message is a `#[repr(C)]` header (fixed-size numbers) followed by a byte payload made of
//! sections whose lengths the header carries ([`sections`]). Headers are self-contained
//! zero-copy types, so the iceoryx2 backend hands the receiving process a view straight into
//! shared memory; a zenoh backend would send the same bytes. Services only see [`Transport`],
//! never the backend.

pub mod cell;
pub mod codec;
pub mod iceoryx;
pub mod job;
pub mod messages;
pub mod sections;
pub mod topics;
pub mod transport;

pub use iceoryx::Iceoryx;
pub use transport::{Peer, Qos, Receiver, Sender, Stop, Transport, WireError, WireHeader};

//! The zenoh backend of the grasp wire: a cell over TCP, on one host or across hosts.
//!
//! Every member of a cell is a zenoh client of the cell's [`Router`] (run by the head host's
//! launcher): one address to reach, one place for access control. On it:
//! - messages are zenoh puts of [`grasp_wire::envelope`] bytes on `grasp/<cell>/data/<topic>`;
//! - members hold a liveliness token `grasp/<cell>/peer/<incarnation>/<name>`, and receivers one
//!   per topic (`grasp/<cell>/rx/<topic>/<receiver>`), so senders know who listens;
//! - flow control is by credits the receiver grants each sender (`credit` module);
//! - `tls/` endpoints are encrypted by this crate (`tls` module), with zenoh on loopback TCP
//!   behind them: zenoh's own TLS link races on its stream under load;
//! - processes that share /dev/shm exchange large messages through zenoh's shared memory,
//!   and stop zenoh's runtime before they exit ([`stop_runtime`]).

mod credit;
mod keys;
mod router;
mod runtime;
mod session;
mod tls;

pub use router::Router;
pub use runtime::stop_runtime;
pub use session::{Zenoh, ZenohReceiver, ZenohSender};

//! zenoh's runtime threads, stopped before the process exits.
//!
//! zenoh runs its I/O on runtimes held in a static that Rust never drops, so their threads
//! keep running while `exit` runs the finalisers of zenoh's shared-memory statics. A receive
//! thread that touched one of those after its finaliser panicked inside a destructor, which
//! aborts the process (SIGABRT): 3 of 10 runs of the zenoh kill test beside two busy loops,
//! once shared memory was on. Stopping the runtimes first leaves nothing running when the
//! finalisers do (0 of 16 runs aborted), and the finalisers still remove this process's
//! shared-memory segments.

use std::sync::Once;

static STOPPED: Once = Once::new();

/// Stops zenoh's runtime threads (waiting up to a second for their tasks). Call it once every
/// zenoh session of the process is dropped, just before the process exits: zenoh cannot be
/// used after it. Calling it again does nothing.
pub fn stop_runtime() {
    // zenoh-runtime's own guard for this: dropping it shuts the runtime pool down.
    STOPPED.call_once(|| drop(zenoh_runtime::ZRuntimePoolGuard));
}

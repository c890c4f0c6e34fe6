//! SIGINT / SIGTERM for every process of a cell, whatever its backend: one handler that only
//! sets a flag (async-signal-safe), and waits that check the flag. A backend's own signal
//! handling stays off, so there is exactly one handler per process.

use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering::Relaxed};

static INTERRUPTED: AtomicBool = AtomicBool::new(false);
static INSTALL: Once = Once::new();

extern "C" fn on_signal(_: libc::c_int) {
    INTERRUPTED.store(true, Relaxed);
}

/// Installs the SIGINT/SIGTERM handler (once per process): a client that starts a cell
/// (which takes seconds) stops in order on Ctrl-C instead of dying with the cell half started.
pub fn handle_termination_signals() {
    INSTALL.call_once(|| {
        for sig in [libc::SIGINT, libc::SIGTERM] {
            // SAFETY: a zeroed sigaction with a handler that only stores to an atomic; SA_RESTART
            // keeps interrupted reads and writes going.
            unsafe {
                let mut action: libc::sigaction = std::mem::zeroed();
                action.sa_sigaction = on_signal as *const () as libc::sighandler_t;
                action.sa_flags = libc::SA_RESTART;
                libc::sigemptyset(&mut action.sa_mask);
                libc::sigaction(sig, &action, std::ptr::null_mut());
            }
        }
    });
}

/// Whether SIGINT or SIGTERM arrived since [`handle_termination_signals`].
pub fn interrupted() -> bool {
    INTERRUPTED.load(Relaxed)
}

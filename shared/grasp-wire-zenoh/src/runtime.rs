//! zenoh's runtime threads, stopped before the process exits.
//!
//! zenoh runs its I/O on runtimes held in a static that Rust never drops, so their threads
//! keep running while `exit` runs the finalisers of zenoh's shared-memory statics. A receive
//! thread that touched one of those after its finaliser panicked inside a destructor, which
//! aborts the process (SIGABRT): 3 of 10 runs of the zenoh kill test beside two busy loops,
//! once shared memory was on. Stopping the runtimes first leaves nothing running when the
//! finalisers do (0 of 16 runs aborted), and the finalisers still remove this process's
//! shared-memory segments.
//!
//! Stopping them is itself a race when a task is still running: a peer that exited just
//! before us leaves a receive task closing its link, and that task asks zenoh's runtime pool
//! for a runtime. Once the pool is stopped the pool panics, inside a destructor again (2 of 3
//! runs of tests/zenoh_cell.rs beside a training job, where the launcher's router saw its
//! members exit). So the pool is stopped only once its runtimes have no task left, or after
//! [`QUIET_WAIT`] if one never ends.

use std::sync::Once;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};
use zenoh_runtime::ZRuntime;

static STOPPED: Once = Once::new();
static USED: AtomicBool = AtomicBool::new(false);

/// How long [`stop_runtime`] waits for zenoh's last tasks (closing the links of a session
/// takes milliseconds; a task that outlives this is stopped with the runtime).
const QUIET_WAIT: Duration = Duration::from_secs(2);

/// The runtimes whose tasks end with the sessions: the links' receive and transmit tasks,
/// accepting, and the application's. Not `Net`: with shared memory on, zenoh keeps one task
/// there for the life of the process, sessions or not.
const RUNTIMES: [ZRuntime; 4] = [ZRuntime::Application, ZRuntime::Acceptor, ZRuntime::TX, ZRuntime::RX];

/// `zenoh::open`, recording that this process started zenoh's runtimes, so that
/// [`stop_runtime`] waits for their tasks (a process of an iceoryx2 cell never starts them,
/// and the wait must not either).
pub(crate) fn open(config: zenoh::Config) -> zenoh::Result<zenoh::Session> {
    use zenoh::Wait;
    USED.store(true, Ordering::Release);
    zenoh::open(config).wait()
}

/// Stops zenoh's runtime threads once their tasks have ended (waiting up to [`QUIET_WAIT`]
/// for that, then up to a second more while the pool stops them). Call it once every zenoh
/// session of the process is dropped, just before the process exits: zenoh cannot be used
/// after it. Calling it again does nothing.
pub fn stop_runtime() {
    STOPPED.call_once(|| {
        if USED.load(Ordering::Acquire) {
            wait_for_quiet(QUIET_WAIT);
        }
        // zenoh-runtime's own guard for this: dropping it shuts the runtime pool down.
        drop(zenoh_runtime::ZRuntimePoolGuard)
    });
}

/// Tasks alive on the runtimes of [`RUNTIMES`].
fn alive_tasks() -> usize {
    RUNTIMES.iter().map(|rt| rt.metrics().num_alive_tasks()).sum()
}

/// Waits until no runtime of [`RUNTIMES`] has a task alive, or `limit` has passed. Returns
/// whether they went quiet.
fn wait_for_quiet(limit: Duration) -> bool {
    let deadline = Instant::now() + limit;
    loop {
        let alive = alive_tasks();
        if alive == 0 {
            return true;
        }
        if Instant::now() >= deadline {
            tracing::debug!(alive, "zenoh tasks still alive at exit; stopping the runtime anyway");
            return false;
        }
        // The tasks end on zenoh's threads, which offer nothing to wait on: look again soon.
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn closed_sessions_with_shared_memory_leave_no_task_behind() {
        use zenoh::Wait;
        let port = grasp_test_ports::listen_port();
        let config = |mode: &str, endpoints: &str| {
            let mut c = zenoh::Config::default();
            c.insert_json5("mode", &format!("{mode:?}")).unwrap();
            c.insert_json5(endpoints, &format!("[\"tcp/127.0.0.1:{port}\"]")).unwrap();
            c.insert_json5("scouting/multicast/enabled", "false").unwrap();
            c.insert_json5("transport/shared_memory/enabled", "true").unwrap();
            c
        };
        let router = zenoh::open(config("router", "listen/endpoints")).wait().unwrap();
        let client = zenoh::open(config("client", "connect/endpoints")).wait().unwrap();
        let _token = client.liveliness().declare_token("grasp/quiet/peer").wait().unwrap();
        assert!(alive_tasks() > 0, "a router and its client run tasks on zenoh's runtimes");
        drop(client);
        drop(router);
        assert!(wait_for_quiet(Duration::from_secs(10)), "{} zenoh tasks outlived their sessions", alive_tasks());
    }
}

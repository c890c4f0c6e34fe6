//! What both backend test files need: waiting on a condition, a plain zenoh client of a
//! cell's router (no part of ours in its way) to watch or forge raw puts, and a port to listen on.

use grasp_cell_config::CellConfig;
use grasp_wire::Transport;
use grasp_wire_zenoh::Zenoh;
use std::sync::atomic::{AtomicU32, Ordering};
use std::time::{Duration, Instant};
use zenoh::Wait;

/// Polls `f` until it holds; what the test waits for is named in the panic.
pub fn until(what: &str, t: &Zenoh, mut f: impl FnMut() -> bool) {
    let start = Instant::now();
    while !f() {
        assert!(start.elapsed() < Duration::from_secs(10), "timed out waiting for {what}");
        t.wait(Duration::from_millis(5)).unwrap();
    }
}

/// A raw zenoh client of `cfg`'s router, as `(user, password)` when given. Shared memory off,
/// as for every session in a test process.
pub fn raw_client(cfg: &CellConfig, credentials: Option<(&str, &str)>) -> zenoh::Session {
    let mut zc = zenoh::Config::default();
    zc.insert_json5("mode", "\"client\"").unwrap();
    zc.insert_json5("connect/endpoints", &format!("{:?}", cfg.zenoh.connect)).unwrap();
    zc.insert_json5("scouting/multicast/enabled", "false").unwrap();
    zc.insert_json5("transport/shared_memory/enabled", "false").unwrap();
    if let Some((user, password)) = credentials {
        zc.insert_json5("transport/auth/usrpwd/user", &format!("{user:?}")).unwrap();
        zc.insert_json5("transport/auth/usrpwd/password", &format!("{password:?}")).unwrap();
    }
    zenoh::open(zc).wait().expect("the router admits this client")
}

/// The next port [`listen_port`] tries, past its process's start.
static NEXT: AtomicU32 = AtomicU32::new(0);

/// The lowest ephemeral port (Linux's setting, 32768 where it cannot be read).
fn ephemeral_low() -> u32 {
    std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|p| p.parse().ok()))
        .unwrap_or(32768)
}

/// A TCP port for a test's listener. `bind("127.0.0.1:0")` hands out a port from the kernel's
/// ephemeral range, the range outgoing connections take their source ports from: between that
/// probe and the router's own bind, a connection of a test running beside it can take the port,
/// and the router fails with "Address already in use". So these ports come from just below the
/// ephemeral range, where only explicit binds land, spread by process and by a counter so that
/// tests running in parallel do not pick the same one.
pub fn listen_port() -> u16 {
    let top = ephemeral_low().clamp(12_000, 65_535);
    let span = 10_000;
    let start = std::process::id().wrapping_mul(7919) % span;
    for _ in 0..span {
        let k = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = (top - span + (start + k) % span) as u16;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free port in {}..{top}", top - span);
}

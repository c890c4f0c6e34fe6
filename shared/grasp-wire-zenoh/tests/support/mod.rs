//! What both backend test files need: waiting on a condition, a plain zenoh client of a
//! cell's router (no part of ours in its way) to watch or forge raw puts, and a port to listen on
//! (`grasp_test_ports`).

use grasp_cell_config::CellConfig;
use grasp_wire::Transport;
use grasp_wire_zenoh::Zenoh;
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

pub use grasp_test_ports::listen_port;

//! The router of a zenoh cell: the one process every member connects to (the head host's
//! launcher runs it). Scouting is off everywhere: members reach the cell only through the
//! configured endpoints, never by multicast, so parallel cells and tests stay apart.

use grasp_wire::WireError;
use grasp_wire::cell::ZenohConfig;
use zenoh::Wait;

pub struct Router {
    _session: zenoh::Session,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(", "))
}

/// Settings every session of a cell shares.
fn base(mode: &str, z: &ZenohConfig) -> Result<zenoh::Config, WireError> {
    let mut c = zenoh::Config::default();
    let set =
        |c: &mut zenoh::Config, k: &str, v: &str| c.insert_json5(k, v).map_err(|e| WireError::Transport(format!("zenoh config {k} = {v}: {e}")));
    set(&mut c, "mode", &format!("{mode:?}"))?;
    set(&mut c, "transport/link/tx/lease", &z.lease_ms.to_string())?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "scouting/gossip/enabled", "false")?;
    Ok(c)
}

/// A member's session settings: a client of the router, trying for `connect_timeout_ms`.
pub(crate) fn client_config(z: &ZenohConfig, timeout_ms: u64) -> Result<zenoh::Config, WireError> {
    let mut c = base("client", z)?;
    let set =
        |c: &mut zenoh::Config, k: &str, v: String| c.insert_json5(k, &v).map_err(|e| WireError::Transport(format!("zenoh config {k} = {v}: {e}")));
    set(&mut c, "connect/endpoints", json_list(&z.connect))?;
    set(&mut c, "connect/timeout_ms", timeout_ms.to_string())?;
    set(&mut c, "listen/endpoints", "[]".into())?;
    Ok(c)
}

impl Router {
    /// Starts the cell's router on `[zenoh] listen`.
    pub fn start(z: &ZenohConfig) -> Result<Router, WireError> {
        let mut c = base("router", z)?;
        let list = json_list(&z.listen);
        c.insert_json5("listen/endpoints", &list).map_err(|e| WireError::Transport(format!("zenoh config listen/endpoints = {list}: {e}")))?;
        c.insert_json5("connect/endpoints", "[]").map_err(|e| WireError::Transport(e.to_string()))?;
        let session = zenoh::open(c).wait().map_err(|e| WireError::Transport(format!("cannot start the cell's zenoh router on {list}: {e}")))?;
        Ok(Router { _session: session })
    }
}

//! The router of a zenoh cell: the one process every member connects to (the head host's
//! launcher runs it), and the one place that checks who may connect and what they may touch.
//! Scouting is off everywhere: members reach the cell only through the configured endpoints,
//! never by multicast, so parallel cells and tests stay apart.

use crate::tls::{Forwarder, Terminator, tls_address};
use grasp_cell_config::{CellConfig, ZenohConfig};
use grasp_wire::WireError;

pub struct Router {
    /// Where members on the router's own host reach it (see [`Router::local_endpoint`]).
    local: Option<String>,
    _session: zenoh::Session,
    /// TLS for the `tls/` endpoints (dropped after the session).
    _tls: Vec<Terminator>,
}

fn json_list(items: &[String]) -> String {
    let quoted: Vec<String> = items.iter().map(|s| format!("{s:?}")).collect();
    format!("[{}]", quoted.join(", "))
}

fn set(c: &mut zenoh::Config, key: &str, value: &str) -> Result<(), WireError> {
    c.insert_json5(key, value).map_err(|e| WireError::Transport(format!("zenoh config {key}: {e}")))
}

fn path(p: &std::path::Path, key: &str) -> Result<String, WireError> {
    if !p.is_file() {
        return Err(WireError::Transport(format!("[zenoh] {key} {} is not a file", p.display())));
    }
    Ok(format!("{:?}", p.display().to_string()))
}

const BLOCK_WAIT_KEY: &str = "transport/link/tx/queue/congestion_control/block/wait_before_close";

/// How long (microseconds) a blocking put may wait for room in a link's queue before zenoh
/// closes that link: a quarter of the lease, not zenoh's 5 s. While a put waits on a dead
/// link (a scorer host's cable pulled), zenoh 1.10 holds that link's queue lock, and tearing
/// the link down when its lease expires takes the same lock on the process's only TX thread.
/// With the 5 s wait, a router stopped sending keep-alives on every link for about 3 s, more
/// than a lease: every member dropped out, and the orchestrator lost the healthy scorer host
/// too (`RX task failed ... expired` at once in every member's log; hosts test `cut_off`
/// failed 2 of 7 runs with bundles on). A quarter lease keeps any such stall well inside the
/// lease of the healthy links (keep-alives go every quarter lease).
fn block_wait_us(lease_ms: u64) -> u64 {
    lease_ms.saturating_mul(1000) / 4
}

/// Settings every session of a cell shares.
fn base(mode: &str, z: &ZenohConfig) -> Result<zenoh::Config, WireError> {
    let mut c = zenoh::Config::default();
    set(&mut c, "mode", &format!("{mode:?}"))?;
    set(&mut c, "transport/link/tx/lease", &z.lease_ms.to_string())?;
    set(&mut c, BLOCK_WAIT_KEY, &block_wait_us(z.lease_ms).to_string())?;
    set(&mut c, "scouting/multicast/enabled", "false")?;
    set(&mut c, "transport/shared_memory/enabled", &z.shared_memory.to_string())?;
    // With direct links the router tells each peer where the others listen (gossip, one hop).
    let direct = !z.peer_listen.is_empty();
    set(&mut c, "scouting/gossip/enabled", &direct.to_string())?;
    if direct {
        set(&mut c, "scouting/gossip/multihop", "false")?;
        set(&mut c, "scouting/gossip/autoconnect", r#"{ router: [], peer: ["router", "peer"] }"#)?;
    }
    Ok(c)
}

/// `endpoints` as zenoh sees them: each `tls/` one replaced by the loopback TCP address of the
/// TLS end `start` made for it (returned too: it must live as long as the session).
fn through_tls<T>(
    endpoints: &[String],
    start: impl Fn(&str) -> Result<(std::net::SocketAddr, T), WireError>,
) -> Result<(Vec<String>, Vec<T>), WireError> {
    let (mut zenoh, mut ends) = (Vec::new(), Vec::new());
    for ep in endpoints {
        match tls_address(ep) {
            Some(address) => {
                let (local, end) = start(address)?;
                zenoh.push(format!("tcp/{local}"));
                ends.push(end);
            }
            None => zenoh.push(ep.clone()),
        }
    }
    Ok((zenoh, ends))
}

/// A member's session settings: a client of the router (or, with `peer_listen`, a peer that
/// also links to the other members), trying for `timeout_ms`, with the member's credentials
/// when it has some.
/// A `tls/` endpoint goes through a [`Forwarder`] of ours (returned: it lives as long as the
/// session), which zenoh reaches over loopback TCP.
pub(crate) fn client_config(z: &ZenohConfig, timeout_ms: u64) -> Result<(zenoh::Config, Vec<Forwarder>), WireError> {
    let mode = if z.peer_listen.is_empty() { "client" } else { "peer" };
    let mut c = base(mode, z)?;
    let (connect, tls) = through_tls(&z.connect, |address| Forwarder::start(z, address).map(|f| (f.local, f)))?;
    set(&mut c, "connect/endpoints", &json_list(&connect))?;
    set(&mut c, "connect/timeout_ms", &timeout_ms.to_string())?;
    // A peer would otherwise start without the router and retry in the background: a cell
    // that is down must fail the join (and read as down to an observer), as for a client.
    set(&mut c, "connect/exit_on_failure", "true")?;
    set(&mut c, "listen/endpoints", &json_list(&z.peer_listen))?;
    if !z.user.is_empty() {
        let password = std::fs::read_to_string(&z.password_file)
            .map_err(|e| WireError::Transport(format!("[zenoh] password_file {}: {e}", z.password_file.display())))?;
        set(&mut c, "transport/auth/usrpwd/user", &format!("{:?}", z.user))?;
        set(&mut c, "transport/auth/usrpwd/password", &format!("{:?}", password.trim()))?;
    }
    Ok((c, tls))
}

/// Access control: members may do anything under `grasp/<cell>/`, nobody anything else.
fn access_control(cell: &str, members: &[String]) -> String {
    format!(
        r#"{{
  enabled: true,
  default_permission: "deny",
  rules: [{{
    id: "cell-members",
    messages: ["put", "delete", "declare_subscriber", "query", "reply", "declare_queryable",
               "liveliness_token", "liveliness_query", "declare_liveliness_subscriber"],
    flows: ["ingress", "egress"],
    permission: "allow",
    key_exprs: ["grasp/{cell}/**"],
  }}],
  subjects: [{{ id: "members", usernames: {} }}],
  policies: [{{ rules: ["cell-members"], subjects: ["members"] }}],
}}"#,
        json_list(members)
    )
}

impl Router {
    /// Starts the cell's router on `[zenoh] listen`; with `[zenoh] users_file`, it admits only
    /// peers with valid credentials and lets only the cell's members touch its keys.
    ///
    /// Keep members that move data out of the router's process (the launcher holds only a
    /// watcher): zenoh forwards on the process's two receive threads and blocks there while a
    /// link's queue is full, so with large messages queued both ways the router's forwards can
    /// hold both threads while the in-process members' receive tasks, which would empty those
    /// queues, wait for one; zenoh then drops the link with messages in it.
    pub fn start(cfg: &CellConfig) -> Result<Router, WireError> {
        let z = &cfg.zenoh;
        let mut c = base("router", z)?;
        let list = json_list(&z.listen);
        // A `tls/` endpoint is ours to terminate; the router behind it listens on loopback.
        let (listen, tls) = through_tls(&z.listen, |address| Terminator::start(z, address).map(|t| (t.inner, t)))?;
        set(&mut c, "listen/endpoints", &json_list(&listen))?;
        set(&mut c, "connect/endpoints", "[]")?;
        if !z.users_file.as_os_str().is_empty() {
            set(&mut c, "transport/auth/usrpwd/dictionary_file", &path(&z.users_file, "users_file")?)?;
            let members = if z.members.is_empty() { vec![z.user.clone()] } else { z.members.clone() };
            set(&mut c, "access_control", &access_control(&cfg.cell, &members))?;
        }
        let session = crate::runtime::open(c).map_err(|e| WireError::Transport(format!("cannot start the cell's zenoh router on {list}: {e}")))?;
        Ok(Router { local: local_endpoint(&z.listen), _session: session, _tls: tls })
    }

    /// The endpoint members on this host connect to instead of `[zenoh] connect`: the first
    /// plain TCP listen endpoint, on loopback when it listens on every address. The head's own
    /// members then never depend on the name other hosts use for it, which an engine may
    /// publish only once the head is healthy (Docker Swarm's DNS does). `None` for TLS
    /// endpoints, which the head's members keep going through, and for port 0.
    pub fn local_endpoint(&self) -> Option<String> {
        self.local.clone()
    }
}

fn local_endpoint(listen: &[String]) -> Option<String> {
    let first = listen.first()?.strip_prefix("tcp/")?;
    let (host, port) = first.rsplit_once(':')?;
    if port == "0" {
        return None;
    }
    let host = match host {
        "0.0.0.0" => "127.0.0.1",
        "[::]" => "[::1]",
        h => h,
    };
    Some(format!("tcp/{host}:{port}"))
}

#[cfg(test)]
mod tests {
    use super::local_endpoint;

    #[test]
    fn the_heads_members_reach_the_router_on_loopback() {
        let l = |e: &[&str]| local_endpoint(&e.iter().map(|s| s.to_string()).collect::<Vec<_>>());
        assert_eq!(l(&["tcp/0.0.0.0:7447"]), Some("tcp/127.0.0.1:7447".into()));
        assert_eq!(l(&["tcp/[::]:7447"]), Some("tcp/[::1]:7447".into()));
        assert_eq!(l(&["tcp/10.0.0.1:7447", "tcp/0.0.0.0:7448"]), Some("tcp/10.0.0.1:7447".into()));
        assert_eq!(l(&["tls/0.0.0.0:7447"]), None);
        assert_eq!(l(&["tcp/0.0.0.0:0"]), None);
        assert_eq!(l(&[]), None);
    }
}

//! `grasp status`: a running cell's members and work, read over its transport, so it works
//! from any host that can reach the cell. The members (host, pid, incarnation, when each
//! joined) come from the transport's peer list; the work comes from the orchestrator's status
//! message, published once a second ([`grasp_wire::status`]).

use anyhow::{Context, Result, bail};
use grasp_cell_config::CellConfig;
use grasp_transport::CellView;
use grasp_wire::messages::StatusHeader;
use grasp_wire::status::CellStatus;
use grasp_wire::{Receiver, Transport, topics, unix_ms};
use serde::Serialize;
use std::time::{Duration, Instant};

/// One member of the cell.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Member {
    /// `cnn-scorer`, `swarm-orchestrator`, `grasp-run` (a client following a job), ...
    pub role: String,
    /// The member's id within its role (a scorer's id; empty for one-per-cell roles).
    pub id: String,
    pub host: String,
    pub pid: u32,
    /// Unique per process start, as 16 hex digits.
    pub incarnation: String,
    pub up_since_ms: u64,
    pub up_s: f64,
}

/// What `grasp status` prints.
#[derive(Debug, Clone, Serialize)]
pub struct CellReport {
    pub cell: String,
    pub transport: String,
    pub at_ms: u64,
    pub members: Vec<Member>,
    /// The orchestrator's view of the work; `None` when no orchestrator answered in time.
    pub work: Option<CellStatus>,
}

impl CellReport {
    /// The roles of `expect` that no member has (only members on this host with `here`).
    pub fn missing(&self, expect: &[String], here: bool) -> Vec<String> {
        let host = grasp_wire::host_name();
        expect.iter().filter(|role| !self.members.iter().any(|m| &m.role == *role && (!here || m.host == host))).cloned().collect()
    }
}

/// A member's role and id from its node name (`cnn-scorer/h1-s0` -> `cnn-scorer`, `h1-s0`).
pub fn role_and_id(name: &str) -> (String, String) {
    match name.split_once('/') {
        Some((role, id)) => (role.to_string(), id.to_string()),
        None => (name.to_string(), String::new()),
    }
}

/// Reads the cell of `cfg`: its members, and the orchestrator's next status message when
/// `work` is set (waiting up to `wait`; the orchestrator publishes once a second). The members
/// are watched from outside the cell, so a health check joins nothing. A zenoh cell whose
/// router does not answer is an error naming the router.
pub fn read(cfg: &CellConfig, work: bool, wait: Duration) -> Result<CellReport> {
    let view = CellView::open(cfg).with_context(|| format!("cannot look at cell {:?}", cfg.cell))?;
    if matches!(view, CellView::Down) {
        bail!("cell {:?} is down: no zenoh router answers at {}", cfg.cell, cfg.zenoh.connect.join(", "));
    }
    let orchestrator_up = view.live()?.iter().any(|p| p.name == topics::ORCHESTRATOR_NODE);
    let latest = if work && orchestrator_up { read_work(cfg, wait)? } else { None };
    let now = unix_ms();
    // Listed again after the wait, so the members are never older than the work they did (a
    // job's client that joined during the wait is in both).
    let mut members: Vec<Member> = view
        .live()?
        .into_iter()
        .filter(|p| !p.name.starts_with(topics::STATUS_CLIENT_PREFIX))
        .map(|p| {
            let (role, id) = role_and_id(&p.name);
            Member {
                role,
                id,
                host: p.host,
                pid: p.pid,
                incarnation: format!("{:016x}", p.incarnation),
                up_since_ms: p.joined_ms,
                up_s: now.saturating_sub(p.joined_ms) as f64 / 1e3,
            }
        })
        .collect();
    members.sort_by(|a, b| (role_rank(&a.role), &a.role, &a.id).cmp(&(role_rank(&b.role), &b.role, &b.id)));
    let transport = format!("{:?}", cfg.transport).to_lowercase();
    Ok(CellReport { cell: cfg.cell.clone(), transport, at_ms: now, members, work: latest })
}

/// The orchestrator's next status message, joining the cell for as long as it takes (a
/// receiver needs a member); `None` when none came within `wait`.
fn read_work(cfg: &CellConfig, wait: Duration) -> Result<Option<CellStatus>> {
    let me = format!("{}{}", topics::STATUS_CLIENT_PREFIX, std::process::id());
    let t = grasp_transport::join(cfg, &me).with_context(|| format!("cannot join cell {:?}", cfg.cell))?;
    let mut rx = t.receiver::<StatusHeader>(topics::STATUS, topics::STATUS_QOS)?;
    let deadline = Instant::now() + wait;
    while Instant::now() < deadline {
        match rx.recv(|_, p| serde_json::from_slice::<CellStatus>(p))? {
            Some(Ok(s)) => return Ok(Some(s)),
            Some(Err(e)) => eprintln!("grasp status: ignoring a malformed status message: {e}"),
            None => {
                if t.wait(deadline.saturating_duration_since(Instant::now()).min(Duration::from_millis(20))).is_err() {
                    break;
                }
            }
        }
    }
    Ok(None)
}

/// The pipeline's order: sources first, clients last.
fn role_rank(role: &str) -> usize {
    ["camera-ingest", "preprocess", "swarm-orchestrator", "cnn-scorer"].iter().position(|r| *r == role).unwrap_or(4)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_split_into_role_and_id() {
        assert_eq!(role_and_id("cnn-scorer/h1-7-s0"), ("cnn-scorer".into(), "h1-7-s0".into()));
        assert_eq!(role_and_id("swarm-orchestrator"), ("swarm-orchestrator".into(), String::new()));
    }

    #[test]
    fn missing_roles_are_named_and_here_means_this_host() {
        let m = |role: &str, host: &str| Member {
            role: role.into(),
            id: String::new(),
            host: host.into(),
            pid: 1,
            incarnation: "0".into(),
            up_since_ms: 0,
            up_s: 0.0,
        };
        let report = CellReport {
            cell: "c".into(),
            transport: "zenoh".into(),
            at_ms: 0,
            members: vec![m("cnn-scorer", "elsewhere"), m("preprocess", &grasp_wire::host_name())],
            work: None,
        };
        let expect = ["cnn-scorer".to_string(), "preprocess".to_string(), "camera-ingest".to_string()];
        assert_eq!(report.missing(&expect, false), vec!["camera-ingest".to_string()]);
        assert_eq!(report.missing(&expect, true), vec!["cnn-scorer".to_string(), "camera-ingest".to_string()]);
    }
}

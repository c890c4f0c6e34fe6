//! The status message `grasp status` reads ([`grasp_wire::status`]): once a second the
//! orchestrator samples its counts and, while anyone listens, publishes its view of the cell's
//! work. It also follows who joins and leaves, from the peer list the scorer pool refreshes
//! from, so an operator sees restarts without reading logs.

use crate::metrics::Metrics;
use grasp_wire::messages::StatusHeader;
use grasp_wire::status::{CameraStatus, CellStatus, MemberChange, Membership, ScorerStatus};
use grasp_wire::{Peer, Sender, Transport, WireError, topics, unix_ms};
use std::collections::{BTreeMap, HashSet, VecDeque};
use std::time::{Duration, Instant};

/// How often the status is sampled (and published while someone listens).
const EVERY: Duration = Duration::from_secs(1);
/// The rate per camera is taken over about this long.
const RATE_WINDOW: Duration = Duration::from_secs(5);
/// Membership changes the message lists.
const RECENT_CHANGES: usize = 32;

pub(crate) struct StatusBoard<T: Transport> {
    sender: T::Sender<StatusHeader>,
    seq: u64,
    since_ms: u64,
    last: Option<Instant>,
    /// Busy seconds per scorer at the last sample (busy cores are the difference over time).
    busy_before: BTreeMap<String, f64>,
    /// Frames in per camera, sampled once a second over the rate window.
    frames_in: VecDeque<(Instant, BTreeMap<u32, u64>)>,
    /// Members by incarnation, from the last peer list; `None` before the first.
    members: Option<BTreeMap<u64, String>>,
    names_left: HashSet<String>,
    membership: Membership,
}

impl<T: Transport> StatusBoard<T> {
    pub fn new(t: &T) -> Result<Self, WireError> {
        Ok(StatusBoard {
            sender: t.sender(topics::STATUS, topics::STATUS_QOS)?,
            seq: 0,
            since_ms: unix_ms(),
            last: None,
            busy_before: BTreeMap::new(),
            frames_in: VecDeque::new(),
            members: None,
            names_left: HashSet::new(),
            membership: Membership::default(),
        })
    }

    /// Notes who joined and left since the last peer list. The first list is the cell as the
    /// orchestrator found it, not a change.
    pub fn members(&mut self, peers: &[Peer]) {
        let now: BTreeMap<u64, String> =
            peers.iter().filter(|p| !p.name.starts_with(topics::STATUS_CLIENT_PREFIX)).map(|p| (p.incarnation, p.name.clone())).collect();
        let Some(before) = self.members.replace(now) else { return };
        let now = self.members.as_ref().expect("just set");
        let at_ms = unix_ms();
        let m = &mut self.membership;
        for (&incarnation, name) in before.iter().filter(|(i, _)| !now.contains_key(i)) {
            m.left += 1;
            self.names_left.insert(name.clone());
            m.recent.push(MemberChange { at_ms, name: name.clone(), incarnation, joined: false });
        }
        for (&incarnation, name) in now.iter().filter(|(i, _)| !before.contains_key(i)) {
            m.joined += 1;
            m.restarts += u64::from(self.names_left.contains(name));
            m.recent.push(MemberChange { at_ms, name: name.clone(), incarnation, joined: true });
        }
        let extra = m.recent.len().saturating_sub(RECENT_CHANGES);
        m.recent.drain(..extra);
    }

    pub fn due(&self) -> bool {
        self.last.is_none_or(|l| l.elapsed() >= EVERY)
    }

    /// Samples the counters into `status` (scorers, cameras, membership) and sends it when
    /// anyone listens. `present`: whether a scorer is a member now.
    pub fn publish(&mut self, mut status: CellStatus, metrics: &Metrics, present: impl Fn(&str) -> bool) -> Result<(), WireError> {
        let now = Instant::now();
        let interval = self.last.map_or(0.0, |l| now.duration_since(l).as_secs_f64());
        self.last = Some(now);
        let members = metrics.members();
        let total: u64 = members.scorers.values().map(|s| s.batches.get()).sum();
        for (id, s) in &members.scorers {
            let (batches, busy_s) = (s.batches.get(), s.busy_s.get());
            let before = self.busy_before.insert(id.clone(), busy_s).unwrap_or(busy_s);
            let busy_cores = if interval > 0.0 { (busy_s - before) / interval } else { 0.0 };
            s.busy_cores.set(busy_cores);
            status.scorers.push(ScorerStatus {
                id: id.clone(),
                present: present(id),
                batches,
                share: if total > 0 { batches as f64 / total as f64 } else { 0.0 },
                busy_s,
                busy_cores,
            });
        }
        let counts: BTreeMap<u32, u64> = members.cameras.iter().map(|(&c, t)| (c, t.frames_in.get())).collect();
        while self.frames_in.front().is_some_and(|(t, _)| now.duration_since(*t) > RATE_WINDOW) {
            self.frames_in.pop_front();
        }
        let oldest = self.frames_in.front().cloned();
        for (&camera, t) in &members.cameras {
            let frames_in = counts[&camera];
            let rate_hz = match &oldest {
                Some((at, then)) if now > *at => (frames_in - then.get(&camera).copied().unwrap_or(0)) as f64 / now.duration_since(*at).as_secs_f64(),
                _ => 0.0,
            };
            status.cameras.push(CameraStatus {
                camera,
                frames_in,
                rate_hz,
                frames_done: t.frames_done.get(),
                frames_failed: t.frames_failed.get(),
                frames_dropped: t.frames_dropped.get(),
            });
        }
        drop(members);
        self.frames_in.push_back((now, counts));
        if self.sender.receivers() == 0 {
            return Ok(());
        }
        self.seq += 1;
        status.at_ms = unix_ms();
        status.orchestrator_since_ms = self.since_ms;
        status.membership = self.membership.clone();
        let json = serde_json::to_vec(&status).unwrap_or_default();
        // Best effort: a reader with no room left misses this one and reads the next.
        self.sender.send_bytes(&StatusHeader { seq: self.seq }, &json).map(|_| ())
    }
}

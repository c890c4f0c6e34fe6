//! The cell's scorers as the orchestrator sees them: found through the transport's peer list,
//! one work and one scores topic each, what each has cached and what it owes.

use grasp_wire::messages::{ScoresHeader, WorkHeader, work_kind};
use grasp_wire::{Peer, Sender, Transport, WireError, topics};
use std::collections::{BTreeMap, HashSet};

pub struct ScorerLink<T: Transport> {
    /// The scorer process's incarnation: a restart under the same id is a new scorer.
    pub incarnation: u64,
    pub work: T::Sender<WorkHeader>,
    pub scores: T::Receiver<ScoresHeader>,
    /// (run, frame) keys this scorer was sent.
    pub cached: HashSet<(u64, u64)>,
    /// Batch ids sent and not yet answered.
    pub owed: HashSet<u64>,
    /// Batches that went unanswered past the batch time-out and were sent elsewhere: a scorer
    /// with any is taken to be hung and gets work only when no other scorer can take it, until
    /// it answers one of them.
    pub late: HashSet<u64>,
    /// Answered with another model than the job's: never used again.
    pub excluded: bool,
}

impl<T: Transport> ScorerLink<T> {
    /// Connected and allowed to take work.
    pub fn usable(&self) -> bool {
        !self.excluded && self.work.receivers() > 0
    }

    /// Sends one work message; `false` when the scorer's buffer is full (try again later).
    pub fn send(&mut self, h: &WorkHeader, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<bool, WireError> {
        Ok(self.work.send(h, len, fill)? > 0)
    }

    /// Sends a batch, possibly bundled with the next ones until [`ScorerPool::flush`].
    pub fn send_batch(&mut self, h: &WorkHeader, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<bool, WireError> {
        Ok(self.work.send_coalesced(h, len, fill)? > 0)
    }

    pub fn forget(&mut self, run: u64, frame: u64) {
        if self.cached.remove(&(run, frame)) {
            let h = WorkHeader { kind: work_kind::FORGET, run, frame, ..Default::default() };
            // Best effort: a scorer that misses it drops the frame from its LRU cache anyway.
            let _ = self.work.send(&h, 0, |_| {});
        }
    }
}

/// What changed in the scorer set since the last refresh.
pub struct Change {
    pub joined: Vec<String>,
    /// Scorers gone (dead, or replaced by a new process under the same id), with the batches
    /// they owed.
    pub lost: Vec<(String, Vec<u64>)>,
}

pub struct ScorerPool<T: Transport> {
    pub links: BTreeMap<String, ScorerLink<T>>,
}

impl<T: Transport> ScorerPool<T> {
    pub fn new() -> Self {
        ScorerPool { links: BTreeMap::new() }
    }

    /// Matches the links to the live peers named `cnn-scorer/<id>`.
    pub fn refresh(&mut self, t: &T, peers: &[Peer]) -> Result<Change, WireError> {
        let live: BTreeMap<&str, u64> =
            peers.iter().filter_map(|p| p.name.strip_prefix(topics::SCORER_NODE_PREFIX).map(|id| (id, p.incarnation))).collect();
        let mut change = Change { joined: Vec::new(), lost: Vec::new() };
        let gone: Vec<String> = self.links.iter().filter(|(id, l)| live.get(id.as_str()) != Some(&l.incarnation)).map(|(id, _)| id.clone()).collect();
        for id in gone {
            let link = self.links.remove(&id).expect("listed above");
            change.lost.push((id, link.owed.into_iter().collect()));
        }
        for (id, incarnation) in live {
            if !self.links.contains_key(id) {
                let work = t.sender::<WorkHeader>(&topics::work(id), topics::WORK_QOS)?;
                let scores = t.receiver::<ScoresHeader>(&topics::scores(id), topics::SCORES_QOS)?;
                self.links.insert(
                    id.to_string(),
                    ScorerLink { incarnation, work, scores, cached: HashSet::new(), owed: HashSet::new(), late: HashSet::new(), excluded: false },
                );
                change.joined.push(id.to_string());
            }
        }
        Ok(change)
    }

    /// Sends the batches every link holds back.
    pub fn flush(&mut self) -> Result<(), WireError> {
        self.links.values_mut().try_for_each(|l| l.work.flush())
    }

    pub fn usable(&self) -> usize {
        self.links.values().filter(|l| l.usable()).count()
    }

    /// The usable scorer owing the fewest batches, preferring one that has the frame cached;
    /// a scorer that seems hung (see [`ScorerLink::late`]) only when no other can take it.
    /// Without that, a hung scorer owed nothing once its batches timed out, so it was picked
    /// again for the very batches it had not answered, and a run never ended.
    pub fn pick(&self, key: (u64, u64)) -> Option<String> {
        self.links
            .iter()
            .filter(|(_, l)| l.usable() && l.owed.len() < topics::WORK_QOS.buffer / 2)
            .min_by_key(|(_, l)| (!l.late.is_empty(), l.owed.len(), !l.cached.contains(&key)))
            .map(|(id, _)| id.clone())
    }
}

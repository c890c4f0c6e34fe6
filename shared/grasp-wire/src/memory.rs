//! An in-process backend of [`Transport`]: every topic is a set of queues in one shared hub, and
//! the peer list is whatever the hub's owner says. It lets a service's logic (the
//! orchestrator's schedule) be driven step by step in a unit test, with the test playing the
//! other processes. It keeps the trait's contract: each receiver grants `Qos::buffer` credits,
//! and a send reaches every receiver or, when one is full, none.

use crate::transport::{Peer, Qos, Receiver, Sender, Stop, Transport, WireError, WireHeader};
use std::any::Any;
use std::collections::{HashMap, VecDeque};
use std::marker::PhantomData;
use std::sync::{Arc, Mutex, Weak};
use std::time::Duration;

type Message = (Box<dyn Any + Send>, Vec<u8>);

struct Queue {
    buffer: usize,
    messages: VecDeque<Message>,
}

#[derive(Default)]
struct Hub {
    topics: HashMap<String, Vec<Weak<Mutex<Queue>>>>,
    peers: Vec<Peer>,
    next_incarnation: u64,
}

impl Hub {
    /// The topic's receivers still alive.
    fn receivers(&mut self, topic: &str) -> Vec<Arc<Mutex<Queue>>> {
        let queues = self.topics.entry(topic.to_string()).or_default();
        queues.retain(|q| q.strong_count() > 0);
        queues.iter().filter_map(Weak::upgrade).collect()
    }
}

/// The shared state of an in-process cell; clones share it.
#[derive(Clone, Default)]
pub struct MemoryHub {
    hub: Arc<Mutex<Hub>>,
}

impl MemoryHub {
    pub fn new() -> Self {
        Self::default()
    }

    /// A process's connection to the hub (it does not add a peer: see [`MemoryHub::add_peer`]).
    pub fn connect(&self) -> MemoryTransport {
        MemoryTransport { hub: self.hub.clone() }
    }

    /// A process named `name` comes up; returns its incarnation.
    pub fn add_peer(&self, name: &str) -> u64 {
        let mut hub = self.hub.lock().expect("hub lock");
        hub.next_incarnation += 1;
        let incarnation = hub.next_incarnation;
        hub.peers.push(Peer { name: name.to_string(), incarnation, host: "memory".into(), pid: std::process::id(), joined_ms: incarnation });
        incarnation
    }

    /// The process named `name` dies.
    pub fn remove_peer(&self, name: &str) {
        self.hub.lock().expect("hub lock").peers.retain(|p| p.name != name);
    }
}

pub struct MemoryTransport {
    hub: Arc<Mutex<Hub>>,
}

pub struct MemorySender<H> {
    hub: Arc<Mutex<Hub>>,
    topic: String,
    _header: PhantomData<fn(H)>,
}

pub struct MemoryReceiver<H> {
    queue: Arc<Mutex<Queue>>,
    _header: PhantomData<fn() -> H>,
}

impl Transport for MemoryTransport {
    type Sender<H: WireHeader> = MemorySender<H>;
    type Receiver<H: WireHeader> = MemoryReceiver<H>;

    fn sender<H: WireHeader>(&self, topic: &str, _: Qos) -> Result<MemorySender<H>, WireError> {
        Ok(MemorySender { hub: self.hub.clone(), topic: topic.to_string(), _header: PhantomData })
    }

    fn receiver<H: WireHeader>(&self, topic: &str, qos: Qos) -> Result<MemoryReceiver<H>, WireError> {
        let queue = Arc::new(Mutex::new(Queue { buffer: qos.buffer.max(1), messages: VecDeque::new() }));
        self.hub.lock().expect("hub lock").topics.entry(topic.to_string()).or_default().push(Arc::downgrade(&queue));
        Ok(MemoryReceiver { queue, _header: PhantomData })
    }

    fn peers(&self) -> Result<Vec<Peer>, WireError> {
        Ok(self.hub.lock().expect("hub lock").peers.clone())
    }

    /// Nothing to wait for in one process: the test drives every side.
    fn wait(&self, _: Duration) -> Result<(), Stop> {
        std::thread::yield_now();
        Ok(())
    }
}

impl<H: WireHeader> Sender<H> for MemorySender<H> {
    fn send(&mut self, header: &H, len: usize, fill: impl FnOnce(&mut [u8])) -> Result<usize, WireError> {
        let queues = self.hub.lock().expect("hub lock").receivers(&self.topic);
        let mut locked: Vec<_> = queues.iter().map(|q| q.lock().expect("queue lock")).collect();
        if locked.is_empty() || locked.iter().any(|q| q.messages.len() >= q.buffer) {
            return Ok(0);
        }
        let mut bytes = vec![0; len];
        fill(&mut bytes);
        for q in locked.iter_mut() {
            q.messages.push_back((Box::new(*header), bytes.clone()));
        }
        Ok(locked.len())
    }

    fn receivers(&self) -> usize {
        self.hub.lock().expect("hub lock").receivers(&self.topic).len()
    }
}

impl<H: WireHeader> Receiver<H> for MemoryReceiver<H> {
    fn recv<R>(&mut self, f: impl FnOnce(&H, &[u8]) -> R) -> Result<Option<R>, WireError> {
        let Some((header, bytes)) = self.queue.lock().expect("queue lock").messages.pop_front() else { return Ok(None) };
        let header = header.downcast::<H>().map_err(|_| WireError::Transport("a message of another header type".into()))?;
        Ok(Some(f(&header, &bytes)))
    }

    fn dropped(&self) -> u64 {
        0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::messages::JobHeader;

    const QOS: Qos = Qos { buffer: 2, max_senders: 1, max_receivers: 2, initial_bytes: 0 };

    #[test]
    fn a_send_reaches_every_receiver_or_none_when_one_is_full() {
        let hub = MemoryHub::new();
        let t = hub.connect();
        let mut tx = t.sender::<JobHeader>("jobs", QOS).unwrap();
        assert_eq!(tx.send_bytes(&JobHeader { run: 1 }, b"x").unwrap(), 0, "no receiver: nobody got it");
        let (mut a, mut b) = (t.receiver::<JobHeader>("jobs", QOS).unwrap(), t.receiver::<JobHeader>("jobs", QOS).unwrap());
        for run in [1, 2] {
            assert_eq!(tx.send_bytes(&JobHeader { run }, b"x").unwrap(), 2);
        }
        assert_eq!(a.recv(|h, p| (h.run, p.to_vec())).unwrap(), Some((1, b"x".to_vec())));
        assert_eq!(tx.send_bytes(&JobHeader { run: 3 }, b"").unwrap(), 0, "b is full");
        b.recv(|_, _| ()).unwrap();
        assert_eq!(tx.send_bytes(&JobHeader { run: 3 }, b"").unwrap(), 2);
        drop(b);
        assert_eq!(tx.receivers(), 1);
        let runs: Vec<u64> = std::iter::from_fn(|| a.recv(|h, _| h.run).unwrap()).collect();
        assert_eq!(runs, vec![2, 3]);
    }

    #[test]
    fn peers_are_what_the_hub_says() {
        let hub = MemoryHub::new();
        let first = hub.add_peer("cnn-scorer/s0");
        hub.remove_peer("cnn-scorer/s0");
        let second = hub.add_peer("cnn-scorer/s0");
        assert_ne!(first, second, "a restart is a new incarnation");
        let peers = hub.connect().peers().unwrap();
        assert_eq!(peers.iter().map(|p| (p.name.as_str(), p.incarnation)).collect::<Vec<_>>(), vec![("cnn-scorer/s0", second)]);
    }
}

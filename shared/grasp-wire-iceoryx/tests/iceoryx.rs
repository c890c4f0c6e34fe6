//! The iceoryx2 backend with real shared memory (two nodes of one cell in this process):
//! messages arrive whole and in order, a full receiver is reported and never overwritten, and
//! peers are seen coming and going.

use grasp_wire::messages::WorkHeader;
use grasp_wire::{Qos, Receiver, Sender, Transport};
use grasp_wire_iceoryx::Iceoryx;

const QOS: Qos = Qos { buffer: 3, max_senders: 1, max_receivers: 1, initial_bytes: 64 };

fn cell(tag: &str) -> String {
    // Fixed names: iceoryx2 keeps a 16-byte counter per cell name, so per-pid names would pile
    // up. What a crashed earlier run of this test left is reclaimed first.
    let c = format!("wire-{tag}");
    Iceoryx::clean_dead_nodes(&c).unwrap();
    c
}

#[test]
fn messages_arrive_whole_in_order_and_a_full_receiver_is_never_overwritten() {
    let c = cell("order");
    let a = Iceoryx::join(&c, "sender").unwrap();
    let b = Iceoryx::join(&c, "receiver").unwrap();
    let mut rx = b.receiver::<WorkHeader>("t/one", QOS).unwrap();
    let mut tx = a.sender::<WorkHeader>("t/one", QOS).unwrap();
    assert_eq!(tx.receivers(), 1);
    // Larger than `initial_bytes`: the sender's pool grows.
    let big: Vec<u8> = (0..1000u32).map(|i| (i % 251) as u8).collect();
    for i in 0..3u64 {
        let h = WorkHeader { kind: 1, n: i as u32, run: 9, frame: i, batch: 100 + i, width: 0, height: 0 };
        assert_eq!(tx.send_bytes(&h, &big[..(i as usize + 1) * 300]).unwrap(), 1);
    }
    // The buffer holds 3: the fourth reaches nobody, and nothing earlier is lost.
    let h4 = WorkHeader { batch: 103, ..Default::default() };
    assert_eq!(tx.send_bytes(&h4, b"late").unwrap(), 0);
    for i in 0..3u64 {
        let (h, p) = rx.recv(|h, p| (*h, p.to_vec())).unwrap().expect("a waiting message");
        assert_eq!((h.batch, h.frame, h.run), (100 + i, i, 9));
        assert_eq!(p, big[..(i as usize + 1) * 300]);
    }
    assert!(rx.recv(|_, _| ()).unwrap().is_none());
    assert_eq!(rx.dropped(), 0);
    // Room again: the retried message goes through.
    assert_eq!(tx.send_bytes(&h4, b"late").unwrap(), 1);
    assert_eq!(rx.recv(|h, p| (h.batch, p.to_vec())).unwrap(), Some((103, b"late".to_vec())));
}

#[test]
fn peers_are_listed_by_name_and_leave_when_dropped() {
    let c = cell("peers");
    let me = Iceoryx::join(&c, "swarm-orchestrator").unwrap();
    let other = Iceoryx::join(&c, "cnn-scorer/7").unwrap();
    let names = |t: &Iceoryx| {
        let mut n: Vec<String> = t.peers().unwrap().into_iter().map(|p| p.name).collect();
        n.sort();
        n
    };
    assert_eq!(names(&me), ["cnn-scorer/7", "swarm-orchestrator"]);
    // Every node is its own incarnation, even in one process.
    let inc: std::collections::HashSet<u64> = me.peers().unwrap().iter().map(|p| p.incarnation).collect();
    assert_eq!(inc.len(), 2);
    // Each names where it runs: this host, this process, joined just now.
    let now = grasp_wire::unix_ms();
    for p in me.peers().unwrap() {
        assert_eq!((p.host.as_str(), p.pid), (grasp_wire::host_name().as_str(), std::process::id()), "{p:?}");
        assert!(p.joined_ms <= now && p.joined_ms + 60_000 > now, "{p:?} joined at {}, now {now}", p.joined_ms);
    }
    drop(other);
    assert_eq!(names(&me), ["swarm-orchestrator"]);
    // Cells are separate worlds.
    let elsewhere = Iceoryx::join(&cell("elsewhere"), "x").unwrap();
    assert_eq!(names(&elsewhere), ["x"]);
}

#[test]
fn bad_cell_names_are_refused() {
    assert!(Iceoryx::join("has space", "n").is_err());
    assert!(Iceoryx::join("", "n").is_err());
    // `_` ends a cell's file prefix: a_b would share cell a's.
    let e = Iceoryx::join("wire_under", "n").err().expect("an underscore is refused").to_string();
    assert!(e.contains("wire_under") && e.contains("A-Z a-z 0-9 and -"), "{e}");
}

#[test]
fn purging_an_idle_cell_leaves_a_live_cell_whose_name_extends_it_alone() {
    let (idle, live) = (cell("purge"), cell("purge-live"));
    let node = Iceoryx::join(&live, "keeper").unwrap();
    let mut rx = node.receiver::<WorkHeader>("t/kept", QOS).unwrap();
    let mut tx = node.sender::<WorkHeader>("t/kept", QOS).unwrap();
    Iceoryx::purge_idle_cell(&idle).unwrap();
    // The live cell's node and service survived: it still sees itself and still delivers.
    assert_eq!(node.peers().unwrap().iter().map(|p| p.name.clone()).collect::<Vec<_>>(), ["keeper"]);
    assert_eq!(tx.send_bytes(&WorkHeader { batch: 5, ..Default::default() }, b"still here").unwrap(), 1);
    assert_eq!(rx.recv(|h, p| (h.batch, p.to_vec())).unwrap(), Some((5, b"still here".to_vec())));
}

#[test]
fn a_message_of_another_layout_is_counted_and_dropped() {
    use grasp_wire::messages::ScoresHeader;
    let c = cell("layout");
    let a = Iceoryx::join(&c, "old-build").unwrap();
    let b = Iceoryx::join(&c, "new-build").unwrap();
    let qos = Qos { max_senders: 2, ..QOS };
    let mut rx = b.receiver::<WorkHeader>("t/mixed", qos).unwrap();
    let mut old = a.sender::<ScoresHeader>("t/mixed", qos).unwrap();
    let mut new = a.sender::<WorkHeader>("t/mixed", qos).unwrap();
    assert_eq!(old.send_bytes(&ScoresHeader { batch: 1, ..Default::default() }, b"x").unwrap(), 1);
    assert_eq!(new.send_bytes(&WorkHeader { batch: 2, ..Default::default() }, b"y").unwrap(), 1);
    // The foreign message is skipped, the next good one is handed over.
    assert_eq!(rx.recv(|h, p| (h.batch, p.to_vec())).unwrap(), Some((2, b"y".to_vec())));
    assert_eq!(rx.dropped(), 1);
}

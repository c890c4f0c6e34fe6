//! The zenoh backend with a real router and real sessions over loopback TCP (in this process):
//! messages arrive whole and in order, credits stop a sender at a full receiver and let it go
//! on once the receiver reads, peers come and go by their liveliness, cells stay apart, and a
//! message of another layout is counted and dropped. Coalesced messages travel in bundles,
//! keep their order, and never wait on credit their own sender holds; a malformed bundle is
//! counted and dropped.
//!
//! These sessions live in the test process, so zenoh's shared memory stays off: a test harness
//! cannot stop zenoh's runtime before it exits (`grasp_wire_zenoh::stop_runtime`). The cells of
//! real processes use it (tests/zenoh_cell.rs).

mod support;

use grasp_cell_config::{CellConfig, TransportKind, ZenohConfig};
use grasp_wire::messages::{ScoresHeader, WorkHeader};
use grasp_wire::{Qos, Receiver, Sender, Transport};
use grasp_wire_zenoh::{Router, Zenoh, ZenohReceiver, ZenohSender};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::{Duration, Instant};
use support::{raw_client, until};
use zenoh::Wait;

const QOS: Qos = Qos { buffer: 3, max_senders: 1, max_receivers: 2, initial_bytes: 64 };
/// Messages in flight per receiver: the buffer plus the three the zenoh backend adds for a
/// grant's round trip through the router.
const WINDOW: u64 = 6;

/// A cell config on a free loopback port, and its router.
fn cell(name: &str) -> (CellConfig, Router) {
    cell_with(name, |_| {})
}

/// The same, with `[zenoh]` settings changed first.
fn cell_with(name: &str, change: impl FnOnce(&mut ZenohConfig)) -> (CellConfig, Router) {
    let port = support::listen_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let mut zenoh = ZenohConfig {
        listen: vec![ep.clone()],
        connect: vec![ep],
        connect_timeout_ms: 5000,
        shared_memory: false,
        // The bundle tests need it on whatever the default is.
        coalesce: true,
        ..Default::default()
    };
    change(&mut zenoh);
    let cfg = CellConfig { cell: name.into(), transport: TransportKind::Zenoh, zenoh, ..Default::default() };
    let router = Router::start(&cfg).unwrap();
    (cfg, router)
}

fn recv_one<H: grasp_wire::WireHeader + Copy>(t: &Zenoh, rx: &mut impl Receiver<H>) -> (H, Vec<u8>) {
    let start = Instant::now();
    loop {
        if let Some(m) = rx.recv(|h, p| (*h, p.to_vec())).unwrap() {
            return m;
        }
        assert!(start.elapsed() < Duration::from_secs(10), "no message within 10 s");
        t.wait(Duration::from_millis(5)).unwrap();
    }
}

/// A cell with two members: `a` sends WorkHeader messages on `topic`, `b` receives them, and
/// `a` already sees `b`'s receiver. Bind every field you destructure (`_name` for unused
/// ones): a field left to `..` would drop with the temporary, router and member included.
struct Pair {
    cfg: CellConfig,
    _router: Router,
    a: Zenoh,
    b: Zenoh,
    rx: ZenohReceiver<WorkHeader>,
    tx: ZenohSender<WorkHeader>,
}

fn pair(cell_name: &str, topic: &str, qos: Qos) -> Pair {
    let (cfg, router) = cell(cell_name);
    let a = Zenoh::join(&cfg, "sender").unwrap();
    let b = Zenoh::join(&cfg, "receiver").unwrap();
    let rx = b.receiver::<WorkHeader>(topic, qos).unwrap();
    let tx = a.sender::<WorkHeader>(topic, qos).unwrap();
    until("the receiver to be seen", &a, || tx.receivers() == 1);
    Pair { cfg, _router: router, a, b, rx, tx }
}

#[test]
fn messages_arrive_whole_in_order_and_credits_hold_a_sender_at_a_full_receiver() {
    let Pair { cfg: _cfg, _router, a, b, mut rx, mut tx } = pair("zorder", "t/one", QOS);
    let big: Vec<u8> = (0..WINDOW as u32 * 30_000).map(|i| (i % 251) as u8).collect();
    for i in 0..WINDOW {
        let h = WorkHeader { kind: 1, n: i as u32, run: 9, frame: i, batch: 100 + i, width: 0, height: 0 };
        assert_eq!(tx.send_bytes(&h, &big[..(i as usize + 1) * 30_000]).unwrap(), 1);
    }
    // WINDOW credits, WINDOW messages: the next is not sent, and nothing earlier is lost.
    let h4 = WorkHeader { batch: 100 + WINDOW, ..Default::default() };
    assert_eq!(tx.send_bytes(&h4, b"late").unwrap(), 0);
    for i in 0..WINDOW {
        let (h, p) = recv_one(&b, &mut rx);
        assert_eq!((h.batch, h.frame, h.run), (100 + i, i, 9));
        assert_eq!(p, big[..(i as usize + 1) * 30_000]);
    }
    // The receiver's grants come back: the retried message goes through.
    until("a credit grant", &a, || tx.send_bytes(&h4, b"late").unwrap() == 1);
    assert_eq!(recv_one(&b, &mut rx).0.batch, 100 + WINDOW);
    assert_eq!(rx.dropped(), 0);
}

#[test]
fn a_sender_waits_for_every_receiver_and_a_receiver_that_leaves_stops_counting() {
    let (cfg, _router) = cell("zfanout");
    let a = Zenoh::join(&cfg, "sender").unwrap();
    let (b, c) = (Zenoh::join(&cfg, "fast").unwrap(), Zenoh::join(&cfg, "slow").unwrap());
    let mut fast = b.receiver::<WorkHeader>("t/fan", QOS).unwrap();
    let slow = c.receiver::<WorkHeader>("t/fan", QOS).unwrap();
    let mut tx = a.sender::<WorkHeader>("t/fan", QOS).unwrap();
    until("both receivers", &a, || tx.receivers() == 2);
    for i in 0..WINDOW {
        assert_eq!(tx.send_bytes(&WorkHeader { batch: i, ..Default::default() }, b"x").unwrap(), 2);
    }
    for _ in 0..WINDOW {
        recv_one(&b, &mut fast);
    }
    // The fast one has room again, the slow one none: the sender holds.
    assert_eq!(tx.send_bytes(&WorkHeader { batch: WINDOW, ..Default::default() }, b"x").unwrap(), 0);
    drop(slow);
    until("the slow receiver to leave and the fast one's grant", &a, || {
        tx.send_bytes(&WorkHeader { batch: WINDOW, ..Default::default() }, b"x").unwrap() == 1
    });
    assert_eq!(recv_one(&b, &mut fast).0.batch, WINDOW);
}

#[test]
fn peers_come_and_go_with_their_sessions_and_cells_stay_apart() {
    let (cfg, _router) = cell("zpeers");
    let me = Zenoh::join(&cfg, "swarm-orchestrator").unwrap();
    let other = Zenoh::join(&cfg, "cnn-scorer/7").unwrap();
    let names = |t: &Zenoh| {
        let mut n: Vec<String> = t.peers().unwrap().into_iter().map(|p| p.name).collect();
        n.sort();
        n
    };
    until("both members", &me, || names(&me) == ["cnn-scorer/7", "swarm-orchestrator"]);
    let inc: std::collections::HashSet<u64> = me.peers().unwrap().iter().map(|p| p.incarnation).collect();
    assert_eq!(inc.len(), 2, "each member is its own incarnation");
    assert!(inc.contains(&other.incarnation()));
    // Each names where it runs: this host, this process, joined just now.
    let now = grasp_wire::unix_ms();
    for p in me.peers().unwrap() {
        assert_eq!((p.host.as_str(), p.pid), (grasp_wire::host_name().as_str(), std::process::id()), "{p:?}");
        assert!(p.joined_ms <= now && p.joined_ms + 60_000 > now, "{p:?} joined at {}, now {now}", p.joined_ms);
    }
    // An observer sees the members without being one, from its first look (a client that
    // decides whether to start a cell must not see an empty cell that is not empty).
    let view = Zenoh::observe(&cfg).unwrap().expect("the router is up");
    assert_eq!(names(&view), ["cnn-scorer/7", "swarm-orchestrator"]);
    drop(other);
    until("the scorer to leave", &me, || names(&me) == ["swarm-orchestrator"]);
    // Another cell through the same router sees nothing of this one.
    let elsewhere = CellConfig { cell: "zelsewhere".into(), ..cfg.clone() };
    let x = Zenoh::join(&elsewhere, "x").unwrap();
    until("the other cell's member", &x, || names(&x) == ["x"]);
    assert_eq!(names(&me), ["swarm-orchestrator"]);
}

#[test]
fn a_message_of_another_layout_is_counted_and_dropped() {
    let (cfg, _router) = cell("zlayout");
    let a = Zenoh::join(&cfg, "old-build").unwrap();
    let b = Zenoh::join(&cfg, "new-build").unwrap();
    let mut rx = b.receiver::<WorkHeader>("t/mixed", QOS).unwrap();
    let mut old = a.sender::<ScoresHeader>("t/mixed", QOS).unwrap();
    let mut new = a.sender::<WorkHeader>("t/mixed", QOS).unwrap();
    until("the receiver", &a, || old.receivers() == 1 && new.receivers() == 1);
    assert_eq!(old.send_bytes(&ScoresHeader { batch: 1, ..Default::default() }, b"x").unwrap(), 1);
    assert_eq!(new.send_bytes(&WorkHeader { batch: 2, ..Default::default() }, b"y").unwrap(), 1);
    let (h, p) = recv_one(&b, &mut rx);
    assert_eq!((h.batch, p), (2, b"y".to_vec()));
    assert_eq!(rx.dropped(), 1);
}

#[test]
fn no_router_means_the_cell_is_down_and_joining_names_the_endpoint() {
    let port = support::listen_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let zenoh =
        ZenohConfig { listen: vec![ep.clone()], connect: vec![ep.clone()], connect_timeout_ms: 200, shared_memory: false, ..Default::default() };
    let cfg = CellConfig { cell: "zdown".into(), transport: TransportKind::Zenoh, zenoh, ..Default::default() };
    assert!(matches!(Zenoh::observe(&cfg), Ok(None)), "no router: the cell is down");
    let e = Zenoh::join(&cfg, "x").err().expect("no router").to_string();
    assert!(e.contains(&ep) && e.contains("zdown"), "{e}");
    // A configuration that cannot work is an error naming its cause, not a cell that is down.
    let mut bad = cfg.clone();
    bad.zenoh.user = "grasp".into();
    bad.zenoh.password_file = "/nonexistent/cell-password".into();
    let e = Zenoh::observe(&bad).err().expect("an unreadable password file").to_string();
    assert!(e.contains("password_file") && e.contains("/nonexistent/cell-password"), "{e}");
}

fn batch(i: u64) -> WorkHeader {
    WorkHeader { kind: 2, n: i as u32, batch: i, ..Default::default() }
}

#[test]
fn coalesced_messages_travel_together_in_order_with_those_sent_at_once() {
    let Pair { cfg, _router, a, b, mut rx, mut tx } = pair("zbundle", "t/co", Qos { buffer: 16, ..QOS });
    // Counts the zenoh puts on the topic's key (one per bundle), once the router routes to it:
    // a probe from another session came through.
    let (watcher, prober) = (raw_client(&cfg, None), raw_client(&cfg, None));
    let (puts, probes) = (Arc::new(AtomicUsize::new(0)), Arc::new(AtomicUsize::new(0)));
    let (p, q) = (puts.clone(), probes.clone());
    let _w = watcher
        .declare_subscriber("grasp/zbundle/data/t/**")
        .callback(move |s| match s.key_expr().as_str().ends_with("/co") {
            true => _ = p.fetch_add(1, Ordering::SeqCst),
            false => _ = q.fetch_add(1, Ordering::SeqCst),
        })
        .wait()
        .unwrap();
    until("the watcher's subscription to reach the router", &a, || {
        prober.put("grasp/zbundle/data/t/probe", vec![0u8]).wait().unwrap();
        probes.load(Ordering::SeqCst) > 0
    });
    let frame = vec![7u8; 200_000];
    for i in 0..3 {
        assert_eq!(tx.send_coalesced(&batch(i), 8, |p| p.fill(i as u8)).unwrap(), 1);
    }
    // A large message sent at once goes after what was held, which goes first.
    assert_eq!(tx.send_bytes(&batch(3), &frame).unwrap(), 1);
    for i in 4..6 {
        assert_eq!(tx.send_coalesced(&batch(i), 8, |p| p.fill(i as u8)).unwrap(), 1);
    }
    tx.flush().unwrap();
    tx.flush().unwrap();
    for i in 0..6 {
        let (h, p) = recv_one(&b, &mut rx);
        assert_eq!(h.batch, i, "order kept");
        if i == 3 {
            assert_eq!(p, frame);
        } else {
            assert_eq!(p, vec![i as u8; 8]);
        }
    }
    until("the watcher to count three puts", &b, || puts.load(Ordering::SeqCst) >= 3);
    assert_eq!(puts.load(Ordering::SeqCst), 3, "two bundles and the large message alone");
    assert_eq!(rx.dropped(), 0);
}

#[test]
fn a_sender_out_of_credit_sends_what_it_holds() {
    let Pair { cfg: _cfg, _router, a, b, mut rx, mut tx } = pair("zheld", "t/held", QOS);
    for i in 0..WINDOW {
        assert_eq!(tx.send_coalesced(&batch(i), 4, |_| {}).unwrap(), 1);
    }
    // No flush: running out of credit sends the held messages, so the receiver can read them
    // and grant more. Had they stayed held, no grant would ever come.
    assert_eq!(tx.send_coalesced(&batch(WINDOW), 4, |_| {}).unwrap(), 0);
    for i in 0..WINDOW {
        assert_eq!(recv_one(&b, &mut rx).0.batch, i);
    }
    until("a credit grant", &a, || tx.send_coalesced(&batch(WINDOW), 4, |_| {}).unwrap() == 1);
    tx.flush().unwrap();
    assert_eq!(recv_one(&b, &mut rx).0.batch, WINDOW);
}

#[test]
fn a_malformed_bundle_is_counted_and_dropped() {
    let Pair { cfg, _router, a: _a, b, mut rx, mut tx } = pair("zbadbundle", "t/bad", QOS);
    let raw = raw_client(&cfg, None);
    // Too short for a record's length; a record longer than the put; a good record followed by
    // a cut-off one (refused whole).
    let good = grasp_wire::envelope::encode(1, &batch(9), 2, |p| p.copy_from_slice(b"ok"));
    let mut w = grasp_wire::bundle::BundleWriter::default();
    w.push(good.len(), |p| p.copy_from_slice(&good));
    let mut half = w.take();
    half.extend_from_slice(&[200, 0, 0, 0, 1]);
    for bad in [vec![1u8, 2], vec![0xff, 0xff, 0xff, 0x7f, 0], half] {
        raw.put("grasp/zbadbundle/data/t/bad", bad).wait().unwrap();
    }
    assert_eq!(tx.send_bytes(&batch(1), b"fine").unwrap(), 1);
    let (h, p) = recv_one(&b, &mut rx);
    assert_eq!((h.batch, p), (1, b"fine".to_vec()), "the good message still arrives");
    // The raw session's puts and the member's take different links: they may come after it.
    until("the three bad bundles to be counted", &b, || rx.dropped() == 3);
    assert!(rx.recv(|h, _| h.batch).unwrap().is_none(), "nothing of the bad bundles was taken for a message");
}

#[test]
fn an_observer_sees_the_members_of_a_cell_of_direct_links() {
    let (cfg, _router) = cell_with("zdirect", |z| z.peer_listen = vec!["tcp/127.0.0.1:0".into()]);
    let me = Zenoh::join(&cfg, "swarm-orchestrator").unwrap();
    let _other = Zenoh::join(&cfg, "cnn-scorer/1").unwrap();
    until("both members", &me, || me.peers().unwrap().len() == 2);
    // `grasp run` looks before it submits: a running cell must not read as down (it would
    // start a second one on the same port).
    let view = Zenoh::observe(&cfg).unwrap().expect("the router is up");
    let mut names: Vec<String> = view.peers().unwrap().into_iter().map(|p| p.name).collect();
    names.sort();
    assert_eq!(names, ["cnn-scorer/1", "swarm-orchestrator"]);
}

/// A member's wait ends when a message arrives, not at its timeout: services idle in one long
/// wait instead of polling (`grasp_service::Idle`), and still answer at once.
#[test]
fn a_wait_ends_when_a_message_arrives() {
    let Pair { cfg: _cfg, _router, a: _a, b, mut rx, mut tx } = pair("zwake", "t/wake", QOS);
    assert!(b.wakes_on_arrival());
    // Whatever woke `b` while the pair was made (members joining) is behind it now.
    b.wait(Duration::ZERO).unwrap();
    let waiting = Instant::now();
    std::thread::scope(|s| {
        s.spawn(|| assert_eq!(tx.send_bytes(&batch(7), b"wake up").unwrap(), 1));
        // Also right when the message came before the wait: that wait returns at once.
        while rx.recv(|h, p| assert_eq!((h.batch, p), (7, &b"wake up"[..]))).unwrap().is_none() {
            assert!(waiting.elapsed() < Duration::from_secs(5), "no message within 5 s");
            b.wait(Duration::from_secs(30)).unwrap();
        }
    });
    assert!(waiting.elapsed() < Duration::from_secs(5), "the wait ran to its timeout: {:?}", waiting.elapsed());
}

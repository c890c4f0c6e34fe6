//! Security of a zenoh cell (real router, real sessions over loopback): with a users file, the
//! router turns away a peer without credentials or with a wrong password, and a peer that
//! authenticates as a user who is not a member of the cell can neither publish frames into it
//! nor read its results, while members work as usual. Over mutual TLS (certificates made here
//! with openssl), a member with a certificate of the cell's CA gets in; one without a
//! certificate, or trusting another CA, does not, and over TLS a member still needs its
//! password. Large messages both ways at once arrive whole, over TCP and over mutual TLS.
//!
//! These sessions live in the test process, so zenoh's shared memory stays off: a test harness
//! cannot stop zenoh's runtime before it exits (`grasp_wire_zenoh::stop_runtime`). The cells of
//! real processes use it (tests/zenoh_cell.rs).

mod support;

use grasp_cell_config::{CellConfig, TransportKind, ZenohConfig};
use grasp_wire::messages::ResultHeader;
use grasp_wire::{Qos, Receiver, Sender, Transport, topics};
use grasp_wire_zenoh::{Router, Zenoh};
use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};
use support::{raw_client, until};
use zenoh::Wait;

const QOS: Qos = Qos { buffer: 8, max_senders: 2, max_receivers: 2, initial_bytes: 64 };

fn secured_cell(dir: &Path) -> (CellConfig, Router) {
    std::fs::write(dir.join("users"), "member:s3cret-m\nguest:s3cret-g\n").unwrap();
    std::fs::write(dir.join("member.pwd"), "s3cret-m\n").unwrap();
    let port = support::listen_port();
    let ep = format!("tcp/127.0.0.1:{port}");
    let zenoh = ZenohConfig {
        listen: vec![ep.clone()],
        connect: vec![ep],
        connect_timeout_ms: 2000,
        user: "member".into(),
        password_file: dir.join("member.pwd"),
        users_file: dir.join("users"),
        shared_memory: false,
        ..Default::default()
    };
    let cfg = CellConfig { cell: "zsecure".into(), transport: TransportKind::Zenoh, zenoh, ..Default::default() };
    let router = Router::start(&cfg).unwrap();
    (cfg, router)
}

fn as_user(cfg: &CellConfig, dir: &Path, user: &str, password: &str) -> CellConfig {
    let mut c = cfg.clone();
    if user.is_empty() {
        c.zenoh.user.clear();
        c.zenoh.password_file.clear();
    } else {
        let f = dir.join(format!("{user}-{password}.pwd"));
        std::fs::write(&f, password).unwrap();
        c.zenoh.user = user.into();
        c.zenoh.password_file = f;
    }
    c
}

#[test]
fn peers_without_valid_credentials_are_turned_away() {
    let d = tempfile::tempdir().unwrap();
    let (cfg, _router) = secured_cell(d.path());
    // The member itself gets in.
    Zenoh::join(&cfg, "swarm-orchestrator").expect("a member with its password joins");
    for (user, password) in [("", ""), ("member", "wrong"), ("nobody", "s3cret-m")] {
        let c = as_user(&cfg, d.path(), user, password);
        assert!(Zenoh::join(&c, "intruder").is_err(), "user {user:?} with password {password:?} was let in");
    }
}

#[test]
fn an_authenticated_non_member_can_neither_publish_frames_nor_read_results() {
    let d = tempfile::tempdir().unwrap();
    let (cfg, _router) = secured_cell(d.path());
    let orchestrator = Zenoh::join(&cfg, "swarm-orchestrator").unwrap();
    let follower = Zenoh::join(&cfg, "grasp-run/1").unwrap();
    let mut frames = orchestrator.receiver::<ResultHeader>("grasp/test-frames", QOS).unwrap();
    let mut results_rx = follower.receiver::<ResultHeader>(topics::RESULTS, QOS).unwrap();
    let mut results = orchestrator.sender::<ResultHeader>(topics::RESULTS, QOS).unwrap();
    until("the follower", &orchestrator, || results.receivers() == 1);

    // A guest: valid credentials, not a member. Raw zenoh, so no part of ours is in its way;
    // one session forges, another spies (a session would see its own puts).
    let guest = Some(("guest", "s3cret-g"));
    let (intruder, spy) = (raw_client(&cfg, guest), raw_client(&cfg, guest));
    let seen: Arc<Mutex<Vec<Vec<u8>>>> = Arc::default();
    let s = seen.clone();
    let _spy = spy
        .declare_subscriber("grasp/zsecure/**")
        .callback(move |sample| s.lock().unwrap().push(sample.payload().to_bytes().to_vec()))
        .wait()
        .unwrap();
    // The control: the same raw subscription as a member does see the results, so what keeps
    // the guest out below is the access control, not the subscription.
    let member_spy = raw_client(&cfg, Some(("member", "s3cret-m")));
    let member_seen: Arc<Mutex<usize>> = Arc::default();
    let m = member_seen.clone();
    let _member_spy = member_spy.declare_subscriber("grasp/zsecure/data/results").callback(move |_| *m.lock().unwrap() += 1).wait().unwrap();
    // A well-formed message, bundled as members send them: only the access control keeps it out.
    let message = grasp_wire::envelope::encode(7, &ResultHeader { seq: 666, ..Default::default() }, 4, |b| b.copy_from_slice(b"evil"));
    let mut bundle = grasp_wire::bundle::BundleWriter::default();
    bundle.push(message.len(), |b| b.copy_from_slice(&message));
    let forged = bundle.take();
    for _ in 0..5 {
        intruder.put("grasp/zsecure/data/test-frames", forged.clone()).wait().unwrap();
    }

    // The members' traffic flows: a result goes out and arrives.
    for seq in 0..3 {
        assert_eq!(results.send_bytes(&ResultHeader { seq, ..Default::default() }, b"ok").unwrap(), 1);
    }
    let mut got = Vec::new();
    until("the member's results", &follower, || {
        while let Some(seq) = results_rx.recv(|h, _| h.seq).unwrap() {
            got.push(seq);
        }
        got.len() == 3
    });
    assert_eq!(got, [0, 1, 2]);
    // The guest's spy was declared before the member's: once the member's has seen five puts,
    // the guest's would have too, had the router let it subscribe.
    until("the member's raw subscription", &follower, || {
        member_spy.put("grasp/zsecure/data/results", b"probe".to_vec()).wait().unwrap();
        *member_seen.lock().unwrap() >= 5
    });
    // A member's own put after the intruder's: once it arrives, the intruder's would have too.
    let mut marker = follower.sender::<ResultHeader>("grasp/test-frames", QOS).unwrap();
    until("the orchestrator's frame receiver", &follower, || marker.receivers() == 1);
    assert_eq!(marker.send_bytes(&ResultHeader { seq: 1, ..Default::default() }, b"mark").unwrap(), 1);
    let mut frame_seqs = Vec::new();
    until("the member's frame", &orchestrator, || {
        while let Some(seq) = frames.recv(|h, _| h.seq).unwrap() {
            frame_seqs.push(seq);
        }
        !frame_seqs.is_empty()
    });
    assert_eq!(frame_seqs, [1], "the guest's forged frames reached the orchestrator");
    assert!(seen.lock().unwrap().is_empty(), "the guest read the cell's traffic: {} messages", seen.lock().unwrap().len());
    // And the guest is not a member: it appears in no one's member list.
    assert!(orchestrator.peers().unwrap().iter().all(|p| p.name != "intruder"));
}

/// Runs openssl; a machine without it fails the TLS test, saying so.
fn openssl(dir: &Path, args: &[&str]) {
    let out = std::process::Command::new("openssl")
        .args(args)
        .current_dir(dir)
        .output()
        .unwrap_or_else(|e| panic!("cannot run openssl (the TLS test makes its certificates with it): {e}"));
    assert!(out.status.success(), "openssl {}: {}", args.join(" "), String::from_utf8_lossy(&out.stderr));
}

/// A CA (`<ca>.pem`) and certificates it signs (`<name>.pem`, `<name>.key`), EC P-256.
fn make_ca(dir: &Path, ca: &str, names: &[&str]) {
    let new_key = |key: String| -> Vec<String> {
        ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes", "-keyout"].iter().map(|s| s.to_string()).chain([key]).collect()
    };
    let run = |args: Vec<String>| openssl(dir, &args.iter().map(String::as_str).collect::<Vec<_>>());
    let tail = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<Vec<_>>();
    run([tail(&["req", "-x509"]), new_key(format!("{ca}.key")), tail(&["-out", &format!("{ca}.pem"), "-days", "2", "-subj", &format!("/CN={ca}")])]
        .concat());
    std::fs::write(dir.join("san.ext"), "subjectAltName=DNS:localhost\nbasicConstraints=CA:FALSE\n").unwrap();
    for n in names {
        run([tail(&["req"]), new_key(format!("{n}.key")), tail(&["-out", &format!("{n}.csr"), "-subj", "/CN=localhost"])].concat());
        let (csr, cert, ca_pem, ca_key) = (format!("{n}.csr"), format!("{n}.pem"), format!("{ca}.pem"), format!("{ca}.key"));
        run(tail(&[
            "x509",
            "-req",
            "-in",
            &csr,
            "-CA",
            &ca_pem,
            "-CAkey",
            &ca_key,
            "-CAcreateserial",
            "-out",
            &cert,
            "-days",
            "2",
            "-extfile",
            "san.ext",
        ]));
    }
}

fn free_port() -> u16 {
    support::listen_port()
}

/// Certificates of a cell's CA at endpoint `ep`, for the member whose certificate is `cert`.
fn mutual_tls(dir: &Path, ep: &str, cert: &str) -> ZenohConfig {
    ZenohConfig {
        listen: vec![ep.to_string()],
        connect: vec![ep.to_string()],
        connect_timeout_ms: 2000,
        tls_ca_file: dir.join("cell-ca.pem"),
        tls_cert_file: dir.join(format!("{cert}.pem")),
        tls_key_file: dir.join(format!("{cert}.key")),
        tls_mtls: true,
        shared_memory: false,
        ..Default::default()
    }
}

#[test]
fn over_mutual_tls_only_members_with_a_certificate_of_the_cells_ca_get_in() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    make_ca(dir, "cell-ca", &["router", "member"]);
    make_ca(dir, "other-ca", &["stranger"]);
    let port = free_port();
    let ep = format!("tls/localhost:{port}");
    let tls = |cert: &str| mutual_tls(dir, &ep, cert);
    let cell = |zenoh| CellConfig { cell: "ztls".into(), transport: TransportKind::Zenoh, zenoh, ..Default::default() };
    let _router = Router::start(&cell(tls("router"))).unwrap();
    let a = Zenoh::join(&cell(tls("member")), "orchestrator").expect("a member with a certificate of the cell's CA gets in");
    let b = Zenoh::join(&cell(tls("member")), "scorer").unwrap();
    let mut rx = b.receiver::<ResultHeader>("grasp/t", QOS).unwrap();
    let mut tx = a.sender::<ResultHeader>("grasp/t", QOS).unwrap();
    until("the receiver", &a, || tx.receivers() == 1);
    assert_eq!(tx.send_bytes(&ResultHeader { seq: 42, ..Default::default() }, b"over tls").unwrap(), 1);
    let mut got = None;
    until("the message over TLS", &b, || {
        got = rx.recv(|h, p| (h.seq, p.to_vec())).unwrap();
        got.is_some()
    });
    assert_eq!(got, Some((42, b"over tls".to_vec())));
    // No client certificate: refused by mTLS.
    let mut no_cert = tls("member");
    no_cert.tls_cert_file.clear();
    no_cert.tls_key_file.clear();
    assert!(Zenoh::join(&cell(no_cert), "x").is_err(), "a member without a certificate got in");
    // A certificate of another CA: refused.
    let mut stranger = tls("stranger");
    stranger.tls_ca_file = dir.join("other-ca.pem");
    assert!(Zenoh::join(&cell(stranger), "x").is_err(), "a certificate of another CA got in");
    // Plain TCP to the encrypted router's port: refused.
    let mut plain = tls("member");
    plain.connect = vec![format!("tcp/127.0.0.1:{port}")];
    plain.tls_ca_file.clear();
    assert!(Zenoh::join(&cell(plain), "x").is_err(), "plain TCP got in");
}

/// Mutual TLS and user/password together, as a cell across hosts runs: a member needs both
/// its certificate and its password.
#[test]
fn over_mutual_tls_a_member_still_needs_its_password() {
    let d = tempfile::tempdir().unwrap();
    let dir = d.path();
    make_ca(dir, "cell-ca", &["router", "member"]);
    std::fs::write(dir.join("users"), "member:s3cret-m\n").unwrap();
    std::fs::write(dir.join("member.pwd"), "s3cret-m\n").unwrap();
    let ep = format!("tls/localhost:{}", free_port());
    let cell = |zenoh| CellConfig { cell: "ztlspwd".into(), transport: TransportKind::Zenoh, zenoh, ..Default::default() };
    let router = ZenohConfig { users_file: dir.join("users"), members: vec!["member".into()], ..mutual_tls(dir, &ep, "router") };
    let _router = Router::start(&cell(router)).unwrap();
    let member = cell(ZenohConfig { user: "member".into(), password_file: dir.join("member.pwd"), ..mutual_tls(dir, &ep, "member") });
    Zenoh::join(&member, "orchestrator").expect("certificate and password: in");
    for (user, password) in [("", ""), ("member", "wrong")] {
        let c = as_user(&member, dir, user, password);
        assert!(Zenoh::join(&c, "intruder").is_err(), "a certificate with user {user:?} / password {password:?} got in");
    }
}

/// The environment variable that hands [`router_for_another_test_process`] its cell (JSON).
const ROUTER_CELL_ENV: &str = "GRASP_TEST_ROUTER_CELL";
/// The line that process prints once its router listens.
const ROUTER_UP: &str = "test router up";

/// A cell's router in a process of its own, as every real cell runs it (the head's launcher
/// holds no member that moves data). In one process with its members it can stall: zenoh's
/// router forwards on the process's receive threads (two), and a forward into a full link
/// queue blocks its thread, so with messages queued both ways the router's two forwards can
/// hold both threads while the members' own receive tasks, which would empty those queues,
/// wait for one (zenoh's tx.rs names the same starvation, eclipse-zenoh/zenoh#1876 and #2581).
/// After `wait_before_close` zenoh drops the link with messages in it. With the router in the
/// test process this test failed with `sent 150, got 146 of 150 after 60 s` now and then.
struct RouterProcess(std::process::Child);

impl RouterProcess {
    fn start(cfg: &CellConfig) -> Self {
        use std::io::BufRead;
        let mut child = std::process::Command::new(std::env::current_exe().unwrap())
            .args(["--exact", "router_for_another_test_process", "--ignored", "--nocapture", "--test-threads", "1"])
            .env(ROUTER_CELL_ENV, serde_json::to_string(cfg).unwrap())
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::piped())
            .spawn()
            .expect("the test binary starts again as the router");
        let mut out = std::io::BufReader::new(child.stdout.take().unwrap());
        let mut line = String::new();
        // The harness writes "test router_for_another_test_process ... " on the same line.
        while !line.trim_end().ends_with(ROUTER_UP) {
            line.clear();
            assert!(out.read_line(&mut line).unwrap() > 0, "the router process ended before its router was up: {:?}", child.wait());
        }
        RouterProcess(child)
    }
}

impl Drop for RouterProcess {
    fn drop(&mut self) {
        // Killed: a router holds nothing to flush. Its stdin pipe only matters when this
        // process dies first: the pipe closes and the router exits instead of lingering.
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Not a test of its own: [`RouterProcess`] runs the test binary again with only this, which
/// starts the router of the cell it is given and keeps it up until it is killed or its stdin
/// closes (the test process is gone).
#[test]
#[ignore = "the router process of RouterProcess, started by other tests"]
fn router_for_another_test_process() {
    use std::io::{Read, Write};
    let cell = std::env::var(ROUTER_CELL_ENV).expect("started by RouterProcess, which sets GRASP_TEST_ROUTER_CELL");
    let _router = Router::start(&serde_json::from_str(&cell).unwrap()).unwrap();
    println!("{ROUTER_UP}");
    std::io::stdout().flush().unwrap();
    let _ = std::io::stdin().read_to_end(&mut Vec::new());
}

/// Large messages both ways at once through the router, as a loaded cell sends frames one way
/// and results the other, under the credits: every message arrives whole and in order, and
/// none is dropped. Over plain TCP and over TLS (ours: zenoh 1.10's own `tls/` link reads and
/// writes one rustls stream from two tasks at once, eclipse-zenoh/zenoh#2557, which corrupted
/// this traffic). The router runs in a process of its own ([`RouterProcess`]).
fn large_messages_both_ways(name: &str, router: ZenohConfig, member: ZenohConfig) {
    let cell = |zenoh| CellConfig { cell: name.into(), transport: TransportKind::Zenoh, zenoh, ..Default::default() };
    let _router = RouterProcess::start(&cell(router));
    let member = cell(member);
    const N: u64 = 150;
    const LEN: usize = 600_000;
    let payload = |seq: u64| -> Vec<u8> { (0..LEN).map(|i| (seq as usize * 31 + i * 7) as u8).collect() };
    let ends: Vec<std::thread::JoinHandle<u64>> = ["a", "b"]
        .iter()
        .map(|me| {
            let cfg = member.clone();
            let (me, other) = (me.to_string(), if *me == "a" { "b" } else { "a" });
            std::thread::spawn(move || {
                let t = Zenoh::join(&cfg, &me).unwrap();
                let mut rx = t.receiver::<ResultHeader>(&format!("grasp/load/{me}"), QOS).unwrap();
                let mut tx = t.sender::<ResultHeader>(&format!("grasp/load/{other}"), QOS).unwrap();
                until("the other end", &t, || tx.receivers() == 1);
                let (mut sent, mut got) = (0u64, 0u64);
                let start = Instant::now();
                while sent < N || got < N {
                    assert!(start.elapsed() < Duration::from_secs(60), "{me}: sent {sent}, got {got} of {N} after 60 s");
                    if sent < N && tx.send_bytes(&ResultHeader { seq: sent, ..Default::default() }, &payload(sent)).unwrap() == 1 {
                        sent += 1;
                    }
                    while let Some((seq, ok)) = rx.recv(|h, p| (h.seq, p == payload(h.seq).as_slice())).unwrap() {
                        assert_eq!((seq, ok), (got, true), "{me}: message {got} arrived out of order or corrupted");
                        got += 1;
                    }
                    t.wait(Duration::from_millis(1)).unwrap();
                }
                assert_eq!(rx.dropped(), 0, "{me}: messages dropped");
                got
            })
        })
        .collect();
    for e in ends {
        assert_eq!(e.join().expect("an end panicked"), N);
    }
}

#[test]
fn large_messages_both_ways_at_once_arrive_whole_and_in_order() {
    let ep = format!("tcp/127.0.0.1:{}", free_port());
    let zenoh = ZenohConfig { listen: vec![ep.clone()], connect: vec![ep], connect_timeout_ms: 2000, shared_memory: false, ..Default::default() };
    large_messages_both_ways("zload", zenoh.clone(), zenoh);
}

#[test]
fn large_messages_both_ways_at_once_arrive_whole_and_in_order_over_mutual_tls() {
    let d = tempfile::tempdir().unwrap();
    make_ca(d.path(), "cell-ca", &["router", "member"]);
    let ep = format!("tls/localhost:{}", free_port());
    large_messages_both_ways("zloadtls", mutual_tls(d.path(), &ep, "router"), mutual_tls(d.path(), &ep, "member"));
}

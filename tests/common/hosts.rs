//! Hosts for multi-host tests: network namespaces joined by veth pairs to a bridge in a
//! "switch" namespace, with addresses of the test's own (10.<a>.<b>.0/24, nothing outside
//! the machine). Needs root and iproute2; a machine without them fails the test, naming why.
//! Each host has its own host name. Everything is removed on drop, also when the test fails.

use std::process::{Command, Stdio};

pub struct Hosts {
    tag: String,
    subnet: String,
    names: Vec<String>,
}

fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().unwrap_or_else(|e| panic!("cannot run `ip` (iproute2 is needed for the multi-host tests): {e}"));
    assert!(
        out.status.success(),
        "ip {}: {} (the multi-host tests need root and network namespaces)",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
}

impl Hosts {
    /// Hosts named `names` (short: they go into interface names), on one switch.
    pub fn new(names: &[&str]) -> Hosts {
        // Unique per process and per Hosts of this process (tests run in parallel).
        static NEXT: std::sync::atomic::AtomicU32 = std::sync::atomic::AtomicU32::new(0);
        let n = NEXT.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
        let id = std::process::id();
        let tag = format!("{:x}{n}", id & 0xffff);
        let subnet = format!("10.{}.{}", 100 + (id >> 8) % 100, (id + 37 * n) % 250);
        let h = Hosts { tag: tag.clone(), subnet, names: names.iter().map(|n| n.to_string()).collect() };
        let sw = h.switch();
        ip(&["netns", "add", &sw]);
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &sw, "link", "set", "br0", "up"]);
        for (i, n) in names.iter().enumerate() {
            let ns = h.ns(n);
            ip(&["netns", "add", &ns]);
            let (a, b) = (format!("{n}{tag}a"), h.cable(n));
            ip(&["link", "add", &a, "type", "veth", "peer", "name", &b]);
            ip(&["link", "set", &a, "netns", &ns]);
            ip(&["link", "set", &b, "netns", &sw]);
            ip(&["-n", &ns, "link", "set", &a, "name", "eth0"]);
            ip(&["-n", &ns, "addr", "add", &format!("{}.{}/24", h.subnet, i + 1), "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            ip(&["-n", &sw, "link", "set", &b, "master", "br0"]);
            ip(&["-n", &sw, "link", "set", &b, "up"]);
        }
        h
    }

    fn switch(&self) -> String {
        format!("gsw{}", self.tag)
    }

    /// The namespace of host `name`.
    pub fn ns(&self, name: &str) -> String {
        format!("g{name}{}", self.tag)
    }

    /// The switch end of host `name`'s cable.
    fn cable(&self, name: &str) -> String {
        format!("{name}{}b", self.tag)
    }

    /// Host `name`'s address.
    pub fn addr(&self, name: &str) -> String {
        let i = self.names.iter().position(|n| n == name).expect("a host of this test");
        format!("{}.{}", self.subnet, i + 1)
    }

    /// A command run on host `name`, whose host name is `name` too (a UTS namespace of its
    /// own), as on a real machine. Every step execs the next, so the child's pid is the
    /// program's.
    pub fn command(&self, name: &str, program: &std::path::Path) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(name), "unshare", "--uts", "sh", "-c", &format!("hostname {name} && exec \"$0\" \"$@\"")])
            .arg(program)
            .stdin(Stdio::null());
        c
    }

    /// Unplugs (or plugs back) host `name`'s cable at the switch.
    pub fn link(&self, name: &str, up: bool) {
        ip(&["-n", &self.switch(), "link", "set", &self.cable(name), if up { "up" } else { "down" }]);
    }
}

impl Drop for Hosts {
    fn drop(&mut self) {
        for n in &self.names {
            let _ = Command::new("ip").args(["netns", "del", &self.ns(n)]).status();
        }
        let _ = Command::new("ip").args(["netns", "del", &self.switch()]).status();
    }
}

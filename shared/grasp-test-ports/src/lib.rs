//! A TCP port for a test's listener (a router, a metrics endpoint), free when it is handed
//! out and outside the range the kernel gives outgoing connections.
//!
//! `bind("127.0.0.1:0")` hands out a port from the kernel's ephemeral range, the range outgoing
//! connections take their source ports from: between that probe and the listener's own bind, a
//! connection of a test running beside it can take the port, and the listener fails with
//! "Address already in use". Every test that starts a listener on a port it names takes the
//! port from here.

use std::sync::atomic::{AtomicU32, Ordering};

/// The next port [`listen_port`] tries, past its process's start.
static NEXT: AtomicU32 = AtomicU32::new(0);

/// The lowest ephemeral port (Linux's setting, 32768 where it cannot be read).
fn ephemeral_low() -> u32 {
    std::fs::read_to_string("/proc/sys/net/ipv4/ip_local_port_range")
        .ok()
        .and_then(|s| s.split_whitespace().next().and_then(|p| p.parse().ok()))
        .unwrap_or(32768)
}

/// A free TCP port on 127.0.0.1 from just below the ephemeral range, where only explicit binds
/// land, spread by process and by a counter so that tests running in parallel do not pick the
/// same one.
pub fn listen_port() -> u16 {
    let top = ephemeral_low().clamp(12_000, 65_535);
    let span = 10_000;
    let start = std::process::id().wrapping_mul(7919) % span;
    for _ in 0..span {
        let k = NEXT.fetch_add(1, Ordering::Relaxed);
        let port = (top - span + (start + k) % span) as u16;
        if std::net::TcpListener::bind(("127.0.0.1", port)).is_ok() {
            return port;
        }
    }
    panic!("no free port in {}..{top}", top - span);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ports_lie_below_the_ephemeral_range_are_free_and_differ() {
        let low = ephemeral_low();
        let (a, b) = (listen_port(), listen_port());
        assert_ne!(a, b, "two calls hand out two ports");
        for p in [a, b] {
            assert!(u32::from(p) < low.max(12_000), "port {p} is not below the ephemeral range ({low})");
            std::net::TcpListener::bind(("127.0.0.1", p)).unwrap_or_else(|e| panic!("port {p} is not free: {e}"));
        }
    }
}

//! TLS for a cell's `tls/` endpoints, done here rather than by zenoh's TLS link.
//!
//! zenoh 1.10's `tls/` link reads and writes one rustls stream from two tasks at once
//! (eclipse-zenoh/zenoh#2557), which corrupted a loaded cell's traffic. So zenoh runs plain TCP
//! on loopback, and this module carries it over TLS between hosts:
//! - on the router's host, a [`Terminator`] accepts TLS on the configured endpoint (requiring a
//!   client certificate of the cell's CA with `tls_mtls`) and pipes each connection to the
//!   router's loopback TCP port;
//! - on a member's host, a [`Forwarder`] listens on a loopback port that the member's zenoh
//!   session connects to, and opens a TLS connection to the router's endpoint for each.
//!
//! Each connection is one task that both reads and writes its TLS stream
//! (`copy_bidirectional`), so a stream is never used from two tasks. zenoh's user/password
//! authentication and access control still run inside the tunnel, at the router.

use grasp_cell_config::ZenohConfig;
use grasp_wire::WireError;
use rustls::pki_types::{CertificateDer, PrivateKeyDer, ServerName};
use std::net::{SocketAddr, TcpListener as StdListener, ToSocketAddrs};
use std::path::Path;
use std::sync::{Arc, Mutex};
use tokio::net::{TcpListener, TcpStream};
use tokio_rustls::{TlsAcceptor, TlsConnector};

fn tls_err(what: impl std::fmt::Display) -> WireError {
    WireError::Transport(format!("TLS: {what}"))
}

/// `host:port` of a `tls/host:port` endpoint; `None` for another scheme.
pub(crate) fn tls_address(endpoint: &str) -> Option<&str> {
    endpoint.strip_prefix("tls/")
}

/// Bytes each direction of a tunnel reads before it writes (tokio's default is 8 KiB): a
/// frame crosses as TLS records of 16 KiB, rustls's largest, not 8 KiB ones.
const COPY_BUFFER: usize = 64 * 1024;

/// *ring*, which zenoh already builds. rustls 0.23.48 deprecated it for lacking post-quantum
/// key exchange in favour of aws-lc-rs, a large C build on every machine; kept deliberately.
#[allow(deprecated)]
fn provider() -> Arc<rustls::crypto::CryptoProvider> {
    Arc::new(rustls::crypto::ring::default_provider())
}

fn read_pem(p: &Path, key: &str) -> Result<Vec<u8>, WireError> {
    std::fs::read(p).map_err(|e| WireError::Transport(format!("[zenoh] {key} {}: {e}", p.display())))
}

fn certs(p: &Path, key: &str) -> Result<Vec<CertificateDer<'static>>, WireError> {
    let pem = read_pem(p, key)?;
    let certs: Vec<_> = rustls_pemfile::certs(&mut &pem[..])
        .collect::<Result<_, _>>()
        .map_err(|e| WireError::Transport(format!("[zenoh] {key} {}: {e}", p.display())))?;
    if certs.is_empty() {
        return Err(WireError::Transport(format!("[zenoh] {key} {}: no PEM certificate in it", p.display())));
    }
    Ok(certs)
}

fn private_key(p: &Path) -> Result<PrivateKeyDer<'static>, WireError> {
    let pem = read_pem(p, "tls_key_file")?;
    rustls_pemfile::private_key(&mut &pem[..])
        .map_err(|e| WireError::Transport(format!("[zenoh] tls_key_file {}: {e}", p.display())))?
        .ok_or_else(|| WireError::Transport(format!("[zenoh] tls_key_file {}: no PEM private key in it", p.display())))
}

fn roots(z: &ZenohConfig) -> Result<Arc<rustls::RootCertStore>, WireError> {
    if z.tls_ca_file.as_os_str().is_empty() {
        return Err(WireError::Transport("[zenoh] a tls/ endpoint needs tls_ca_file (the cell's CA)".into()));
    }
    let mut roots = rustls::RootCertStore::empty();
    for c in certs(&z.tls_ca_file, "tls_ca_file")? {
        roots.add(c).map_err(|e| WireError::Transport(format!("[zenoh] tls_ca_file {}: {e}", z.tls_ca_file.display())))?;
    }
    Ok(Arc::new(roots))
}

/// The router's side: its certificate, and with `tls_mtls` a client certificate of the CA.
fn server_config(z: &ZenohConfig) -> Result<Arc<rustls::ServerConfig>, WireError> {
    if z.tls_cert_file.as_os_str().is_empty() {
        return Err(WireError::Transport("[zenoh] a router on a tls/ endpoint needs tls_cert_file and tls_key_file".into()));
    }
    let builder = rustls::ServerConfig::builder_with_provider(provider()).with_safe_default_protocol_versions().map_err(tls_err)?;
    let builder = match z.tls_mtls {
        true => builder
            .with_client_cert_verifier(rustls::server::WebPkiClientVerifier::builder_with_provider(roots(z)?, provider()).build().map_err(tls_err)?),
        false => builder.with_no_client_auth(),
    };
    let config = builder.with_single_cert(certs(&z.tls_cert_file, "tls_cert_file")?, private_key(&z.tls_key_file)?).map_err(tls_err)?;
    Ok(Arc::new(config))
}

/// A member's side: trusts the cell's CA, and shows its certificate when it has one.
fn client_config(z: &ZenohConfig) -> Result<Arc<rustls::ClientConfig>, WireError> {
    let builder = rustls::ClientConfig::builder_with_provider(provider())
        .with_safe_default_protocol_versions()
        .map_err(tls_err)?
        .with_root_certificates(roots(z)?);
    let config = match z.tls_cert_file.as_os_str().is_empty() {
        true => builder.with_no_client_auth(),
        false => builder.with_client_auth_cert(certs(&z.tls_cert_file, "tls_cert_file")?, private_key(&z.tls_key_file)?).map_err(tls_err)?,
    };
    Ok(Arc::new(config))
}

/// Runs `handle` for every connection to `listener` on a runtime of its own, one thread:
/// encryption is the only work, and zenoh's runtime is not ours to share. The runtime (and
/// with it the loop) lives as long as the returned value.
fn serve<F>(listener: StdListener, handle: impl Fn(TcpStream, SocketAddr) -> F + Send + 'static) -> Result<tokio::runtime::Runtime, WireError>
where
    F: std::future::Future<Output = ()> + Send + 'static,
{
    let runtime = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .thread_name("grasp-tls")
        .enable_io()
        .enable_time()
        .build()
        .map_err(|e| tls_err(format!("cannot start its runtime: {e}")))?;
    listener.set_nonblocking(true).map_err(tls_err)?;
    let listener = runtime.block_on(async { TcpListener::from_std(listener) }).map_err(tls_err)?;
    runtime.spawn(async move {
        loop {
            match listener.accept().await {
                Ok((tcp, peer)) => {
                    no_delay(&tcp);
                    drop(tokio::spawn(handle(tcp, peer)))
                }
                // Out of descriptors or the like: try again shortly rather than spin.
                Err(_) => tokio::time::sleep(std::time::Duration::from_millis(10)).await,
            }
        }
    });
    Ok(runtime)
}

/// Every socket of ours sends at once, as zenoh's own do: with Nagle's algorithm on, each small
/// message (a batch, its scores, a credit grant) waited for the ACK of the one before, and a
/// cell over TLS idled 41% of a job on one host (BENCHMARKS.md, "Encrypted cells").
fn no_delay(tcp: &TcpStream) {
    if let Err(e) = tcp.set_nodelay(true) {
        let peer = tcp.peer_addr().map_or_else(|_| "?".to_string(), |a| a.to_string());
        tracing::warn!("cannot turn Nagle's algorithm off on the TLS link to {peer}: {e}");
    }
}

fn resolve(address: &str) -> Result<SocketAddr, WireError> {
    address
        .to_socket_addrs()
        .map_err(|e| WireError::Transport(format!("tls/{address}: {e}")))?
        .next()
        .ok_or_else(|| WireError::Transport(format!("tls/{address}: no address")))
}

/// Accepts TLS on a router's endpoint and pipes each connection to the router's loopback port.
pub struct Terminator {
    _runtime: tokio::runtime::Runtime,
    /// Where the router listens (plain TCP on loopback).
    pub inner: SocketAddr,
}

impl Terminator {
    pub(crate) fn start(z: &ZenohConfig, address: &str) -> Result<Terminator, WireError> {
        let acceptor = TlsAcceptor::from(server_config(z)?);
        let outer = StdListener::bind(resolve(address)?).map_err(|e| WireError::Transport(format!("cannot listen on tls/{address}: {e}")))?;
        // The router's own port: free now, taken by the router right after.
        let inner = StdListener::bind("127.0.0.1:0")
            .and_then(|l| l.local_addr())
            .map_err(|e| tls_err(format!("no loopback port for the router behind tls/{address}: {e}")))?;
        let runtime = serve(outer, move |tcp, peer| {
            let acceptor = acceptor.clone();
            async move {
                let mut tls = match acceptor.accept(tcp).await {
                    Ok(s) => s,
                    Err(e) => return tracing::warn!(%peer, "TLS handshake refused: {e}"),
                };
                match TcpStream::connect(inner).await {
                    Ok(mut router) => {
                        no_delay(&router);
                        drop(tokio::io::copy_bidirectional_with_sizes(&mut tls, &mut router, COPY_BUFFER, COPY_BUFFER).await)
                    }
                    Err(e) => tracing::warn!(%peer, "cannot reach the cell's router at {inner}: {e}"),
                }
            }
        })?;
        Ok(Terminator { _runtime: runtime, inner })
    }
}

/// A loopback port on a member's host whose connections continue over TLS to the router.
pub struct Forwarder {
    _runtime: tokio::runtime::Runtime,
    /// Where the member's zenoh session connects (plain TCP on loopback).
    pub local: SocketAddr,
    /// The last handshake failure, for the join error: zenoh itself only sees a closed link.
    pub last_error: Arc<Mutex<Option<String>>>,
}

impl Forwarder {
    pub(crate) fn start(z: &ZenohConfig, address: &str) -> Result<Forwarder, WireError> {
        let connector = TlsConnector::from(client_config(z)?);
        let host = address.rsplit_once(':').map_or(address, |(h, _)| h).trim_start_matches('[').trim_end_matches(']');
        let name = ServerName::try_from(host.to_string()).map_err(|e| WireError::Transport(format!("tls/{address}: {e}")))?;
        let loopback = |e: std::io::Error| tls_err(format!("no loopback port for the member's way to tls/{address}: {e}"));
        let listener = StdListener::bind("127.0.0.1:0").map_err(loopback)?;
        let local = listener.local_addr().map_err(loopback)?;
        let last_error = Arc::new(Mutex::new(None));
        let (errors, remote) = (Arc::clone(&last_error), address.to_string());
        let runtime = serve(listener, move |mut member, _| {
            let (connector, name, remote, errors) = (connector.clone(), name.clone(), remote.clone(), Arc::clone(&errors));
            async move {
                let fail = |e: String| {
                    tracing::warn!("tls/{remote}: {e}");
                    *errors.lock().unwrap_or_else(|p| p.into_inner()) = Some(e);
                };
                let tcp = match TcpStream::connect(&remote).await {
                    Ok(t) => {
                        no_delay(&t);
                        t
                    }
                    Err(e) => return fail(format!("cannot connect: {e}")),
                };
                match connector.connect(name, tcp).await {
                    Ok(mut tls) => drop(tokio::io::copy_bidirectional_with_sizes(&mut member, &mut tls, COPY_BUFFER, COPY_BUFFER).await),
                    Err(e) => fail(format!("handshake failed: {e}")),
                }
            }
        })?;
        Ok(Forwarder { _runtime: runtime, local, last_error })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tls_endpoints_without_their_files_are_errors_that_name_them() {
        let e = Terminator::start(&ZenohConfig::default(), "127.0.0.1:0").err().expect("no certificate");
        assert!(e.to_string().contains("tls_cert_file"), "{e}");
        let z = ZenohConfig { tls_ca_file: "/nonexistent/ca.pem".into(), ..ZenohConfig::default() };
        let e = Forwarder::start(&z, "localhost:7447").err().expect("no CA file");
        assert!(e.to_string().contains("/nonexistent/ca.pem") && e.to_string().contains("tls_ca_file"), "{e}");
        let e = Forwarder::start(&ZenohConfig::default(), "localhost:7447").err().expect("no CA at all");
        assert!(e.to_string().contains("tls_ca_file"), "{e}");
        let d = std::env::temp_dir().join(format!("grasp-tls-test-{}", std::process::id()));
        std::fs::write(&d, "not a certificate\n").unwrap();
        let z = ZenohConfig { tls_ca_file: d.clone(), ..ZenohConfig::default() };
        let e = Forwarder::start(&z, "localhost:7447").err().expect("no PEM in the CA file");
        std::fs::remove_file(&d).unwrap();
        assert!(e.to_string().contains("no PEM certificate"), "{e}");
    }

    #[test]
    fn only_tls_endpoints_are_ours() {
        assert_eq!(tls_address("tls/10.0.0.1:7447"), Some("10.0.0.1:7447"));
        assert_eq!(tls_address("tcp/10.0.0.1:7447"), None);
    }
}

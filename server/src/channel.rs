//! A client's connection to a `driveline serve`: one HTTP/2 connection that takes large frames,
//! as the channel of the generated `DrivelineEnvClient`.
//!
//! tonic's `Channel` keeps HTTP/2's default limit of 16 KiB on the frames the server may send (its
//! `Endpoint` has no setting for it), so a step response of 1 024 instances (136 KB) arrived in
//! nine frames: nine writes on the server, each a segment that wakes the client on loopback. This
//! connection takes frames of up to [`MAX_FRAME`], so a step's response is one write. The
//! extension's native `StepStream` client, the Rust example client and the gRPC tests use it.

use std::future::Future;
use std::pin::Pin;
use std::sync::Arc;
use std::task::{Context, Poll};
use std::time::Duration;

use hyper::client::conn::http2::{Builder, SendRequest};
use hyper_util::rt::{TokioExecutor, TokioIo, TokioTimer};
use tokio::io::{AsyncRead, AsyncWrite};
use tokio::net::TcpStream;
use tokio_rustls::TlsConnector;
use tokio_rustls::rustls::pki_types::pem::PemObject;
use tokio_rustls::rustls::pki_types::{CertificateDer, ServerName};
use tokio_rustls::rustls::{ClientConfig, RootCertStore, crypto};
use tonic::Status;
use tonic::body::Body;

use crate::proto::driveline_env_client::DrivelineEnvClient;

/// Largest HTTP/2 frame the client accepts [bytes]. A step response of 1 024 TipIn instances is
/// 136 KB and one of 4 096 is 545 KB (the server sends at most 400 KB at a time), so a step is
/// one or two frames.
pub const MAX_FRAME: u32 = 1 << 20;

/// How a connection trusts the server: TLS trusting `ca_pem` (PEM certificates), or the system's
/// roots when it is `None`.
#[derive(Clone, Debug, Default)]
pub struct Tls {
    pub ca_pem: Option<Vec<u8>>,
}

/// One HTTP/2 connection as a gRPC channel. Cloning shares the connection. Requests after the
/// connection is lost fail with `UNAVAILABLE` (there is no reconnecting: a batch lives in the
/// server process it was created in).
#[derive(Clone, Debug)]
pub struct H2Channel {
    send: SendRequest<Body>,
}

/// A client of the service over one [`H2Channel`].
pub type Client = DrivelineEnvClient<H2Channel>;

fn unavailable(e: hyper::Error) -> Status {
    let cause = std::error::Error::source(&e).map(|c| format!(": {c}")).unwrap_or_default();
    Status::unavailable(format!("connection to the driveline server: {e}{cause}"))
}

impl tower::Service<http::Request<Body>> for H2Channel {
    type Response = http::Response<hyper::body::Incoming>;
    type Error = Status;
    type Future = Pin<Box<dyn Future<Output = Result<Self::Response, Status>> + Send>>;

    /// Always ready: HTTP/2 takes requests for as long as the connection lives, and a lost one
    /// fails in [`H2Channel::call`] as `UNAVAILABLE` (tonic reports readiness errors as `UNKNOWN`).
    fn poll_ready(&mut self, _: &mut Context<'_>) -> Poll<Result<(), Status>> {
        Poll::Ready(Ok(()))
    }

    fn call(&mut self, mut req: http::Request<Body>) -> Self::Future {
        const AGENT: &str = concat!("driveline/", env!("CARGO_PKG_VERSION"));
        req.headers_mut().insert(http::header::USER_AGENT, http::HeaderValue::from_static(AGENT));
        let response = self.send.send_request(req);
        Box::pin(async move { response.await.map_err(unavailable) })
    }
}

/// Why [`connect`] failed.
#[derive(Debug, thiserror::Error)]
pub enum ConnectError {
    /// The address is not `host:port`.
    #[error("address {0:?} is not HOST:PORT")]
    Address(String),
    /// TCP, TLS or the HTTP/2 handshake failed, or took longer than the timeout.
    #[error("{0}")]
    Unreachable(String),
}

/// Connects to the server at `address` (`host:port`) within `timeout`, over TLS when `tls` is
/// given (the server's name checked against `host`). The connection's task runs on the calling
/// runtime.
pub async fn connect(address: &str, tls: Option<&Tls>, timeout: Duration) -> Result<Client, ConnectError> {
    let scheme = if tls.is_some() { "https" } else { "http" };
    let bad = || ConnectError::Address(address.to_owned());
    let origin: http::Uri = format!("{scheme}://{address}").parse().map_err(|_| bad())?;
    // The whole address is the authority (no path or query), with a host and a port.
    let authority = origin.authority().filter(|a| a.as_str() == address && a.port_u16().is_some());
    let host = authority.map(|a| a.host()).filter(|h| !h.is_empty()).ok_or_else(bad)?;
    let attempt = tokio::time::timeout(timeout, async {
        let tcp = TcpStream::connect(address).await.map_err(|e| format!("connecting to {address}: {e}"))?;
        // Lock-step exchanges: every message is awaited by the other side.
        tcp.set_nodelay(true).map_err(|e| format!("{address}: {e}"))?;
        match tls {
            None => handshake(tcp).await,
            Some(tls) => {
                // An IPv6 host comes in brackets.
                let name = host.trim_start_matches('[').trim_end_matches(']').to_owned();
                let name = ServerName::try_from(name).map_err(|e| format!("server name {host:?}: {e}"))?;
                let stream = TlsConnector::from(Arc::new(tls_config(tls)?))
                    .connect(name, tcp)
                    .await
                    .map_err(|e| format!("TLS handshake with {address}: {e}"))?;
                handshake(stream).await
            }
        }
    })
    .await;
    let send = match attempt {
        Ok(handshaken) => handshaken.map_err(ConnectError::Unreachable)?,
        Err(_) => {
            let waited = timeout.as_secs_f64();
            return Err(ConnectError::Unreachable(format!("connecting to {address}: no answer within {waited:.1} s")));
        }
    };
    Ok(DrivelineEnvClient::with_origin(H2Channel { send }, origin))
}

async fn handshake<T>(io: T) -> Result<SendRequest<Body>, String>
where
    T: AsyncRead + AsyncWrite + Unpin + Send + 'static,
{
    let (send, connection) = Builder::new(TokioExecutor::new())
        .timer(TokioTimer::new())
        .max_frame_size(MAX_FRAME)
        .handshake(TokioIo::new(io))
        .await
        .map_err(|e| format!("HTTP/2 handshake: {e}"))?;
    // Its end (the server gone, the channel dropped) shows in the requests' errors.
    tokio::spawn(async move {
        let _ = connection.await;
    });
    Ok(send)
}

fn tls_config(tls: &Tls) -> Result<ClientConfig, String> {
    let mut roots = RootCertStore::empty();
    match &tls.ca_pem {
        Some(pem) => {
            for cert in CertificateDer::pem_slice_iter(pem) {
                let cert = cert.map_err(|e| format!("CA certificate: {e}"))?;
                roots.add(cert).map_err(|e| format!("CA certificate: {e}"))?;
            }
            if roots.is_empty() {
                return Err("CA certificate: no certificate in the PEM data".into());
            }
        }
        None => {
            let found = rustls_native_certs::load_native_certs();
            // Certificates the store cannot parse are skipped, as tonic's native roots do.
            roots.add_parsable_certificates(found.certs);
            if roots.is_empty() {
                return Err(format!("no system root certificates found ({} errors)", found.errors.len()));
            }
        }
    }
    // ring, as tonic's `tls-ring` server and channel use (deprecated only for its lack of
    // post-quantum key exchange; aws-lc-rs, which has it, needs a C and assembler build).
    #[allow(deprecated)]
    let provider = crypto::ring::default_provider();
    let mut config = ClientConfig::builder_with_provider(Arc::new(provider))
        .with_safe_default_protocol_versions()
        .map_err(|e| format!("TLS: {e}"))?
        .with_root_certificates(roots)
        .with_no_client_auth();
    config.alpn_protocols = vec![b"h2".to_vec()];
    Ok(config)
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::AsyncReadExt;

    const SETTINGS: u8 = 0x4;
    const SETTINGS_MAX_FRAME_SIZE: u16 = 0x5;

    /// The client's first SETTINGS frame offers frames of up to [`MAX_FRAME`] (read off the wire
    /// by a listener that speaks no further).
    #[tokio::test(flavor = "current_thread")]
    async fn the_client_takes_large_frames() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = listener.local_addr().unwrap().to_string();
        let client = tokio::spawn(async move { connect(&address, None, Duration::from_secs(5)).await });
        let (mut conn, _) = listener.accept().await.unwrap();
        let mut preface = [0u8; 24];
        conn.read_exact(&mut preface).await.unwrap();
        assert_eq!(&preface, b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n");
        let mut head = [0u8; 9];
        conn.read_exact(&mut head).await.unwrap();
        assert_eq!(head[3], SETTINGS, "the preface is followed by the client's SETTINGS");
        let len = usize::from(head[0]) << 16 | usize::from(head[1]) << 8 | usize::from(head[2]);
        let mut payload = vec![0u8; len];
        conn.read_exact(&mut payload).await.unwrap();
        let settings: Vec<(u16, u32)> = payload
            .chunks_exact(6)
            .map(|s| (u16::from_be_bytes([s[0], s[1]]), u32::from_be_bytes([s[2], s[3], s[4], s[5]])))
            .collect();
        assert!(settings.contains(&(SETTINGS_MAX_FRAME_SIZE, MAX_FRAME)), "{settings:?}");
        // The handshake does not wait for the server's SETTINGS; a request finds the server gone.
        drop(conn);
        let mut client = client.await.unwrap().unwrap();
        let request = crate::proto::GetSpecRequest { task: "TipIn-v0".into(), config: None };
        let e = client.get_spec(request).await.unwrap_err();
        assert_eq!(e.code(), tonic::Code::Unavailable, "{e}");
    }

    #[tokio::test(flavor = "current_thread")]
    async fn addresses_are_host_and_port() {
        let bad = [
            "localhost",
            "http://localhost:50051",
            "localhost:50051/x",
            "localhost:1?x",
            ":50051",
            "localhost:port",
            "",
        ];
        for bad in bad {
            match connect(bad, None, Duration::from_secs(1)).await {
                Err(ConnectError::Address(a)) => assert_eq!(a, bad),
                other => panic!("{bad:?}: {:?}", other.map(|_| ())),
            }
        }
    }

    /// A port nothing listens on, a TLS handshake with a plaintext listener that never answers
    /// within the timeout, and a CA file without certificates are each `Unreachable` with a cause.
    #[tokio::test(flavor = "current_thread")]
    async fn failures_to_connect_say_why() {
        let closed = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap().local_addr().unwrap().to_string();
        let e = connect(&closed, None, Duration::from_secs(5)).await.map(|_| ()).unwrap_err();
        assert!(matches!(&e, ConnectError::Unreachable(m) if m.contains(&closed)), "{e}");

        let silent = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let address = silent.local_addr().unwrap().to_string();
        let tls = Tls { ca_pem: Some(include_bytes!("../../tests/data/tls/server.crt").to_vec()) };
        let e = connect(&address, Some(&tls), Duration::from_millis(200)).await.map(|_| ()).unwrap_err();
        assert!(e.to_string().contains("no answer within 0.2 s"), "{e}");

        let empty = Tls { ca_pem: Some(b"not a certificate".to_vec()) };
        let e = connect(&address, Some(&empty), Duration::from_secs(1)).await.map(|_| ()).unwrap_err();
        assert!(e.to_string().contains("no certificate"), "{e}");
    }
}

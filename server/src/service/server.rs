//! `driveline serve`: the tonic server with health checking, reflection (v1 and v1alpha), idle
//! expiry and graceful shutdown.

use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Duration;

use tokio_stream::StreamExt;
use tokio_stream::wrappers::TcpListenerStream;

use super::{DrivelineService, Registry};
use crate::proto::driveline_env_server::DrivelineEnvServer;

/// Server settings (the flags of `driveline serve`).
#[derive(Clone, Debug)]
pub struct ServeOptions {
    /// Address to bind (default 127.0.0.1:50051: loopback only).
    pub listen: SocketAddr,
    /// Largest total number of instances over all batches.
    pub max_envs: usize,
    /// Batches unused for this long are freed.
    pub idle_timeout: Duration,
    /// Physics worker threads shared by all batches.
    pub threads: usize,
    /// Largest request or response message [bytes].
    pub max_message_bytes: usize,
    /// With a token, every `DrivelineEnv` call must carry `authorization: Bearer TOKEN`
    /// (`UNAUTHENTICATED` otherwise); health checking and reflection stay open.
    pub auth_token: Option<String>,
    /// TLS (rustls): the server's PEM certificate chain and private key.
    pub tls: Option<TlsIdentity>,
}

/// A server certificate chain and its key, PEM encoded (`--tls-cert`, `--tls-key`).
#[derive(Clone)]
pub struct TlsIdentity {
    pub cert_pem: Vec<u8>,
    pub key_pem: Vec<u8>,
}

impl std::fmt::Debug for TlsIdentity {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        // Never print the key.
        f.debug_struct("TlsIdentity").field("cert_pem", &format!("{} bytes", self.cert_pem.len())).finish()
    }
}

impl Default for ServeOptions {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 50051)),
            max_envs: 1 << 20,
            idle_timeout: Duration::from_secs(600),
            threads: std::thread::available_parallelism().map_or(1, |p| p.get()),
            max_message_bytes: 64 << 20,
            auth_token: None,
            tls: None,
        }
    }
}

/// Binds, prints `listening on ADDR` (the actual port when 0 was asked for), and serves until
/// `shutdown` resolves; in-flight calls are drained before returning.
pub async fn serve(
    opts: ServeOptions,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let listener = tokio::net::TcpListener::bind(opts.listen).await?;
    serve_on(listener, opts, shutdown).await
}

/// As [`serve`], on a listener the caller has bound (tests bind port 0 and read the address).
pub async fn serve_on(
    listener: tokio::net::TcpListener,
    opts: ServeOptions,
    shutdown: impl std::future::Future<Output = ()> + Send,
) -> Result<(), Box<dyn std::error::Error + Send + Sync>> {
    let local = listener.local_addr()?;
    let registry = Arc::new(
        Registry::new(opts.max_envs, opts.idle_timeout, opts.threads).with_max_message_bytes(opts.max_message_bytes),
    );
    let service = DrivelineService::new(registry.clone());
    let shutdown = {
        let service = service.clone();
        async move {
            shutdown.await;
            service.stop_streams();
        }
    };

    let (health_reporter, health) = tonic_health::server::health_reporter();
    health_reporter.set_serving::<DrivelineEnvServer<DrivelineService>>().await;
    let reflection_v1 = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1()?;
    let reflection_v1alpha = tonic_reflection::server::Builder::configure()
        .register_encoded_file_descriptor_set(crate::proto::FILE_DESCRIPTOR_SET)
        .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
        .build_v1alpha()?;

    // Free idle batches in the background.
    let reaper = {
        let registry = registry.clone();
        let every = (opts.idle_timeout / 4).clamp(Duration::from_millis(50), Duration::from_secs(5));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tick.tick().await;
                registry.expire();
            }
        })
    };

    let svc = DrivelineEnvServer::new(service)
        .max_decoding_message_size(opts.max_message_bytes)
        .max_encoding_message_size(opts.max_message_bytes);
    let svc = tonic::service::interceptor::InterceptedService::new(svc, BearerAuth::new(opts.auth_token.clone()));

    // Disable Nagle on every accepted connection: small lock-step messages must not wait for
    // the peer's delayed ACK (40 ms on Linux). Closed, a connection lingers (see `linger`).
    let incoming = TcpListenerStream::new(listener).map(|conn| {
        conn.map(|c| {
            let _ = c.set_nodelay(true);
            super::linger::Lingering::new(c)
        })
    });
    let mut builder = tonic::transport::Server::builder()
        // Large action tensors in one frame, as the crate's client takes large responses
        // (`channel::MAX_FRAME`); a client offering less is sent frames of its size.
        .max_frame_size(crate::channel::MAX_FRAME)
        .layer(tower::util::MapResponseLayer::new(too_large_is_resource_exhausted));
    if let Some(id) = &opts.tls {
        let identity = tonic::transport::Identity::from_pem(&id.cert_pem, &id.key_pem);
        builder = builder
            .tls_config(tonic::transport::ServerTlsConfig::new().identity(identity))
            .map_err(|e| format!("TLS certificate or key: {e}"))?;
    }
    println!("driveline serve: listening on {local}{}", if opts.tls.is_some() { " (TLS)" } else { "" });
    use std::io::Write;
    let _ = std::io::stdout().flush();
    let result = builder
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(svc)
        .serve_with_incoming_shutdown(incoming, shutdown)
        .await;
    reaper.abort();
    result?;
    Ok(())
}

/// tonic answers a message above the size limit with `OUT_OF_RANGE`; gRPC's convention (and
/// this service's contract) is `RESOURCE_EXHAUSTED`, like every other limit here.
fn too_large_is_resource_exhausted(mut resp: http::Response<tonic::body::Body>) -> http::Response<tonic::body::Body> {
    let h = resp.headers_mut();
    let out_of_range = h.get("grpc-status").is_some_and(|v| v.as_bytes() == b"11");
    let too_large = h
        .get("grpc-message")
        .and_then(|m| m.to_str().ok())
        .is_some_and(|m| m.contains("length too large") || m.contains("length%20too%20large"));
    if out_of_range && too_large {
        h.insert("grpc-status", http::HeaderValue::from_static("8"));
    }
    resp
}

/// The bearer-token check of `--auth-token-file` (a pass-through without a token).
#[derive(Clone)]
struct BearerAuth {
    expected: Option<Arc<[u8]>>,
}

impl BearerAuth {
    fn new(token: Option<String>) -> Self {
        Self { expected: token.map(|t| format!("Bearer {t}").into_bytes().into()) }
    }
}

impl tonic::service::Interceptor for BearerAuth {
    fn call(&mut self, req: tonic::Request<()>) -> Result<tonic::Request<()>, tonic::Status> {
        let Some(expected) = &self.expected else { return Ok(req) };
        let given = req.metadata().get("authorization").map(|v| v.as_bytes()).unwrap_or_default();
        if constant_time_eq(given, expected) {
            Ok(req)
        } else if given.is_empty() {
            Err(tonic::Status::unauthenticated("this server needs `authorization: Bearer TOKEN` metadata"))
        } else {
            Err(tonic::Status::unauthenticated("wrong bearer token"))
        }
    }
}

/// Equality whose time does not depend on where the inputs differ (only on their lengths).
fn constant_time_eq(a: &[u8], b: &[u8]) -> bool {
    a.len() == b.len() && a.iter().zip(b).fold(0u8, |acc, (x, y)| acc | (x ^ y)) == 0
}

/// Resolves on SIGINT or SIGTERM.
pub async fn shutdown_signal() {
    let ctrl_c = tokio::signal::ctrl_c();
    #[cfg(unix)]
    {
        let mut term = match tokio::signal::unix::signal(tokio::signal::unix::SignalKind::terminate()) {
            Ok(s) => s,
            Err(_) => {
                let _ = ctrl_c.await;
                return;
            }
        };
        tokio::select! {
            _ = ctrl_c => {},
            _ = term.recv() => {},
        }
    }
    #[cfg(not(unix))]
    {
        let _ = ctrl_c.await;
    }
}

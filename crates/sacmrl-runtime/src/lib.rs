//! What every sacmrl service process shares: logging set-up ([`logging`]: the role on every
//! line, text or JSON), the shutdown signal (SIGTERM and
//! SIGINT, owned by tokio), the ready file a supervisor waits for, and client channels with the
//! project's message-size limits.
//!
//! Design decisions:
//! - A service binds its listener first (port 0 allowed) and only then writes its ready file
//!   (JSON with the bound address and pid), atomically, so a supervisor never reads half a file
//!   and never races for ports.
//! - Shutdown is one `watch` channel: every task of a process sees the same signal.
//! - The ready file also carries the bound Prometheus `/metrics` address (`metrics_addr`,
//!   absent when the endpoint is off), so supervisors and tests find it with port 0 too.
//! - TLS and bearer tokens of every server and client live in [`security`]: one table of roles
//!   per RPC, one tower layer in front of every server, one client channel type ([`Channel`]).

pub mod argv;
pub mod logging;
pub mod net;
pub mod security;

pub use logging::{LOG_FORMAT_ENV, LogArgs, LogFormat, init_tracing, pass_log_format};

use std::net::SocketAddr;
use std::path::Path;
use std::time::Duration;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};
use tokio::sync::watch;

/// Written by a service once it listens.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct ReadyFile {
    /// `scheduler`, `learner`, ...
    pub role: String,
    /// The bound gRPC address.
    pub addr: String,
    /// The process id.
    pub pid: u32,
    /// The bound Prometheus `/metrics` address, when the endpoint is on.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub metrics_addr: Option<String>,
}

/// Writes `path` atomically and durably ([`sacmrl_fs::write_atomic`]: a unique temporary
/// file, fsync, rename, fsync of the directory), so concurrent writers of one file never share
/// a temporary and a crash leaves the old file or the new one.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    sacmrl_fs::write_atomic(path, bytes).with_context(|| format!("writing {}", path.display()))
}

/// [`write_atomic`] with mode 0600 from creation on (tokens, keys, the discovery file).
pub fn write_atomic_private(path: &Path, bytes: &[u8]) -> anyhow::Result<()> {
    sacmrl_fs::write_atomic_private(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}

/// Writes the ready file of `role` listening on `addr`.
pub fn write_ready_file(path: &Path, role: &str, addr: SocketAddr) -> anyhow::Result<()> {
    write_ready_file_with_metrics(path, role, addr, None)
}

/// Writes the ready file of `role` listening on `addr`, with its metrics endpoint's address.
pub fn write_ready_file_with_metrics(
    path: &Path,
    role: &str,
    addr: SocketAddr,
    metrics: Option<SocketAddr>,
) -> anyhow::Result<()> {
    let ready = ReadyFile {
        role: role.into(),
        addr: addr.to_string(),
        pid: std::process::id(),
        metrics_addr: metrics.map(|m| m.to_string()),
    };
    write_atomic(path, serde_json::to_string(&ready)?.as_bytes())
}

/// A shutdown signal shared by all tasks of a process: `true` once SIGTERM or SIGINT arrived
/// (or [`Shutdown::trigger`] was called).
#[derive(Debug, Clone)]
pub struct Shutdown {
    tx: watch::Sender<bool>,
    rx: watch::Receiver<bool>,
}

impl Default for Shutdown {
    fn default() -> Self {
        Self::new()
    }
}

impl Shutdown {
    pub fn new() -> Self {
        let (tx, rx) = watch::channel(false);
        Self { tx, rx }
    }

    /// Starts a task that triggers on SIGTERM or SIGINT. Needs a tokio runtime.
    pub fn on_signals(&self) -> anyhow::Result<()> {
        use tokio::signal::unix::{SignalKind, signal};
        let mut term = signal(SignalKind::terminate()).context("installing SIGTERM handler")?;
        let mut int = signal(SignalKind::interrupt()).context("installing SIGINT handler")?;
        let me = self.clone();
        tokio::spawn(async move {
            tokio::select! {
                _ = term.recv() => tracing::info!("SIGTERM: shutting down"),
                _ = int.recv() => tracing::info!("SIGINT: shutting down"),
            }
            me.trigger();
        });
        Ok(())
    }

    /// A shutdown triggered by SIGTERM or SIGINT, watched by a thread of its own (for processes
    /// whose main thread is not inside a tokio runtime).
    pub fn with_signal_thread() -> anyhow::Result<Self> {
        let me = Self::new();
        let s = me.clone();
        let (tx, rx) = std::sync::mpsc::channel();
        std::thread::Builder::new()
            .name("signals".into())
            .spawn(move || {
                let rt = match tokio::runtime::Builder::new_current_thread()
                    .enable_all()
                    .build()
                {
                    Ok(rt) => rt,
                    Err(e) => {
                        let _ = tx.send(Err(anyhow::anyhow!("signal runtime: {e}")));
                        return;
                    }
                };
                rt.block_on(async move {
                    let r = s.on_signals();
                    let ok = r.is_ok();
                    let _ = tx.send(r);
                    if ok {
                        s.wait().await;
                    }
                });
            })?;
        rx.recv().context("signal thread")??;
        Ok(me)
    }

    pub fn trigger(&self) {
        let _ = self.tx.send(true);
    }

    pub fn is_triggered(&self) -> bool {
        *self.rx.borrow()
    }

    /// Resolves once triggered.
    pub async fn wait(&self) {
        let mut rx = self.rx.clone();
        let _ = rx.wait_for(|&v| v).await;
    }
}

/// Every sacmrl client's channel: a tonic channel (TLS when on) whose requests carry the
/// bearer token ([`security::BearerToken`]).
pub type Channel = tonic::service::interceptor::InterceptedService<
    tonic::transport::Channel,
    security::BearerToken,
>;

/// A lazily connecting channel to `addr` ("host:port" or a URI) with connect and request
/// timeouts, TLS and the bearer token of `security`; it reconnects by itself after the server
/// comes back.
pub fn channel(addr: &str, security: &security::ClientSecurity) -> anyhow::Result<Channel> {
    let endpoint = security
        .endpoint(addr)?
        .connect_timeout(Duration::from_secs(2))
        .tcp_nodelay(true)
        .http2_keep_alive_interval(Duration::from_secs(10))
        .keep_alive_while_idle(true);
    Ok(tonic::service::interceptor::InterceptedService::new(
        endpoint.connect_lazy(),
        security.interceptor(),
    ))
}

/// Binds a TCP listener (port 0 picks a free port) and returns it with its address.
pub async fn bind(addr: &str) -> anyhow::Result<(tokio::net::TcpListener, SocketAddr)> {
    let listener = tokio::net::TcpListener::bind(addr)
        .await
        .with_context(|| format!("binding {addr}"))?;
    let local = listener.local_addr()?;
    Ok((listener, local))
}

/// The health service with `services` marked serving.
pub async fn health_service(
    services: &[&str],
) -> tonic_health::pb::health_server::HealthServer<impl tonic_health::pb::health_server::Health> {
    health_service_with_reporter(services).await.1
}

/// [`health_service`] and its reporter, to turn the services to NOT_SERVING later
/// ([`set_not_serving`]).
pub async fn health_service_with_reporter(
    services: &[&str],
) -> (
    tonic_health::server::HealthReporter,
    tonic_health::pb::health_server::HealthServer<impl tonic_health::pb::health_server::Health>,
) {
    let (reporter, server) = tonic_health::server::health_reporter();
    for s in services {
        reporter
            .set_service_status(*s, tonic_health::ServingStatus::Serving)
            .await;
    }
    reporter
        .set_service_status("", tonic_health::ServingStatus::Serving)
        .await;
    (reporter, server)
}

/// Marks `services` and the whole server (`""`) NOT_SERVING.
pub async fn set_not_serving(reporter: &tonic_health::server::HealthReporter, services: &[&str]) {
    for s in services.iter().copied().chain([""]) {
        reporter
            .set_service_status(s, tonic_health::ServingStatus::NotServing)
            .await;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ready_file_names_role_address_process_and_metrics() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("ready.json");
        let addr: SocketAddr = "127.0.0.1:50051".parse().unwrap();
        let metrics: SocketAddr = "127.0.0.1:9100".parse().unwrap();
        write_ready_file_with_metrics(&path, "scheduler", addr, Some(metrics)).unwrap();
        let ready: ReadyFile =
            serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
        assert_eq!(
            ready,
            ReadyFile {
                role: "scheduler".into(),
                addr: "127.0.0.1:50051".into(),
                pid: std::process::id(),
                metrics_addr: Some("127.0.0.1:9100".into()),
            }
        );
        // Without a metrics endpoint the key is left out, and the file is replaced whole.
        write_ready_file(&path, "learner", addr).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.contains("metrics_addr"), "{text}");
        let ready: ReadyFile = serde_json::from_str(&text).unwrap();
        assert_eq!(ready.role, "learner");
        assert_eq!(ready.metrics_addr, None);
    }

    /// Every clone sees the trigger, and every waiter wakes, including one that starts waiting
    /// after it.
    #[test]
    fn shutdown_reaches_every_clone_and_waiter() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let shutdown = Shutdown::new();
            let clones: Vec<Shutdown> = (0..3).map(|_| shutdown.clone()).collect();
            assert!(clones.iter().all(|s| !s.is_triggered()));
            let waiters: Vec<_> = clones
                .iter()
                .cloned()
                .map(|s| tokio::spawn(async move { s.wait().await }))
                .collect();
            tokio::task::yield_now().await;
            shutdown.trigger();
            for w in waiters {
                tokio::time::timeout(Duration::from_secs(5), w)
                    .await
                    .expect("a waiter woke")
                    .unwrap();
            }
            assert!(clones.iter().all(Shutdown::is_triggered));
            tokio::time::timeout(Duration::from_secs(5), clones[0].wait())
                .await
                .expect("waiting after the trigger returns at once");
        });
    }

    #[test]
    fn bind_port_zero_picks_a_free_port() {
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap();
        rt.block_on(async {
            let (_listener, addr) = bind("127.0.0.1:0").await.unwrap();
            assert!(addr.ip().is_loopback());
            assert_ne!(addr.port(), 0);
            // The port is taken while the listener lives.
            assert!(bind(&addr.to_string()).await.is_err());
        });
    }
}

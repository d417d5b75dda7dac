//! Prometheus metrics of the sacmrl services: the metric families of each role
//! ([`LearnerMetrics`], [`SchedulerMetrics`], [`WorkerMetrics`]) and the `/metrics` HTTP endpoint
//! ([`serve`]) that exposes them in the Prometheus text format.
//!
//! Design decisions:
//! - Every metric name lives in this crate, in one table per role ([`LearnerMetrics::NAMES`]
//!   and friends), so the deploy files (recording rules, dashboards) can be checked against the
//!   code by a test. Names carry the `sacmrl_` prefix, base units (`_bytes`, `_seconds`) and
//!   `_total` on counters; every label has a small, fixed set of values (outcome, transport,
//!   reject reason, loss kind, CEM dimension name).
//! - One [`prometheus::Registry`] per process, no global default registry: tests can build many.
//! - Values a service already keeps (scheduler lease counters, the learner's connected workers
//!   and queue depth) are copied into the registry at scrape time through a `refresh` hook given
//!   to [`serve`], so the hot paths are not touched and there is one source of truth. Counters
//!   restored from a state file are raised to the restored total ([`raise_to`]); they never go
//!   down.
//! - The endpoint is a small axum server on the service's tokio runtime. Port 0 is allowed; the
//!   bound address is returned so the service can write it into its ready file.
//! - Metrics never take a process down: a failing encoder answers 500 and logs.

mod learner;
mod scheduler;
mod worker;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;

use prometheus::{Encoder as _, IntCounter, Registry, TextEncoder};

pub use learner::{LOSS_KINDS, LearnerMetrics, OUTCOMES, REJECT_REASONS, TRANSPORTS};
pub use prometheus;
pub use scheduler::{SchedulerCounts, SchedulerMetrics};
pub use worker::WorkerMetrics;

/// Errors of this crate.
#[derive(Debug, thiserror::Error)]
pub enum MetricsError {
    /// A metric could not be created or registered (bad name, duplicate).
    #[error("metric `{name}`: {source}")]
    Register {
        name: String,
        #[source]
        source: prometheus::Error,
    },
    /// The metrics listen address could not be bound.
    #[error("binding the metrics address `{addr}`: {source}")]
    Bind {
        addr: String,
        #[source]
        source: std::io::Error,
    },
    /// Encoding the registry failed.
    #[error("encoding metrics: {0}")]
    Encode(#[from] prometheus::Error),
}

/// A hook run before each scrape (copies values the service keeps elsewhere into the registry).
pub type Refresh = Arc<dyn Fn() + Send + Sync>;

/// The value of `--metrics-listen` that turns the endpoint off.
pub const OFF: &str = "off";

/// Default metrics address of the scheduler.
pub const DEFAULT_SCHEDULER_METRICS_ADDR: &str = "127.0.0.1:9101";
/// Default metrics address of the learner.
pub const DEFAULT_LEARNER_METRICS_ADDR: &str = "127.0.0.1:9102";
/// Port a worker in a container listens on when told to (workers are off by default).
pub const DEFAULT_WORKER_METRICS_PORT: u16 = 9103;

/// Whether a `--metrics-listen` value turns the endpoint off (`off` or empty).
pub fn is_off(listen: &str) -> bool {
    listen.is_empty() || listen.eq_ignore_ascii_case(OFF)
}

pub(crate) fn register<C: prometheus::core::Collector + Clone + 'static>(
    registry: &Registry,
    name: &str,
    made: Result<C, prometheus::Error>,
) -> Result<C, MetricsError> {
    let wrap = |source| MetricsError::Register {
        name: name.to_string(),
        source,
    };
    let c = made.map_err(wrap)?;
    registry.register(Box::new(c.clone())).map_err(wrap)?;
    Ok(c)
}

/// Raises a counter to `total` (a total kept elsewhere, possibly restored from a state file);
/// a lower `total` leaves it as it is, so the counter never goes down.
pub fn raise_to(counter: &IntCounter, total: u64) {
    let now = counter.get();
    if total > now {
        counter.inc_by(total - now);
    }
}

/// The registry in the Prometheus text format (version 0.0.4).
pub fn encode(registry: &Registry) -> Result<String, MetricsError> {
    let mut buf = Vec::new();
    TextEncoder::new().encode(&registry.gather(), &mut buf)?;
    Ok(String::from_utf8_lossy(&buf).into_owned())
}

#[derive(Clone)]
struct Endpoint {
    registry: Registry,
    refresh: Option<Refresh>,
}

async fn metrics_handler(
    axum::extract::State(ep): axum::extract::State<Endpoint>,
) -> axum::response::Response {
    use axum::response::IntoResponse as _;
    if let Some(r) = &ep.refresh {
        r();
    }
    match encode(&ep.registry) {
        Ok(text) => (
            [(
                axum::http::header::CONTENT_TYPE,
                "text/plain; version=0.0.4; charset=utf-8",
            )],
            text,
        )
            .into_response(),
        Err(e) => {
            tracing::warn!("encoding metrics: {e}");
            (axum::http::StatusCode::INTERNAL_SERVER_ERROR, e.to_string()).into_response()
        }
    }
}

/// Binds `listen` (port 0 picks a free port) and serves `GET /metrics` (and `GET /` with a
/// pointer to it) on the current tokio runtime until `shutdown` resolves. Returns the bound
/// address and the server task.
pub async fn serve(
    listen: &str,
    registry: Registry,
    refresh: Option<Refresh>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(SocketAddr, tokio::task::JoinHandle<()>), MetricsError> {
    let bind_err = |source| MetricsError::Bind {
        addr: listen.to_string(),
        source,
    };
    let listener = tokio::net::TcpListener::bind(listen)
        .await
        .map_err(bind_err)?;
    let addr = listener.local_addr().map_err(bind_err)?;
    let app = axum::Router::new()
        .route("/metrics", axum::routing::get(metrics_handler))
        .route(
            "/",
            axum::routing::get(|| async { "sacmrl metrics: GET /metrics\n" }),
        )
        .with_state(Endpoint { registry, refresh });
    let task = tokio::spawn(async move {
        if let Err(e) = axum::serve(listener, app)
            .with_graceful_shutdown(shutdown)
            .await
        {
            tracing::warn!("metrics server: {e}");
        }
    });
    tracing::info!(%addr, "metrics listening on http://{addr}/metrics");
    Ok((addr, task))
}

/// Starts the endpoint for a `--metrics-listen` value: `None` means the role's `default`, which
/// is best effort (a busy default port logs a warning and runs without metrics); an address
/// given explicitly must bind; `off` turns the endpoint off. Returns the bound address.
pub async fn serve_flag(
    flag: Option<&str>,
    default: Option<&str>,
    registry: Registry,
    refresh: Option<Refresh>,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<Option<SocketAddr>, MetricsError> {
    let (listen, explicit) = match (flag, default) {
        (Some(f), _) => (f, true),
        (None, Some(d)) => (d, false),
        (None, None) => return Ok(None),
    };
    if is_off(listen) {
        return Ok(None);
    }
    match serve(listen, registry, refresh, shutdown).await {
        Ok((addr, _task)) => Ok(Some(addr)),
        Err(e) if !explicit => {
            tracing::warn!("{e}; running without a metrics endpoint (set --metrics-listen)");
            Ok(None)
        }
        Err(e) => Err(e),
    }
}

/// Asserts that `registry` holds exactly the metric families `names` (each role's `NAMES`, which
/// the deploy/ configs are checked against).
#[cfg(test)]
pub(crate) fn assert_registers_exactly(registry: &Registry, names: &[&str]) {
    let mut got: Vec<String> = registry
        .gather()
        .iter()
        .map(|f| f.name().to_string())
        .collect();
    got.sort();
    let mut want: Vec<String> = names.iter().map(|s| s.to_string()).collect();
    want.sort();
    assert_eq!(got, want);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn raise_to_never_lowers_a_counter() {
        let c = IntCounter::new("sacmrl_test_total", "test").unwrap();
        raise_to(&c, 5);
        assert_eq!(c.get(), 5);
        raise_to(&c, 3);
        assert_eq!(c.get(), 5);
        raise_to(&c, 9);
        assert_eq!(c.get(), 9);
    }

    #[test]
    fn off_values() {
        assert!(is_off("off") && is_off("OFF") && is_off(""));
        assert!(!is_off("127.0.0.1:0"));
    }

    #[test]
    fn a_duplicate_name_is_an_error_naming_the_metric() {
        let r = Registry::new();
        register(
            &r,
            "sacmrl_dup_total",
            IntCounter::new("sacmrl_dup_total", "a"),
        )
        .unwrap();
        let e = register(
            &r,
            "sacmrl_dup_total",
            IntCounter::new("sacmrl_dup_total", "b"),
        )
        .unwrap_err();
        assert!(e.to_string().contains("sacmrl_dup_total"), "{e}");
    }

    #[tokio::test(flavor = "current_thread")]
    async fn the_endpoint_serves_the_text_format_and_runs_the_refresh_hook() {
        use tokio::io::{AsyncReadExt as _, AsyncWriteExt as _};
        let r = Registry::new();
        let g = register(
            &r,
            "sacmrl_test_gauge",
            prometheus::IntGauge::new("sacmrl_test_gauge", "test"),
        )
        .unwrap();
        let g2 = g.clone();
        let refresh: Refresh = Arc::new(move || g2.set(42));
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let (addr, task) = serve("127.0.0.1:0", r, Some(refresh), async move {
            let _ = rx.await;
        })
        .await
        .unwrap();
        let mut s = tokio::net::TcpStream::connect(addr).await.unwrap();
        s.write_all(b"GET /metrics HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n")
            .await
            .unwrap();
        let mut body = String::new();
        s.read_to_string(&mut body).await.unwrap();
        assert!(body.starts_with("HTTP/1.1 200"), "{body}");
        assert!(body.contains("text/plain; version=0.0.4"), "{body}");
        assert!(body.contains("sacmrl_test_gauge 42"), "{body}");
        let _ = tx.send(());
        task.await.unwrap();
    }

    #[tokio::test(flavor = "current_thread")]
    async fn a_busy_default_port_is_not_fatal_but_an_explicit_one_is() {
        let l = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let busy = l.local_addr().unwrap().to_string();
        let got = serve_flag(None, Some(&busy), Registry::new(), None, async {})
            .await
            .unwrap();
        assert!(got.is_none());
        let e = serve_flag(Some(&busy), None, Registry::new(), None, async {})
            .await
            .unwrap_err();
        assert!(e.to_string().contains(&busy), "{e}");
        let off = serve_flag(Some("off"), None, Registry::new(), None, async {})
            .await
            .unwrap();
        assert!(off.is_none());
    }
}

//! The iceoryx2 shared-memory transport of a local training run.
//!
//! Two publish-subscribe services per run carry opaque bytes (the callers put prost-encoded
//! messages in them; this crate knows nothing about proto, tokio or tch):
//!
//! - `sacmrl/<run_id>/trajectories`: every rollout worker owns one [`TrajectorySender`]; the
//!   learner owns the single [`TrajectoryReceiver`]. Safe overflow is **off** (iceoryx2's safe
//!   overflow silently replaces the oldest unread sample), so a full receiver buffer blocks the
//!   sender: [`TrajectorySender::send`] waits up to its timeout and then returns
//!   [`ShmError::Timeout`]; nothing is ever dropped or overwritten. A payload is copied into shared
//!   memory once by the sender and read in place by the receiver, so a meta-rollout reaches the
//!   learner whole or not at all (a sender killed between loan and send delivers nothing).
//! - `sacmrl/<run_id>/policy`: the learner's [`PolicyPublisher`] publishes snapshots to every
//!   worker's [`PolicySubscriber`]. Safe overflow is **on**, the subscriber buffer holds one sample
//!   and the publisher keeps a history of one, so a worker always sees only the newest snapshot
//!   and a worker that connects late still gets the current one.
//!
//! Design decisions:
//!
//! - **One iceoryx2 node per role object**, named after the role (and worker id), built with
//!   [`SignalHandlingMode::Disabled`]: the callers own SIGTERM/SIGINT.
//! - **Thread-safe service flavour** (`ipc_threadsafe`): every role object is `Send` (and
//!   `Sync`), so it can be created on one thread and moved to a plain std thread (or a tokio
//!   blocking task). Methods that change state take `&mut self`.
//! - **The first process to create a service fixes its shape** from its [`ShmConfig`]
//!   (`max_publishers = max_workers + `[`PORT_MARGIN`], subscriber buffer, history, node limit).
//!   Later processes open the existing service requiring only what their role depends on (the
//!   overflow behaviour; for the policy a history of one); a port that does not fit the
//!   existing shape fails with a descriptive error ([`ShmError::NoFreeSlot`], [`ShmError::Port`]).
//!   Processes of one run should therefore use the same config.
//! - **Backpressure is per sender**: iceoryx2 keeps one queue of `trajectory_buffer` samples per
//!   (sender, receiver) pair, so the learner may hold up to `max_workers × trajectory_buffer`
//!   unread payloads in all.
//! - **Payloads may outgrow their initial size**: publishers use the power-of-two allocation
//!   strategy, so `initial_trajectory_bytes` / `initial_policy_bytes` only size the first
//!   shared-memory segment. A publisher pre-allocates `trajectory_buffer + 2` trajectory chunks
//!   (policy: `2 × subscribers + 2` chunks); tmpfs pages are only used when touched.
//! - **Reconnection**: senders connect to a (re)started receiver on their next `send` (iceoryx2's
//!   `update_connections` runs inside every send and receive). The policy publisher also runs a
//!   small background thread that calls `update_connections` every
//!   [`POLICY_REFRESH_INTERVAL`], because iceoryx2 hands its history to a new subscriber only
//!   when the publisher updates its connections.
//! - **Dead processes**: iceoryx2 removes the resources of dead nodes whenever a node is created
//!   or a service opened; [`cleanup_dead_nodes`] does it on demand (a supervisor after it killed a
//!   worker). A receiver that was SIGKILLed keeps its queue "connected" until it is cleaned up;
//!   until then a sender with a full queue times out, so a worker that times out repeatedly
//!   should treat the learner as possibly gone (a restarting learner cleans up on start).
//!   Payloads queued for a receiver that dies before reading them are lost with it (at most
//!   `trajectory_buffer` per sender); payloads are never lost any other way.

use std::fmt;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use iceoryx2::node::{NodeCleanupFailure, NodeView};
use iceoryx2::port::publisher::{Publisher, PublisherCreateError};
use iceoryx2::port::subscriber::{Subscriber, SubscriberCreateError};
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, LoanError, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::builder::publish_subscribe::{
    PublishSubscribeCreateError, PublishSubscribeOpenError,
};
use iceoryx2::service::port_factory::publish_subscribe::PortFactory as PubSubFactory;

/// The iceoryx2 service flavour used by every role: inter-process, with thread-safe ports.
type Svc = ipc_threadsafe::Service;
type ByteService = PubSubFactory<Svc, [u8], ()>;
type BytePublisher = Publisher<Svc, [u8], ()>;
type ByteSubscriber = Subscriber<Svc, [u8], ()>;

/// Extra publisher/subscriber/node slots a service gets beyond what the config asks for, so
/// that ports of processes that died but are not cleaned up yet do not exhaust it.
pub const PORT_MARGIN: usize = 4;

/// How often the policy publisher's background thread updates its connections (this is what
/// hands the newest snapshot to a subscriber that connected after the last publish).
pub const POLICY_REFRESH_INTERVAL: Duration = Duration::from_millis(25);

/// First pause before a sender retries a payload that a registered but not yet attached
/// receiver could not take (doubling up to the max below; each retry copies the payload again).
const UNATTACHED_RETRY_MIN_PAUSE: Duration = Duration::from_millis(1);
/// Longest such pause.
const UNATTACHED_RETRY_MAX_PAUSE: Duration = Duration::from_millis(10);

/// Attempts to open-or-create a service while other processes create or remove it concurrently.
const SERVICE_OPEN_ATTEMPTS: usize = 200;
/// Pause between two such attempts.
const SERVICE_RETRY_PAUSE: Duration = Duration::from_millis(10);

/// Errors of the shared-memory transport.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum ShmError {
    /// A [`ShmConfig`] field has a value that cannot work.
    #[error("invalid shm config: {field} = {value} ({reason})")]
    InvalidConfig {
        /// The field name.
        field: &'static str,
        /// The rejected value.
        value: String,
        /// Why it is rejected.
        reason: &'static str,
    },
    /// A service or node name derived from the config is not valid for iceoryx2.
    #[error("invalid iceoryx2 {kind} name {name:?}: {reason}")]
    InvalidName {
        /// `service` or `node`.
        kind: &'static str,
        /// The rejected name.
        name: String,
        /// The iceoryx2 error.
        reason: String,
    },
    /// The iceoryx2 node of a role could not be created.
    #[error("cannot create iceoryx2 node {node:?}: {reason}")]
    Node {
        /// The node name.
        node: String,
        /// The iceoryx2 error.
        reason: String,
    },
    /// The service could not be opened or created.
    #[error("cannot open or create service {service:?}: {reason}")]
    Service {
        /// The service name.
        service: String,
        /// The iceoryx2 error.
        reason: String,
    },
    /// Every publisher or subscriber slot of the service is taken (by live ports, or by ports of
    /// dead processes that are not cleaned up yet: see [`cleanup_dead_nodes`]).
    #[error("no free {port} slot on service {service:?} (every one of its slots is taken)")]
    NoFreeSlot {
        /// The service name.
        service: String,
        /// `publisher` or `subscriber`.
        port: &'static str,
    },
    /// A publisher or subscriber could not be created.
    #[error("cannot create {port} on service {service:?}: {reason}")]
    Port {
        /// The service name.
        service: String,
        /// `publisher` or `subscriber`.
        port: &'static str,
        /// The iceoryx2 error.
        reason: String,
    },
    /// The payload does not fit the shared memory the publisher can provide.
    #[error(
        "payload of {payload_bytes} bytes does not fit service {service:?} \
         (initial max {initial_bytes} bytes): {reason}"
    )]
    PayloadTooLarge {
        /// The service name.
        service: String,
        /// Size of the rejected payload.
        payload_bytes: usize,
        /// The initial max payload size from the config.
        initial_bytes: usize,
        /// The iceoryx2 error.
        reason: String,
    },
    /// The receiver's buffer stayed full for the whole timeout; nothing was delivered (try again).
    #[error(
        "timed out after {timeout_ms} ms waiting for the receiver of {service:?} to free buffer space"
    )]
    Timeout {
        /// The service name.
        service: String,
        /// The timeout that passed, in milliseconds.
        timeout_ms: u64,
    },
    /// Sending failed for another reason.
    #[error("cannot send on service {service:?}: {reason}")]
    Send {
        /// The service name.
        service: String,
        /// The iceoryx2 error.
        reason: String,
    },
    /// Receiving failed.
    #[error("cannot receive on service {service:?}: {reason}")]
    Receive {
        /// The service name.
        service: String,
        /// The iceoryx2 error.
        reason: String,
    },
    /// The list of iceoryx2 nodes could not be read.
    #[error("cannot list iceoryx2 nodes to clean up dead ones: {reason}")]
    Cleanup {
        /// The iceoryx2 error.
        reason: String,
    },
}

/// Settings of a run's shared-memory services. Every process of a run should use the same values
/// (the first process to create a service fixes its shape).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ShmConfig {
    /// Services are named `sacmrl/<run_id>/trajectories` and `sacmrl/<run_id>/policy`.
    pub run_id: String,
    /// Most trajectory publishers (rollout workers) at once; max_publishers is set from it
    /// (plus [`PORT_MARGIN`]).
    pub max_workers: usize,
    /// Samples the learner's trajectory subscriber buffers per sender (backpressure beyond
    /// this). Default 16.
    pub trajectory_buffer: usize,
    /// Initial max payload of one trajectory sample in bytes (a whole meta-rollout, ~0.1-3 MB);
    /// publishers grow beyond it (power-of-two allocation). Default 4 MiB.
    pub initial_trajectory_bytes: usize,
    /// Same for policy snapshots (~0.1-1 MB). Default 2 MiB.
    pub initial_policy_bytes: usize,
}

impl ShmConfig {
    /// Default samples buffered per trajectory sender.
    pub const DEFAULT_TRAJECTORY_BUFFER: usize = 16;
    /// Default initial trajectory payload size in bytes (4 MiB).
    pub const DEFAULT_INITIAL_TRAJECTORY_BYTES: usize = 4 << 20;
    /// Default initial policy payload size in bytes (2 MiB).
    pub const DEFAULT_INITIAL_POLICY_BYTES: usize = 2 << 20;

    /// A config for `run_id` and up to `max_workers` rollout workers, other fields at their
    /// defaults (buffer 16, trajectories 4 MiB, policy 2 MiB).
    pub fn new(run_id: &str, max_workers: usize) -> Self {
        Self {
            run_id: run_id.to_owned(),
            max_workers,
            trajectory_buffer: Self::DEFAULT_TRAJECTORY_BUFFER,
            initial_trajectory_bytes: Self::DEFAULT_INITIAL_TRAJECTORY_BYTES,
            initial_policy_bytes: Self::DEFAULT_INITIAL_POLICY_BYTES,
        }
    }

    /// Checks every field; the `open` functions call it.
    pub fn validate(&self) -> Result<(), ShmError> {
        let invalid = |field, value: String, reason| {
            Err(ShmError::InvalidConfig {
                field,
                value,
                reason,
            })
        };
        if self.run_id.is_empty() {
            return invalid("run_id", "\"\"".into(), "must not be empty");
        }
        if self.run_id.chars().any(|c| c.is_control() || c == '/') {
            return invalid(
                "run_id",
                format!("{:?}", self.run_id),
                "must not contain '/' or control characters",
            );
        }
        if self.max_workers == 0 {
            return invalid("max_workers", "0".into(), "must be at least 1");
        }
        if self.trajectory_buffer == 0 {
            return invalid("trajectory_buffer", "0".into(), "must be at least 1");
        }
        if self.initial_trajectory_bytes == 0 {
            return invalid("initial_trajectory_bytes", "0".into(), "must be at least 1");
        }
        if self.initial_policy_bytes == 0 {
            return invalid("initial_policy_bytes", "0".into(), "must be at least 1");
        }
        Ok(())
    }

    /// The trajectory service's name, `sacmrl/<run_id>/trajectories`.
    pub fn trajectory_service_name(&self) -> String {
        format!("sacmrl/{}/trajectories", self.run_id)
    }

    /// The policy service's name, `sacmrl/<run_id>/policy`.
    pub fn policy_service_name(&self) -> String {
        format!("sacmrl/{}/policy", self.run_id)
    }

    fn max_nodes(&self) -> usize {
        self.max_workers + 2 + PORT_MARGIN
    }
}

/// Which of the two services, with the shape its creator gives it.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Kind {
    Trajectories,
    Policy,
}

/// Creates the node of one role, with signal handling disabled.
fn create_node(cfg: &ShmConfig, role: &str) -> Result<Node<Svc>, ShmError> {
    let mut name = format!("sacmrl/{}/{}", cfg.run_id, role);
    let max_len = NodeName::max_len();
    if name.len() > max_len {
        let mut end = max_len;
        while !name.is_char_boundary(end) {
            end -= 1;
        }
        name.truncate(end);
    }
    let node_name = NodeName::new(&name).map_err(|e| ShmError::InvalidName {
        kind: "node",
        name: name.clone(),
        reason: format!("{e:?}"),
    })?;
    NodeBuilder::new()
        .name(&node_name)
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<Svc>()
        .map_err(|e| ShmError::Node {
            node: name,
            reason: e.to_string(),
        })
}

/// Opens the service if it exists (requiring only what the role depends on) or creates it with
/// the full shape from `cfg`; retries while other processes create or remove it concurrently.
fn open_service(
    node: &Node<Svc>,
    cfg: &ShmConfig,
    kind: Kind,
) -> Result<(ByteService, String), ShmError> {
    let name = match kind {
        Kind::Trajectories => cfg.trajectory_service_name(),
        Kind::Policy => cfg.policy_service_name(),
    };
    let service_name = ServiceName::new(&name).map_err(|e| ShmError::InvalidName {
        kind: "service",
        name: name.clone(),
        reason: format!("{e:?}"),
    })?;
    let service_error = |reason: String| ShmError::Service {
        service: name.clone(),
        reason,
    };
    let builder = || {
        let b = node
            .service_builder(&service_name)
            .publish_subscribe::<[u8]>();
        match kind {
            Kind::Trajectories => b.enable_safe_overflow(false),
            Kind::Policy => b.enable_safe_overflow(true).history_size(1),
        }
    };

    let mut last_error = String::new();
    for _ in 0..SERVICE_OPEN_ATTEMPTS {
        let open_error = match builder().open() {
            Ok(service) => return Ok((service, name)),
            Err(
                e @ (PublishSubscribeOpenError::DoesNotExist
                | PublishSubscribeOpenError::IsMarkedForDestruction
                | PublishSubscribeOpenError::HangsInCreation),
            ) => e,
            Err(e) => return Err(service_error(e.to_string())),
        };
        let create = match kind {
            Kind::Trajectories => builder()
                .history_size(0)
                .subscriber_max_buffer_size(cfg.trajectory_buffer)
                .subscriber_max_borrowed_samples(1)
                .max_publishers(cfg.max_workers + PORT_MARGIN)
                .max_subscribers(1)
                .max_nodes(cfg.max_nodes()),
            Kind::Policy => builder()
                .subscriber_max_buffer_size(1)
                .subscriber_max_borrowed_samples(1)
                .max_publishers(1 + PORT_MARGIN)
                .max_subscribers(cfg.max_workers + PORT_MARGIN)
                .max_nodes(cfg.max_nodes()),
        };
        match create.create() {
            Ok(service) => {
                tracing::debug!(service = %name, "created shared-memory service");
                return Ok((service, name));
            }
            Err(
                e @ (PublishSubscribeCreateError::AlreadyExists
                | PublishSubscribeCreateError::IsBeingCreatedByAnotherInstance
                | PublishSubscribeCreateError::HangsInCreation),
            ) => last_error = format!("open: {open_error}, create: {e}"),
            Err(e) => return Err(service_error(e.to_string())),
        }
        std::thread::sleep(SERVICE_RETRY_PAUSE);
    }
    Err(service_error(format!(
        "still in flux after {SERVICE_OPEN_ATTEMPTS} attempts (last: {last_error})"
    )))
}

fn publisher_error(service: &str, e: PublisherCreateError) -> ShmError {
    match e {
        PublisherCreateError::ExceedsMaxSupportedPublishers => ShmError::NoFreeSlot {
            service: service.to_owned(),
            port: "publisher",
        },
        e => ShmError::Port {
            service: service.to_owned(),
            port: "publisher",
            reason: e.to_string(),
        },
    }
}

fn subscriber_error(service: &str, e: SubscriberCreateError) -> ShmError {
    match e {
        SubscriberCreateError::ExceedsMaxSupportedSubscribers => ShmError::NoFreeSlot {
            service: service.to_owned(),
            port: "subscriber",
        },
        e => ShmError::Port {
            service: service.to_owned(),
            port: "subscriber",
            reason: e.to_string(),
        },
    }
}

fn loan_error(service: &str, payload_bytes: usize, initial_bytes: usize, e: LoanError) -> ShmError {
    match e {
        LoanError::ExceedsMaxLoanSize | LoanError::OutOfMemory => ShmError::PayloadTooLarge {
            service: service.to_owned(),
            payload_bytes,
            initial_bytes,
            reason: e.to_string(),
        },
        e => ShmError::Send {
            service: service.to_owned(),
            reason: e.to_string(),
        },
    }
}

fn duration_ms(d: Duration) -> u64 {
    u64::try_from(d.as_millis()).unwrap_or(u64::MAX)
}

/// A rollout worker's side of the trajectory service (one publisher per worker process).
///
/// `Send` and `Sync`; create it once per worker and keep it for the worker's life.
pub struct TrajectorySender {
    publisher: BytePublisher,
    service: ByteService,
    _node: Node<Svc>,
    /// The timeout of the send in progress, read by the backpressure handler.
    timeout_ns: Arc<AtomicU64>,
    service_name: String,
    worker_id: String,
    initial_bytes: usize,
}

impl fmt::Debug for TrajectorySender {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TrajectorySender")
            .field("service", &self.service_name)
            .field("worker_id", &self.worker_id)
            .field("initial_bytes", &self.initial_bytes)
            .finish_non_exhaustive()
    }
}

impl TrajectorySender {
    /// Opens (or creates) the run's trajectory service and a publisher on it; the node is named
    /// `sacmrl/<run_id>/trajectory-sender/<worker_id>`.
    pub fn open(cfg: &ShmConfig, worker_id: &str) -> Result<Self, ShmError> {
        cfg.validate()?;
        let node = create_node(cfg, &format!("trajectory-sender/{worker_id}"))?;
        let (service, service_name) = open_service(&node, cfg, Kind::Trajectories)?;
        let timeout_ns = Arc::new(AtomicU64::new(0));
        let handler_timeout = Arc::clone(&timeout_ns);
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(cfg.initial_trajectory_bytes)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                let timeout = Duration::from_nanos(handler_timeout.load(Ordering::Relaxed));
                if info.elapsed_time < timeout {
                    BackpressureAction::Retry
                } else {
                    BackpressureAction::DiscardDataAndFail
                }
            })
            .create()
            .map_err(|e| publisher_error(&service_name, e))?;
        tracing::debug!(service = %service_name, worker_id, "opened trajectory sender");
        Ok(Self {
            publisher,
            service,
            _node: node,
            timeout_ns,
            service_name,
            worker_id: worker_id.to_owned(),
            initial_bytes: cfg.initial_trajectory_bytes,
        })
    }

    /// Publishes one payload to the learner. Backpressure: while the learner's buffer is full
    /// this WAITS (never drops, never overwrites) up to `timeout`, then returns
    /// Err([`ShmError::Timeout`]) with nothing delivered, so the caller can check for shutdown
    /// and retry. With no receiver connected it returns Ok(false) (nothing delivered) — the
    /// caller decides; Ok(true) = delivered. Connects to receivers that appeared since the last
    /// call first. A receiver that is registered but has not attached to this sender yet (it
    /// does on its next `try_recv`) also counts as a full buffer: the payload is retried (copied
    /// again, with pauses of 1 to 10 ms) until it is taken or the timeout passes.
    pub fn send(&mut self, payload: &[u8], timeout: Duration) -> Result<bool, ShmError> {
        let start = Instant::now();
        let mut pause = UNATTACHED_RETRY_MIN_PAUSE;
        loop {
            let remaining = timeout.saturating_sub(start.elapsed());
            let remaining_ns = u64::try_from(remaining.as_nanos()).unwrap_or(u64::MAX);
            self.timeout_ns.store(remaining_ns, Ordering::Relaxed);
            if self.send_once(payload, timeout)? {
                return Ok(true);
            }
            // Nothing delivered. Either no receiver is registered, or the receiver's queue is
            // full while the receiver has not attached to this sender's connection yet (it does
            // so on its next receive): iceoryx2 gives up at once then, so wait here instead.
            if self.receivers() == 0 {
                return Ok(false);
            }
            if start.elapsed() >= timeout {
                return Err(ShmError::Timeout {
                    service: self.service_name.clone(),
                    timeout_ms: duration_ms(timeout),
                });
            }
            std::thread::sleep(pause.min(timeout.saturating_sub(start.elapsed())));
            pause = (pause * 2).min(UNATTACHED_RETRY_MAX_PAUSE);
        }
    }

    /// One loan-copy-send; Ok(false) when no receiver took the sample.
    fn send_once(&self, payload: &[u8], timeout: Duration) -> Result<bool, ShmError> {
        let sample = self
            .publisher
            .loan_slice_uninit(payload.len())
            .map_err(|e| loan_error(&self.service_name, payload.len(), self.initial_bytes, e))?;
        match sample.write_from_slice(payload).send() {
            Ok(receivers) => Ok(receivers > 0),
            Err(SendError::UnableToDeliver) => Err(ShmError::Timeout {
                service: self.service_name.clone(),
                timeout_ms: duration_ms(timeout),
            }),
            Err(SendError::LoanError(e)) => Err(loan_error(
                &self.service_name,
                payload.len(),
                self.initial_bytes,
                e,
            )),
            Err(e) => Err(ShmError::Send {
                service: self.service_name.clone(),
                reason: e.to_string(),
            }),
        }
    }

    /// Receivers (learner subscribers) registered on the service: 0 or 1. A receiver whose
    /// process died counts until it is cleaned up.
    pub fn receivers(&self) -> usize {
        self.service.dynamic_config().number_of_subscribers()
    }
}

/// The learner's side: one subscriber receiving from all workers.
///
/// `Send` and `Sync`. Only one receiver per run can exist at a time ([`ShmError::NoFreeSlot`]
/// for a second one).
pub struct TrajectoryReceiver {
    subscriber: ByteSubscriber,
    _service: ByteService,
    _node: Node<Svc>,
    service_name: String,
}

impl fmt::Debug for TrajectoryReceiver {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("TrajectoryReceiver")
            .field("service", &self.service_name)
            .finish_non_exhaustive()
    }
}

impl TrajectoryReceiver {
    /// Opens (or creates) the run's trajectory service and the subscriber on it, buffering
    /// `cfg.trajectory_buffer` samples per sender; the node is named
    /// `sacmrl/<run_id>/trajectory-receiver`.
    pub fn open(cfg: &ShmConfig) -> Result<Self, ShmError> {
        cfg.validate()?;
        let node = create_node(cfg, "trajectory-receiver")?;
        let (service, service_name) = open_service(&node, cfg, Kind::Trajectories)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(cfg.trajectory_buffer)
            .create()
            .map_err(|e| subscriber_error(&service_name, e))?;
        tracing::debug!(service = %service_name, "opened trajectory receiver");
        Ok(Self {
            subscriber,
            _service: service,
            _node: node,
            service_name,
        })
    }

    /// Takes the next payload if one is there; `f` sees it in shared memory (no copy), and the
    /// memory goes back to its sender when `f` returns. Returns Ok(None) when nothing is
    /// waiting. Payloads of one sender arrive in the order they were sent.
    pub fn try_recv<R>(&mut self, f: impl FnOnce(&[u8]) -> R) -> Result<Option<R>, ShmError> {
        match self.subscriber.receive() {
            Ok(Some(sample)) => Ok(Some(f(sample.payload()))),
            Ok(None) => Ok(None),
            Err(e) => Err(ShmError::Receive {
                service: self.service_name.clone(),
                reason: e.to_string(),
            }),
        }
    }
}

/// Stops and joins the policy publisher's connection-update thread when dropped.
struct ConnectionRefresher {
    stop: Option<mpsc::Sender<()>>,
    handle: Option<JoinHandle<()>>,
}

impl ConnectionRefresher {
    fn spawn(publisher: Arc<BytePublisher>, service_name: String) -> Self {
        let (stop, stopped) = mpsc::channel::<()>();
        let handle = std::thread::Builder::new()
            .name("sacmrl-shm-policy".into())
            .spawn(move || {
                while let Err(mpsc::RecvTimeoutError::Timeout) =
                    stopped.recv_timeout(POLICY_REFRESH_INTERVAL)
                {
                    if let Err(e) = publisher.update_connections() {
                        tracing::debug!(service = %service_name, error = ?e,
                            "policy publisher could not update its connections");
                    }
                }
            });
        match handle {
            Ok(handle) => Self {
                stop: Some(stop),
                handle: Some(handle),
            },
            Err(e) => {
                // Without the thread late subscribers still get the next snapshot.
                tracing::warn!(error = %e, "cannot spawn the policy connection-update thread");
                Self {
                    stop: None,
                    handle: None,
                }
            }
        }
    }
}

impl Drop for ConnectionRefresher {
    fn drop(&mut self) {
        drop(self.stop.take());
        if let Some(handle) = self.handle.take() {
            let _ = handle.join();
        }
    }
}

/// The learner publishes policy snapshots; late subscribers get the newest one (history 1).
///
/// `Send` and `Sync`. Owns a small background thread (see [`POLICY_REFRESH_INTERVAL`]) that
/// stops when the publisher is dropped.
pub struct PolicyPublisher {
    // Field order is drop order: the thread stops before the publisher goes.
    _refresher: ConnectionRefresher,
    publisher: Arc<BytePublisher>,
    _service: ByteService,
    _node: Node<Svc>,
    service_name: String,
    initial_bytes: usize,
}

impl fmt::Debug for PolicyPublisher {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicyPublisher")
            .field("service", &self.service_name)
            .field("initial_bytes", &self.initial_bytes)
            .finish_non_exhaustive()
    }
}

impl PolicyPublisher {
    /// Opens (or creates) the run's policy service and a publisher on it; the node is named
    /// `sacmrl/<run_id>/policy-publisher`.
    pub fn open(cfg: &ShmConfig) -> Result<Self, ShmError> {
        cfg.validate()?;
        let node = create_node(cfg, "policy-publisher")?;
        let (service, service_name) = open_service(&node, cfg, Kind::Policy)?;
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(cfg.initial_policy_bytes)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| publisher_error(&service_name, e))?;
        let publisher = Arc::new(publisher);
        let refresher = ConnectionRefresher::spawn(Arc::clone(&publisher), service_name.clone());
        tracing::debug!(service = %service_name, "opened policy publisher");
        Ok(Self {
            _refresher: refresher,
            publisher,
            _service: service,
            _node: node,
            service_name,
            initial_bytes: cfg.initial_policy_bytes,
        })
    }

    /// Publishes one snapshot to every connected subscriber (replacing any unread older one) and
    /// keeps it as the history for subscribers that connect later.
    pub fn publish(&mut self, payload: &[u8]) -> Result<(), ShmError> {
        let sample = self
            .publisher
            .loan_slice_uninit(payload.len())
            .map_err(|e| loan_error(&self.service_name, payload.len(), self.initial_bytes, e))?;
        match sample.write_from_slice(payload).send() {
            Ok(_) => Ok(()),
            Err(SendError::LoanError(e)) => Err(loan_error(
                &self.service_name,
                payload.len(),
                self.initial_bytes,
                e,
            )),
            Err(e) => Err(ShmError::Send {
                service: self.service_name.clone(),
                reason: e.to_string(),
            }),
        }
    }
}

/// A rollout worker's subscription to policy snapshots.
///
/// `Send` and `Sync`.
pub struct PolicySubscriber {
    subscriber: ByteSubscriber,
    _service: ByteService,
    _node: Node<Svc>,
    service_name: String,
}

impl fmt::Debug for PolicySubscriber {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("PolicySubscriber")
            .field("service", &self.service_name)
            .finish_non_exhaustive()
    }
}

impl PolicySubscriber {
    /// Opens (or creates) the run's policy service and a subscriber on it; the node is named
    /// `sacmrl/<run_id>/policy-subscriber/<pid>`.
    pub fn open(cfg: &ShmConfig) -> Result<Self, ShmError> {
        cfg.validate()?;
        let node = create_node(cfg, &format!("policy-subscriber/{}", std::process::id()))?;
        let (service, service_name) = open_service(&node, cfg, Kind::Policy)?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| subscriber_error(&service_name, e))?;
        tracing::debug!(service = %service_name, "opened policy subscriber");
        Ok(Self {
            subscriber,
            _service: service,
            _node: node,
            service_name,
        })
    }

    /// The newest snapshot received since the last call (older ones discarded), copied out;
    /// Ok(None) when nothing new arrived.
    pub fn try_latest(&mut self) -> Result<Option<Vec<u8>>, ShmError> {
        let mut latest = None;
        loop {
            match self.subscriber.receive() {
                Ok(Some(sample)) => latest = Some(sample.payload().to_vec()),
                Ok(None) => return Ok(latest),
                Err(e) => {
                    return Err(ShmError::Receive {
                        service: self.service_name.clone(),
                        reason: e.to_string(),
                    });
                }
            }
        }
    }
}

/// Removes the resources of dead iceoryx2 nodes (killed workers or learners) from every service
/// they used, freeing their publisher/subscriber slots; returns how many nodes were cleaned.
/// Nodes another process is cleaning at the same moment are skipped (not counted).
pub fn cleanup_dead_nodes() -> Result<usize, ShmError> {
    let mut cleaned = 0;
    Node::<Svc>::list(Config::global_config(), |state| {
        if let NodeState::Dead(view) = state {
            let id = *view.id();
            match view.try_remove_stale_resources() {
                Ok(()) => {
                    tracing::debug!(node = ?id, "removed the resources of a dead iceoryx2 node");
                    cleaned += 1;
                }
                Err(
                    NodeCleanupFailure::ResourcesAlreadyCleanedUp
                    | NodeCleanupFailure::AnotherInstanceIsCleaningUpTheNode,
                ) => {}
                Err(e) => {
                    tracing::warn!(node = ?id, error = %e, "cannot clean up a dead iceoryx2 node");
                }
            }
        }
        CallbackProgression::Continue
    })
    .map_err(|e| ShmError::Cleanup {
        reason: e.to_string(),
    })?;
    Ok(cleaned)
}

//! The learner's shared state: counters, the recent-episode window, connected workers, retained
//! policy snapshots and the admission gate every pushed meta-rollout passes.

use std::collections::{BTreeMap, HashMap, HashSet, VecDeque};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, RwLock};
use std::time::{Duration, Instant};

use sacmrl_runtime::Channel;
use tokio::sync::{mpsc, watch};
use tonic::Status;

use sacmrl_infer::{Policy, PolicyWeights};
use sacmrl_proto::limits::{self, for_log};
use sacmrl_proto::v1;
use sacmrl_proto::v1::scheduler_client::SchedulerClient;
use sacmrl_proto::{Expect, WireError};
use sacmrl_rollout::MetaRollout;

/// How a meta-rollout arrived.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Transport {
    Shm,
    Grpc,
}

impl Transport {
    pub fn label(self) -> &'static str {
        match self {
            Self::Shm => "shm",
            Self::Grpc => "grpc",
        }
    }
}

/// A meta-rollout admitted to the ingest queue.
#[derive(Debug)]
pub struct Ingested {
    pub rollout: MetaRollout,
    pub transport: Transport,
}

/// A published policy version: the wire snapshot and the pure-Rust network for `Act`.
#[derive(Debug)]
pub struct Snapshot {
    pub proto: v1::PolicySnapshot,
    pub policy: Policy,
}

impl Snapshot {
    pub fn new(weights: &PolicyWeights, updates: u64) -> anyhow::Result<Self> {
        Ok(Self {
            proto: sacmrl_proto::snapshot_of(weights, updates, sacmrl_runtime::net::unix_ms()),
            policy: Policy::new(weights)?,
        })
    }
}

/// What the training thread reports after each update.
#[derive(Debug, Clone, Default)]
pub struct TrainProgress {
    pub updates: u64,
    pub updates_total: u64,
    pub finished: bool,
    pub mean_return: f64,
    pub quantile: f64,
    pub cvar: f64,
    pub stale_dropped: u64,
    pub update_seconds: f64,
    pub wait_seconds: f64,
}

#[derive(Debug, Clone)]
struct WorkerSeen {
    transport: String,
    policy_version: u64,
    vessel_steps: u64,
    last_seen: Instant,
    last_seen_unix_ms: u64,
}

/// Per-episode facts kept for the recent-window rates.
#[derive(Debug, Clone, Copy)]
struct EpisodeFacts {
    agent_episodes: u32,
    agent_collisions: u32,
    success: bool,
}

#[derive(Debug, Default)]
struct Counters {
    vessel_steps: u64,
    agent_steps: u64,
    episodes: u64,
    ingested: u64,
    by_shm: u64,
    by_grpc: u64,
    bytes_shm: u64,
    bytes_grpc: u64,
    admit_seconds: f64,
    rejected: BTreeMap<&'static str, u64>,
    window: VecDeque<EpisodeFacts>,
    rate_samples: VecDeque<(Instant, u64)>,
}

/// Episodes in the collision/success window.
const EPISODE_WINDOW: usize = 256;
/// Span of the vessel-steps/s estimate.
const RATE_WINDOW: Duration = Duration::from_secs(10);

/// Task ids whose meta-rollout was admitted, the newest [`limits::MAX_SEEN_TASK_IDS`] of them
/// (first in, first out): a second push of one is ALREADY_EXISTS.
#[derive(Debug, Default)]
struct SeenTasks {
    order: VecDeque<u64>,
    set: HashSet<u64>,
}

impl SeenTasks {
    /// Records `id`; false when it was already there.
    fn insert(&mut self, id: u64) -> bool {
        if !self.set.insert(id) {
            return false;
        }
        self.order.push_back(id);
        if self.order.len() > limits::MAX_SEEN_TASK_IDS
            && let Some(old) = self.order.pop_front()
        {
            self.set.remove(&old);
        }
        true
    }

    /// Forgets `id` again (its admission did not complete).
    fn remove(&mut self, id: u64) {
        if self.set.remove(&id)
            && let Some(i) = self.order.iter().rposition(|&x| x == id)
        {
            self.order.remove(i);
        }
    }
}

/// State shared by the gRPC handlers, the shared-memory ingest thread and the training thread.
pub struct Shared {
    pub settings: SharedSettings,
    pub version: AtomicU64,
    pub stopping: AtomicBool,
    pub ingest_tx: mpsc::Sender<Ingested>,
    pub policy_tx: watch::Sender<Arc<Snapshot>>,
    retained: RwLock<BTreeMap<u64, Arc<Snapshot>>>,
    pub scheduler: SchedulerClient<Channel>,
    counters: Mutex<Counters>,
    workers: Mutex<HashMap<String, WorkerSeen>>,
    seen: Mutex<SeenTasks>,
    /// Permits for `PushTrajectories` streams being read (`max_push_streams`).
    pub push_streams: Arc<tokio::sync::Semaphore>,
    pub progress: Mutex<TrainProgress>,
    /// The Prometheus metrics of this learner.
    pub metrics: sacmrl_metrics::LearnerMetrics,
}

impl std::fmt::Debug for Shared {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Shared")
            .field("run_id", &self.settings.run_id)
            .field("version", &self.version)
            .finish()
    }
}

/// Settings of [`Shared::new`].
#[derive(Debug, Clone)]
pub struct SharedSettings {
    pub run_id: String,
    pub expect: Expect,
    pub max_policy_lag: u64,
    /// Largest encoded size of one trajectory message, and of a whole meta-rollout.
    pub max_message_bytes: usize,
    pub max_rollout_bytes: usize,
    pub queue_capacity: usize,
    pub worker_timeout: Duration,
    /// Policy versions kept for `GetPolicy` and `Act` (at least 1).
    pub retain_snapshots: usize,
    /// Most `PushTrajectories` streams read at once.
    pub max_push_streams: usize,
    /// Longest wait for the next message of a push stream, and for the whole stream.
    pub push_idle_timeout: Duration,
    pub push_stream_timeout: Duration,
}

impl Shared {
    pub fn new(
        mut settings: SharedSettings,
        first: Arc<Snapshot>,
        scheduler: SchedulerClient<Channel>,
        updates_total: u64,
    ) -> (Arc<Self>, mpsc::Receiver<Ingested>) {
        settings.retain_snapshots = settings.retain_snapshots.max(1);
        let (ingest_tx, ingest_rx) = mpsc::channel(settings.queue_capacity);
        let push_streams = settings.max_push_streams.max(1);
        let metrics = sacmrl_metrics::LearnerMetrics::new(settings.max_policy_lag)
            .expect("the learner's metric names are valid and distinct");
        metrics
            .ingest_queue_capacity
            .set(settings.queue_capacity as i64);
        let version = first.proto.policy_version;
        let (policy_tx, _) = watch::channel(first.clone());
        let mut retained = BTreeMap::new();
        retained.insert(version, first);
        let shared = Arc::new(Self {
            settings,
            version: AtomicU64::new(version),
            stopping: AtomicBool::new(false),
            ingest_tx,
            policy_tx,
            retained: RwLock::new(retained),
            scheduler,
            counters: Mutex::new(Counters::default()),
            workers: Mutex::new(HashMap::new()),
            seen: Mutex::new(SeenTasks::default()),
            push_streams: Arc::new(tokio::sync::Semaphore::new(push_streams)),
            progress: Mutex::new(TrainProgress {
                updates_total,
                ..TrainProgress::default()
            }),
            metrics,
        });
        shared.metrics.policy_version.set(version as i64);
        (shared, ingest_rx)
    }

    /// Meta-rollouts waiting in the ingest queue.
    pub fn queue_depth(&self) -> usize {
        self.ingest_tx.max_capacity() - self.ingest_tx.capacity()
    }

    pub fn policy_version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// Makes `snap` the newest policy: retained for `GetPolicy`/`Act`, sent to watchers.
    pub fn publish(&self, snap: Arc<Snapshot>) {
        let v = snap.proto.policy_version;
        {
            let mut r = self.retained.write().expect("retained lock");
            r.insert(v, snap.clone());
            while r.len() > self.settings.retain_snapshots {
                let oldest = *r.keys().next().expect("non-empty");
                r.remove(&oldest);
            }
        }
        self.version.store(v, Ordering::Release);
        self.metrics.policy_version.set(v as i64);
        self.policy_tx.send_replace(snap);
    }

    /// A retained snapshot (0 = newest).
    pub fn snapshot(&self, version: u64) -> Option<Arc<Snapshot>> {
        if version == 0 {
            return Some(self.policy_tx.borrow().clone());
        }
        self.retained
            .read()
            .expect("retained lock")
            .get(&version)
            .cloned()
    }

    pub fn count_rejected(&self, reason: &'static str) {
        self.metrics.reject(reason);
        *self
            .counters
            .lock()
            .expect("counters lock")
            .rejected
            .entry(reason)
            .or_insert(0) += 1;
    }

    fn reject(&self, reason: &'static str, status: Status) -> Status {
        self.count_rejected(reason);
        tracing::debug!(reason, "rejected a meta-rollout: {}", status.message());
        status
    }

    fn wire(&self, e: WireError) -> Status {
        self.reject(e.reason(), e.to_status())
    }

    /// The admission gate of both transports: shape and value checks, policy-version checks,
    /// the task id against the scheduler's leases; then the bounded ingest queue (waits while
    /// it is full: backpressure). Nothing is changed unless the whole meta-rollout is admitted.
    pub async fn admit(
        &self,
        header: v1::MetaRolloutHeader,
        chunks: Vec<v1::TrajectoryChunk>,
        transport: Transport,
        bytes: usize,
    ) -> Result<u64, Status> {
        let gate_started = Instant::now();
        if self.stopping.load(Ordering::Relaxed) {
            return Err(Status::unavailable("the learner is shutting down"));
        }
        let received = sacmrl_proto::meta_rollout_from_proto(header, chunks, &self.settings.expect)
            .map_err(|e| self.wire(e))?;
        let worker_id = received.worker_id;
        let m = received.rollout;
        let current = self.policy_version();
        let oldest = m.chunks.iter().map(|c| c.policy_version).min().unwrap_or(0);
        if m.newest_policy_version > current {
            return Err(self.reject(
                "future_policy_version",
                Status::failed_precondition(format!(
                    "policy version {} is newer than the learner's {current} (a learner restart \
                     from an older checkpoint): fetch the current policy",
                    m.newest_policy_version
                )),
            ));
        }
        // Lag at admission, stale ones included (they land above the last bucket).
        self.metrics
            .policy_lag
            .observe(current.saturating_sub(oldest) as f64);
        if current.saturating_sub(oldest) > self.settings.max_policy_lag {
            return Err(self.reject(
                "stale_policy_version",
                Status::failed_precondition(format!(
                    "policy version {oldest} lags the learner's {current} by more than \
                     max_policy_lag {}",
                    self.settings.max_policy_lag
                )),
            ));
        }
        if self
            .seen
            .lock()
            .expect("seen lock")
            .set
            .contains(&m.task_id)
        {
            return Err(self.reject(
                "duplicate_task",
                Status::already_exists(format!(
                    "task {}'s meta-rollout was already admitted: a task is learned from once",
                    m.task_id
                )),
            ));
        }
        let known = self
            .scheduler
            .clone()
            .check_task(v1::CheckTaskRequest {
                task_id: m.task_id,
                worker_id: worker_id.clone(),
                z: m.z.clone(),
                importance_weight: m.importance_weight,
                learner_policy_version: current,
            })
            .await
            .map_err(|e| {
                self.reject(
                    "scheduler_unavailable",
                    Status::unavailable(format!("cannot check the task with the scheduler: {e}")),
                )
            })?
            .into_inner();
        if !(known.leased || known.recently_reported) {
            return Err(self.reject(
                "unknown_task",
                Status::not_found(format!(
                    "task {} is neither leased nor recently reported at the scheduler: lease \
                     tasks from the scheduler the learner uses",
                    m.task_id
                )),
            ));
        }
        if !known.matches {
            let (reason, what) = if known.mismatch == "worker_id" {
                ("not_lease_owner", "is leased to another worker id")
            } else {
                (
                    "lease_mismatch",
                    "was leased with another z or importance weight than the push states",
                )
            };
            return Err(self.reject(
                reason,
                Status::failed_precondition(format!(
                    "task {} {what} (worker id {})",
                    m.task_id,
                    for_log(&worker_id)
                )),
            ));
        }
        if !self.seen.lock().expect("seen lock").insert(m.task_id) {
            return Err(self.reject(
                "duplicate_task",
                Status::already_exists(format!(
                    "task {}'s meta-rollout was already admitted: a task is learned from once",
                    m.task_id
                )),
            ));
        }
        let task_id = m.task_id;
        let facts: Vec<EpisodeFacts> = m
            .episodes
            .iter()
            .map(|ep| {
                let agents = ep.vessels.iter().filter(|v| v.is_agent);
                EpisodeFacts {
                    agent_episodes: agents.clone().count() as u32,
                    agent_collisions: agents.filter(|v| v.outcome.is_collision()).count() as u32,
                    success: ep.success(),
                }
            })
            .collect();
        let outcomes: Vec<&'static str> = m
            .episodes
            .iter()
            .flat_map(|ep| ep.vessels.iter().filter(|v| v.is_agent))
            .map(|v| outcome_label(v.outcome))
            .collect();
        let (vessel_steps, agent_steps, episodes) =
            (m.vessel_steps, m.agent_steps, m.episodes.len() as u64);
        let n_chunks = m.chunks.len() as u64;
        let gate_seconds = gate_started.elapsed().as_secs_f64();
        if self
            .ingest_tx
            .send(Ingested {
                rollout: m,
                transport,
            })
            .await
            .is_err()
        {
            self.seen.lock().expect("seen lock").remove(task_id);
            return Err(Status::unavailable("the learner is shutting down"));
        }
        let mut c = self.counters.lock().expect("counters lock");
        c.vessel_steps += vessel_steps;
        c.agent_steps += agent_steps;
        c.episodes += episodes;
        c.ingested += 1;
        c.admit_seconds += gate_seconds;
        match transport {
            Transport::Shm => {
                c.by_shm += 1;
                c.bytes_shm += bytes as u64;
            }
            Transport::Grpc => {
                c.by_grpc += 1;
                c.bytes_grpc += bytes as u64;
            }
        }
        self.metrics
            .admitted(transport.label(), bytes as u64, n_chunks, vessel_steps);
        for o in outcomes {
            self.metrics.episode(o);
        }
        self.metrics.scenario_episodes.inc_by(episodes);
        self.metrics
            .scenario_successes
            .inc_by(facts.iter().filter(|f| f.success).count() as u64);
        for f in facts {
            if c.window.len() == EPISODE_WINDOW {
                c.window.pop_front();
            }
            c.window.push_back(f);
        }
        let now = Instant::now();
        let total = c.vessel_steps;
        c.rate_samples.push_back((now, total));
        while c
            .rate_samples
            .front()
            .is_some_and(|(t, _)| now.duration_since(*t) > RATE_WINDOW)
            && c.rate_samples.len() > 2
        {
            c.rate_samples.pop_front();
        }
        Ok(current)
    }

    /// Restores the ingest counters of a resumed run.
    pub fn restore_counters(&self, vessel_steps: u64, agent_steps: u64, episodes: u64) {
        let mut c = self.counters.lock().expect("counters lock");
        c.vessel_steps = vessel_steps;
        c.agent_steps = agent_steps;
        c.episodes = episodes;
    }

    /// Records a heartbeat (the caller checked the id and transport). A new id while
    /// [`limits::MAX_HEARTBEAT_WORKERS`] live workers are registered is refused
    /// (RESOURCE_EXHAUSTED): entries leave only by their own `leaving` heartbeat or by missing
    /// the liveness window, so new ids never push registered workers out.
    pub fn heartbeat(&self, hb: &v1::WorkerHeartbeat) -> Result<(), Status> {
        let mut w = self.workers.lock().expect("workers lock");
        if hb.leaving {
            if w.remove(&hb.worker_id).is_some() {
                tracing::info!(worker = %for_log(&hb.worker_id), "worker left");
            }
            return Ok(());
        }
        if !w.contains_key(&hb.worker_id) {
            if w.len() >= limits::MAX_HEARTBEAT_WORKERS {
                let timeout = self.settings.worker_timeout;
                w.retain(|_, s| s.last_seen.elapsed() <= timeout);
            }
            if w.len() >= limits::MAX_HEARTBEAT_WORKERS {
                return Err(Status::resource_exhausted(format!(
                    "{} workers are registered, the learner's limit: try again later",
                    w.len()
                )));
            }
            tracing::info!(
                worker = %for_log(&hb.worker_id),
                transport = %hb.transport,
                "worker joined"
            );
        }
        w.insert(
            hb.worker_id.clone(),
            WorkerSeen {
                transport: hb.transport.clone(),
                policy_version: hb.policy_version,
                vessel_steps: hb.vessel_steps,
                last_seen: Instant::now(),
                last_seen_unix_ms: sacmrl_runtime::net::unix_ms(),
            },
        );
        Ok(())
    }

    /// Workers seen within the liveness window (older entries are forgotten).
    pub fn live_workers(&self) -> Vec<v1::WorkerInfo> {
        let mut w = self.workers.lock().expect("workers lock");
        let timeout = self.settings.worker_timeout;
        w.retain(|_, s| s.last_seen.elapsed() <= timeout);
        let mut list: Vec<v1::WorkerInfo> = w
            .iter()
            .map(|(id, s)| v1::WorkerInfo {
                worker_id: id.clone(),
                transport: s.transport.clone(),
                policy_version: s.policy_version,
                vessel_steps: s.vessel_steps,
                last_seen_unix_ms: s.last_seen_unix_ms,
            })
            .collect();
        list.sort_by(|a, b| a.worker_id.cmp(&b.worker_id));
        list
    }

    /// Copies what the learner keeps elsewhere (connected workers, queue depth, policy
    /// version) into the metrics; run before each scrape.
    pub fn refresh_metrics(&self) {
        let workers = self.live_workers();
        for t in sacmrl_metrics::TRANSPORTS {
            let n = workers.iter().filter(|w| w.transport == t).count();
            self.metrics
                .workers_connected
                .with_label_values(&[t])
                .set(n as i64);
        }
        self.metrics
            .ingest_queue_depth
            .set(self.queue_depth() as i64);
        self.metrics
            .policy_version
            .set(self.policy_version() as i64);
    }

    pub fn status(&self) -> v1::TrainingStatus {
        let workers = self.live_workers();
        let p = self.progress.lock().expect("progress lock").clone();
        let c = self.counters.lock().expect("counters lock");
        let (mut agent_eps, mut collisions, mut successes) = (0u64, 0u64, 0u64);
        for f in &c.window {
            agent_eps += u64::from(f.agent_episodes);
            collisions += u64::from(f.agent_collisions);
            successes += u64::from(f.success);
        }
        let rate = match (c.rate_samples.front(), c.rate_samples.back()) {
            (Some((t0, s0)), Some((t1, s1))) if t1 > t0 => {
                (s1 - s0) as f64 / t1.duration_since(*t0).as_secs_f64()
            }
            _ => 0.0,
        };
        v1::TrainingStatus {
            run_id: self.settings.run_id.clone(),
            policy_version: self.policy_version(),
            updates: p.updates,
            updates_total: p.updates_total,
            finished: p.finished,
            vessel_steps: c.vessel_steps,
            agent_steps: c.agent_steps,
            episodes: c.episodes,
            workers: workers.len() as u32,
            worker_list: workers
                .into_iter()
                .take(limits::MAX_STATUS_WORKERS)
                .collect(),
            collision_rate: collisions as f64 / agent_eps.max(1) as f64,
            success_rate: successes as f64 / (c.window.len().max(1)) as f64,
            mean_return: p.mean_return,
            quantile: p.quantile,
            cvar: p.cvar,
            vessel_steps_per_sec: rate,
            ingest_queue_depth: self.queue_depth() as u32,
            ingest_queue_capacity: self.ingest_tx.max_capacity() as u32,
            meta_rollouts_ingested: c.ingested,
            stale_dropped: p.stale_dropped,
            rejected: c
                .rejected
                .iter()
                .map(|(r, n)| v1::RejectCount {
                    reason: r.to_string(),
                    count: *n,
                })
                .collect(),
            meta_rollouts_by_shm: c.by_shm,
            meta_rollouts_by_grpc: c.by_grpc,
            update_seconds: p.update_seconds,
            wait_seconds: p.wait_seconds,
            admit_seconds: c.admit_seconds,
            bytes_by_shm: c.bytes_shm,
            bytes_by_grpc: c.bytes_grpc,
        }
    }
}

/// The metrics label of an episode outcome (one of `sacmrl_metrics::OUTCOMES`).
pub fn outcome_label(o: sacmrl_sim::Outcome) -> &'static str {
    use sacmrl_sim::Outcome;
    match o {
        Outcome::Goal => "goal",
        Outcome::VesselCollision => "vessel_collision",
        Outcome::ObstacleCollision => "obstacle_collision",
        Outcome::Timeout => "timeout",
        Outcome::OutOfArea => "out_of_area",
    }
}

#[cfg(test)]
mod metric_label_tests {
    use super::*;

    #[test]
    fn every_outcome_has_a_registered_label() {
        use sacmrl_sim::Outcome;
        for o in [
            Outcome::Goal,
            Outcome::VesselCollision,
            Outcome::ObstacleCollision,
            Outcome::Timeout,
            Outcome::OutOfArea,
        ] {
            assert!(
                sacmrl_metrics::OUTCOMES.contains(&outcome_label(o)),
                "{o:?}"
            );
        }
    }
}

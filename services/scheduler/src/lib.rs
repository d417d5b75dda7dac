//! The scheduler service: hosts the TSHR task distribution D_φ (`sacmrl-scheduler`) behind the
//! `sacmrl.v1.Scheduler` gRPC API — leases with deadlines, re-issue of expired and abandoned
//! leases, outcomes accepted once per task id — and persists its state so that a restart
//! resumes where it stopped.
//!
//! Design decisions:
//! - One `Mutex<Scheduler>`: every call is microseconds of work, so one lock is simpler and
//!   faster than anything finer.
//! - Persistence: the state (φ, CEM round, scores of the round so far, outstanding leases,
//!   counters) is written atomically (`sacmrl_fs::write_atomic`: unique temporary file, fsync,
//!   rename, fsync of the directory) at once whenever a report completes a CEM round, and
//!   otherwise at most every `persist_every_ms` while it changed, and at shutdown. One writer
//!   at a time ([`SchedulerService::persist`] holds a write lock and writes the newest state),
//!   so an older state never lands over a newer one. A write that fails (a full disk) is
//!   logged and retried by the next persist; a report that was applied is answered OK even
//!   then. A `kill -9` can lose at most that window of leases and reports, never φ or the
//!   round (unless the disk refused the write).
//! - A state file that does not parse or contradicts itself (a lease naming a task already
//!   scored) is refused at start with a message naming the file, never half-loaded.
//! - Metrics (`/metrics`, `sacmrl_scheduler_*`, `sacmrl_cem_*`) are copied from the
//!   scheduler's own counters at scrape time: the lease path is not touched.
//! - A lease carries the scenario as TOML and its z, so remote workers and external simulators
//!   need nothing but this API.
//! - Ownership: a lease is the worker id's that took it. Report and Abandon from another id
//!   are refused (FAILED_PRECONDITION; Abandon releases only the caller's own leases), and
//!   `CheckTask` tells the learner whether a push's worker id, z and importance weight are
//!   the lease's (for a task reported recently: a keyed 64-bit fingerprint of them, kept with
//!   the id). With the shared worker token a worker id is what the client says it is:
//!   ownership stops one worker from taking over another's leases by accident or by guessing
//!   task ids, not a holder of that token who knows another's id. Worker identities
//!   (`--worker-identities-file`, `sacmrl_runtime::security::check_worker_claim`) close that:
//!   the ids `NAME` and `NAME/...` are usable only with the token of identity `NAME`
//!   (PERMISSION_DENIED otherwise), in Lease, Report and Abandon here and in the learner's
//!   pushes and heartbeats.
//! - Bounds: leases per worker id and in total are capped (`--max-leases-per-worker`,
//!   `--max-leases`: RESOURCE_EXHAUSTED), lease bookkeeping is O(log n), every string is
//!   length-checked, Abandon lists are capped, and log lines show at most
//!   `sacmrl_proto::limits::MAX_LOGGED_BYTES` of what a client chose.
//! - Policy versions: the learner states its version with every `CheckTask`; a Report whose
//!   version is more than `MAX_REPORT_VERSION_AHEAD` beyond the newest stated (or saved) one
//!   is refused, so `Task.policy_version` cannot be set to 2^64 − 1. Versions at or below it
//!   are the learner's business (it refuses stale and future pushes).

use std::collections::{HashMap, VecDeque};
use std::hash::{BuildHasher, Hasher};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use anyhow::Context as _;
use serde::{Deserialize, Serialize};
use tonic::{Request, Response, Status};

use sacmrl_config::TrainConfig;
use sacmrl_proto::limits::{self, for_log};
use sacmrl_proto::v1;
use sacmrl_proto::v1::scheduler_server::{Scheduler as SchedulerApi, SchedulerServer};
use sacmrl_runtime::Shutdown;
use sacmrl_runtime::net::unix_ms;
use sacmrl_runtime::security::{Caller, check_worker_claim};
use sacmrl_scheduler::{LeaseLimits, Scheduler, SchedulerError, SchedulerState};

/// How a scheduler process runs.
#[derive(Debug, Clone)]
pub struct SchedulerArgs {
    pub config: TrainConfig,
    pub listen: String,
    /// The state file: restored at start when present, written while running.
    pub state_file: PathBuf,
    pub run_id: String,
    /// How long a lease lasts.
    pub lease_ms: u64,
    pub persist_every_ms: u64,
    pub ready_file: Option<PathBuf>,
    /// Prometheus `/metrics` address (`None`: the best-effort default 127.0.0.1:9101; `off`).
    pub metrics_listen: Option<String>,
    /// Caps on outstanding leases.
    pub lease_limits: LeaseLimits,
    /// TLS and the tokens the server accepts (`sacmrl_runtime::security`).
    pub security: sacmrl_runtime::security::ServerSecurity,
}

/// What the state file holds.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StateFile {
    pub run_id: String,
    pub generator: String,
    pub seed: u64,
    pub policy_version: u64,
    /// The scheduler role's state (what an in-process checkpoint's `scheduler.json` holds).
    pub scheduler: SchedulerState,
}

impl StateFile {
    /// Reads a state file.
    pub fn read(path: &Path) -> anyhow::Result<Self> {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))
    }
}

/// Fingerprints of a lease: its owner, and its z with the importance weight.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct LeasePrint {
    worker: u64,
    params: u64,
}

struct Inner {
    scheduler: Scheduler,
    /// The newest policy version reported (echoed in leases), at most
    /// `learner_version + MAX_REPORT_VERSION_AHEAD`.
    policy_version: u64,
    /// The newest policy version the learner stated (`CheckTask`), or the saved one.
    learner_version: u64,
    dirty: bool,
    /// The last [`RECENT_REPORTS`] reported task ids, oldest first, with their leases'
    /// fingerprints.
    recent: VecDeque<u64>,
    recent_prints: HashMap<u64, LeasePrint>,
}

/// How many reported task ids `CheckTask` still knows.
pub const RECENT_REPORTS: usize = 65_536;

impl Inner {
    fn remember_report(&mut self, task_id: u64, print: LeasePrint) {
        if self.recent.len() == RECENT_REPORTS
            && let Some(old) = self.recent.pop_front()
        {
            self.recent_prints.remove(&old);
        }
        self.recent.push_back(task_id);
        self.recent_prints.insert(task_id, print);
    }
}

/// A keyed fingerprint (the key is drawn per process, so a client cannot aim at a collision).
fn print_of(
    keys: &std::collections::hash_map::RandomState,
    worker: &str,
    z: &[f64],
    w: f64,
) -> LeasePrint {
    let mut h = keys.build_hasher();
    h.write(worker.as_bytes());
    let worker_print = h.finish();
    let mut h = keys.build_hasher();
    for x in z {
        h.write_u64(x.to_bits());
    }
    h.write_u64(w.to_bits());
    LeasePrint {
        worker: worker_print,
        params: h.finish(),
    }
}

fn bad_worker_id(id: &str) -> Option<Status> {
    limits::check_worker_id(id)
        .err()
        .map(|e| Status::invalid_argument(e.to_string()))
}

/// The gRPC service.
#[derive(Clone)]
pub struct SchedulerService {
    inner: Arc<Mutex<Inner>>,
    /// Held while the state file is written: one writer at a time.
    writer: Arc<Mutex<()>>,
    config: Arc<TrainConfig>,
    run_id: String,
    lease_ms: u64,
    state_file: PathBuf,
    z_names: Arc<Vec<String>>,
    print_keys: Arc<std::collections::hash_map::RandomState>,
    max_vessels: usize,
}

impl std::fmt::Debug for SchedulerService {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("SchedulerService")
            .field("run_id", &self.run_id)
            .field("state_file", &self.state_file)
            .finish()
    }
}

fn internal(e: impl std::fmt::Display) -> Status {
    Status::internal(e.to_string())
}

impl SchedulerService {
    /// Builds the scheduler of `args.config`, restoring `args.state_file` when it exists.
    pub fn new(args: &SchedulerArgs) -> anyhow::Result<Self> {
        let mut scheduler = args.config.build_scheduler()?;
        scheduler.set_lease_limits(args.lease_limits);
        let mut policy_version = 0;
        if args.state_file.exists() {
            let saved = StateFile::read(&args.state_file)?;
            anyhow::ensure!(
                saved.generator == args.config.task.generator && saved.seed == args.config.seed,
                "{} was written for generator `{}` seed {}, the config has `{}` seed {}",
                args.state_file.display(),
                saved.generator,
                saved.seed,
                args.config.task.generator,
                args.config.seed
            );
            scheduler.restore(saved.scheduler).with_context(|| {
                format!(
                    "refusing the scheduler state file {} (move it away to start the sampler \
                     afresh)",
                    args.state_file.display()
                )
            })?;
            policy_version = saved.policy_version;
            let st = scheduler.stats();
            tracing::info!(
                round = st.round,
                outstanding = st.outstanding,
                completed = st.completed,
                "restored scheduler state from {}",
                args.state_file.display()
            );
        }
        let max_vessels = scheduler.max_vessels();
        let z_names = scheduler
            .generator()
            .dims()
            .iter()
            .map(|d| d.name.to_string())
            .collect();
        Ok(Self {
            inner: Arc::new(Mutex::new(Inner {
                scheduler,
                policy_version,
                learner_version: policy_version,
                dirty: true,
                recent: Default::default(),
                recent_prints: Default::default(),
            })),
            writer: Arc::new(Mutex::new(())),
            config: Arc::new(args.config.clone()),
            run_id: args.run_id.clone(),
            lease_ms: args.lease_ms,
            state_file: args.state_file.clone(),
            z_names: Arc::new(z_names),
            print_keys: Arc::new(Default::default()),
            max_vessels,
        })
    }

    /// A report's episodes: at most K of them, each valid (`episode_from_proto`: known
    /// outcomes, finite values in range, bounded names) with at most the run's vessel slots.
    fn check_episodes(&self, episodes: &[v1::EpisodeOutcome]) -> Result<(), Status> {
        let max = self.config.task.episodes_per_task as usize;
        if episodes.len() > max {
            return Err(Status::invalid_argument(format!(
                "{} episodes, a task has {max}",
                episodes.len()
            )));
        }
        for (i, e) in episodes.iter().enumerate() {
            if e.vessels.len() > self.max_vessels {
                return Err(Status::invalid_argument(format!(
                    "episodes[{i}] has {} vessels, the run has {} vessel slots",
                    e.vessels.len(),
                    self.max_vessels
                )));
            }
            sacmrl_proto::episode_from_proto(e)
                .map_err(|err| Status::invalid_argument(format!("episodes[{i}]: {err}")))?;
        }
        Ok(())
    }

    /// Writes the state file if anything changed since the last write. One writer at a time,
    /// each writing the newest state; a failed write leaves the state marked changed, so the
    /// next call tries again.
    pub fn persist(&self) -> anyhow::Result<()> {
        let _writing = self.writer.lock().unwrap_or_else(|p| p.into_inner());
        let bytes = {
            let mut g = self.inner.lock().expect("scheduler lock");
            if !g.dirty {
                return Ok(());
            }
            g.dirty = false;
            let file = StateFile {
                run_id: self.run_id.clone(),
                generator: self.config.task.generator.clone(),
                seed: self.config.seed,
                policy_version: g.policy_version,
                scheduler: g.scheduler.state(),
            };
            serde_json::to_vec(&file)?
        };
        let written = sacmrl_runtime::write_atomic(&self.state_file, &bytes);
        if written.is_err() {
            self.inner.lock().expect("scheduler lock").dirty = true;
        }
        written
    }

    /// The scheduler's counters as the metrics take them.
    pub fn metric_counts(&self) -> sacmrl_metrics::SchedulerCounts {
        let g = self.inner.lock().expect("scheduler lock");
        let st = g.scheduler.stats();
        sacmrl_metrics::SchedulerCounts {
            issued: st.issued,
            expired: st.expired,
            completed: st.completed,
            abandoned: st.abandoned,
            outstanding: st.outstanding as u64,
            round: st.round,
            free_dims: st.free_dims,
            phi: st.phi,
        }
    }

    /// The state as the API reports it.
    pub fn state(&self) -> v1::SchedulerState {
        let g = self.inner.lock().expect("scheduler lock");
        let st = g.scheduler.stats();
        let per_dim = if st.free_dims.is_empty() {
            0
        } else {
            (st.phi.len() / st.free_dims.len()) as u32
        };
        v1::SchedulerState {
            generator: self.config.task.generator.clone(),
            sampler_mode: self
                .config
                .sampler
                .get("mode")
                .and_then(|v| v.as_str())
                .unwrap_or("cem")
                .to_string(),
            round: st.round,
            free_dims: st.free_dims,
            phi: st.phi,
            phi_per_dim: per_dim,
            outstanding: st.outstanding as u64,
            issued: st.issued,
            completed: st.completed,
            expired: st.expired,
            abandoned: st.abandoned,
        }
    }
}

#[tonic::async_trait]
impl SchedulerApi for SchedulerService {
    async fn lease(
        &self,
        request: Request<v1::LeaseRequest>,
    ) -> Result<Response<v1::LeaseReply>, Status> {
        let caller = Caller::of(&request);
        let req = request.into_inner();
        if let Some(status) = bad_worker_id(&req.worker_id) {
            return Err(status);
        }
        check_worker_claim(caller.as_ref(), &req.worker_id)?;
        let n = match req.max_tasks {
            0 => 1,
            n if n <= 64 => n as usize,
            n => {
                return Err(Status::invalid_argument(format!(
                    "max_tasks {n} is over 64"
                )));
            }
        };
        let now = unix_ms();
        let deadline = now + self.lease_ms;
        let mut g = self.inner.lock().expect("scheduler lock");
        let version = g.policy_version;
        let mut tasks = Vec::with_capacity(n);
        for _ in 0..n {
            let spec = match g.scheduler.lease_next_for(&req.worker_id, now, deadline) {
                Ok(spec) => spec,
                // A cap reached after some tasks: hand out those.
                Err(SchedulerError::LeaseLimit(_)) if !tasks.is_empty() => break,
                Err(SchedulerError::LeaseLimit(message)) => {
                    return Err(Status::resource_exhausted(message));
                }
                Err(e) => return Err(internal(e)),
            };
            tasks.push(sacmrl_proto::task_to_proto(
                &spec,
                &self.config.task.generator,
                &self.z_names,
                version,
                deadline,
            ));
        }
        g.dirty = true;
        Ok(Response::new(v1::LeaseReply { tasks }))
    }

    async fn report(
        &self,
        request: Request<v1::ReportRequest>,
    ) -> Result<Response<v1::ReportReply>, Status> {
        let caller = Caller::of(&request);
        let req = request.into_inner();
        if let Some(status) = bad_worker_id(&req.worker_id) {
            return Err(status);
        }
        check_worker_claim(caller.as_ref(), &req.worker_id)?;
        if !req.meta_return.is_finite() {
            return Err(Status::invalid_argument(format!(
                "meta_return {} is not finite",
                req.meta_return
            )));
        }
        // The same plausible range as the learner's admission gate: a score far outside it
        // would dominate the CEM's weighted quantile and refit.
        let limit = sacmrl_proto::limits::MAX_ABS_RETURN;
        if req.meta_return.abs() > limit {
            return Err(Status::invalid_argument(format!(
                "meta_return {} is outside the plausible range [-{limit}, {limit}]",
                req.meta_return
            )));
        }
        self.check_episodes(&req.episodes)?;
        let (round_completed, round) = {
            let mut g = self.inner.lock().expect("scheduler lock");
            let owner = match g.scheduler.owner(req.task_id) {
                None => {
                    return Err(Status::not_found(format!(
                        "task {} is not leased (unknown, already reported or from before a \
                         restart)",
                        req.task_id
                    )));
                }
                Some(o) => o,
            };
            if !owner.is_empty() && owner != req.worker_id {
                return Err(Status::failed_precondition(format!(
                    "task {} is leased to another worker id (an expired lease is re-issued): \
                     report only your own leases",
                    req.task_id
                )));
            }
            let highest = g
                .learner_version
                .saturating_add(limits::MAX_REPORT_VERSION_AHEAD);
            if req.policy_version > highest {
                return Err(Status::failed_precondition(format!(
                    "policy_version {} is beyond any the learner published (newest it stated: \
                     {}; at most {} ahead is accepted)",
                    req.policy_version,
                    g.learner_version,
                    limits::MAX_REPORT_VERSION_AHEAD
                )));
            }
            let print = {
                let (z, w) = g
                    .scheduler
                    .lease_params(req.task_id)
                    .ok_or_else(|| internal("a leased task without its sampler task"))?;
                let owner = g.scheduler.owner(req.task_id).unwrap_or_default();
                print_of(&self.print_keys, owner, &z, w)
            };
            let before = g.scheduler.stats().round;
            g.scheduler
                .report(req.task_id, req.meta_return)
                .map_err(internal)?;
            g.policy_version = g.policy_version.max(req.policy_version);
            g.remember_report(req.task_id, print);
            g.dirty = true;
            let after = g.scheduler.stats().round;
            (after > before, after)
        };
        if round_completed {
            // φ moved: make it durable before answering. The report is applied whatever the
            // disk says, so it is answered OK; a failed write is logged and retried by the
            // periodic persister.
            let me = self.clone();
            match tokio::task::spawn_blocking(move || me.persist()).await {
                Ok(Ok(())) => {}
                Ok(Err(e)) => tracing::error!(
                    round,
                    "saving the scheduler state after a completed CEM round failed (retried \
                     by the next persist): {e:#}"
                ),
                Err(e) => tracing::error!(round, "saving the scheduler state: {e}"),
            }
            tracing::info!(round, "CEM round completed");
        }
        Ok(Response::new(v1::ReportReply {
            round_completed,
            round,
        }))
    }

    async fn abandon(
        &self,
        request: Request<v1::AbandonRequest>,
    ) -> Result<Response<v1::AbandonReply>, Status> {
        let caller = Caller::of(&request);
        let req = request.into_inner();
        if let Some(status) = bad_worker_id(&req.worker_id) {
            return Err(status);
        }
        check_worker_claim(caller.as_ref(), &req.worker_id)?;
        if req.task_ids.len() > limits::MAX_ABANDON_TASK_IDS {
            return Err(Status::invalid_argument(format!(
                "{} task ids in one Abandon call is over the limit of {}",
                req.task_ids.len(),
                limits::MAX_ABANDON_TASK_IDS
            )));
        }
        let mut g = self.inner.lock().expect("scheduler lock");
        // Only the caller's own (or nobody's) leases; others' are left alone and not counted.
        let released = req
            .task_ids
            .iter()
            .filter(|&&id| {
                g.scheduler
                    .owner(id)
                    .is_some_and(|o| o.is_empty() || o == req.worker_id)
                    && g.scheduler.abandon(id)
            })
            .count() as u32;
        if released > 0 {
            g.dirty = true;
        }
        tracing::info!(
            worker = %for_log(&req.worker_id),
            asked = req.task_ids.len(),
            released,
            "leases abandoned"
        );
        Ok(Response::new(v1::AbandonReply { released }))
    }

    async fn get_state(
        &self,
        _request: Request<v1::GetStateRequest>,
    ) -> Result<Response<v1::SchedulerState>, Status> {
        Ok(Response::new(self.state()))
    }

    async fn check_task(
        &self,
        request: Request<v1::CheckTaskRequest>,
    ) -> Result<Response<v1::CheckTaskReply>, Status> {
        let req = request.into_inner();
        let id = req.task_id;
        let mut g = self.inner.lock().expect("scheduler lock");
        g.learner_version = g.learner_version.max(req.learner_policy_version);
        let lease = g.scheduler.owner(id).map(|owner| {
            let (z, w) = g.scheduler.lease_params(id).unwrap_or_default();
            print_of(&self.print_keys, owner, &z, w)
        });
        let recent = g.recent_prints.get(&id).copied();
        let (matches, mismatch) = match (lease.or(recent), req.worker_id.is_empty()) {
            (Some(expected), false) => {
                let stated = print_of(
                    &self.print_keys,
                    &req.worker_id,
                    &req.z,
                    req.importance_weight,
                );
                let unowned = print_of(&self.print_keys, "", &[], 0.0).worker;
                if expected.worker != stated.worker && expected.worker != unowned {
                    (false, "worker_id")
                } else if expected.params != stated.params {
                    (false, "z_or_importance_weight")
                } else {
                    (true, "")
                }
            }
            _ => (false, ""),
        };
        Ok(Response::new(v1::CheckTaskReply {
            leased: lease.is_some(),
            recently_reported: recent.is_some(),
            matches,
            mismatch: mismatch.into(),
        }))
    }

    async fn get_run_config(
        &self,
        _request: Request<v1::GetRunConfigRequest>,
    ) -> Result<Response<v1::RunConfig>, Status> {
        let max_vessels = self
            .inner
            .lock()
            .expect("scheduler lock")
            .scheduler
            .max_vessels();
        Ok(Response::new(v1::RunConfig {
            run_id: self.run_id.clone(),
            seed: self.config.seed,
            env_toml: toml::to_string(&self.config.env).map_err(internal)?,
            worker_toml: toml::to_string(&self.config.worker).map_err(internal)?,
            max_vessels: max_vessels as u32,
            obs_dim: self.config.env.obs_dim() as u32,
        }))
    }
}

/// Runs the scheduler until `shutdown`; returns the bound address through `on_bound`.
pub async fn serve(
    args: SchedulerArgs,
    shutdown: Shutdown,
    on_bound: impl FnOnce(SocketAddr),
) -> anyhow::Result<()> {
    let service = SchedulerService::new(&args)?;
    let (listener, addr) = sacmrl_runtime::bind(&args.listen).await?;
    let metrics = sacmrl_metrics::SchedulerMetrics::new()?;
    let refresh: sacmrl_metrics::Refresh = {
        let (service, metrics) = (service.clone(), metrics.clone());
        Arc::new(move || metrics.set(&service.metric_counts()))
    };
    let metrics_addr = {
        let sd = shutdown.clone();
        sacmrl_metrics::serve_flag(
            args.metrics_listen.as_deref(),
            Some(sacmrl_metrics::DEFAULT_SCHEDULER_METRICS_ADDR),
            metrics.registry.clone(),
            Some(refresh),
            async move { sd.wait().await },
        )
        .await?
    };
    if let Some(path) = &args.ready_file {
        sacmrl_runtime::write_ready_file_with_metrics(path, "scheduler", addr, metrics_addr)?;
    }
    on_bound(addr);
    tracing::info!(%addr, run_id = %args.run_id, "scheduler listening");
    let persister = {
        let service = service.clone();
        let shutdown = shutdown.clone();
        let every = Duration::from_millis(args.persist_every_ms.max(10));
        tokio::spawn(async move {
            let mut tick = tokio::time::interval(every);
            loop {
                tokio::select! {
                    _ = tick.tick() => {}
                    _ = shutdown.wait() => break,
                }
                let s = service.clone();
                match tokio::task::spawn_blocking(move || s.persist()).await {
                    Ok(Err(e)) => tracing::warn!("persisting scheduler state: {e:#}"),
                    Err(e) => tracing::warn!("persisting scheduler state: {e}"),
                    Ok(Ok(())) => {}
                }
            }
        })
    };
    let health = sacmrl_runtime::health_service(&["sacmrl.v1.Scheduler"]).await;
    let api = SchedulerServer::new(service.clone())
        .max_decoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES);
    let incoming = tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true));
    let sd = shutdown.clone();
    args.security
        .server()?
        .add_service(health)
        .add_service(sacmrl_proto::net::reflection_service())
        .add_service(api)
        .serve_with_incoming_shutdown(incoming, async move { sd.wait().await })
        .await
        .context("scheduler server")?;
    let _ = persister.await;
    service.persist()?;
    tracing::info!("scheduler state saved to {}", args.state_file.display());
    Ok(())
}

/// Loads a config file for a service (following `base`).
pub fn load_config(path: &Path) -> anyhow::Result<TrainConfig> {
    TrainConfig::load(path).with_context(|| format!("loading {}", path.display()))
}

/// Command-line arguments of the scheduler (`sacmrl scheduler` and `sacmrl-scheduler`).
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct SchedulerCli {
    /// Training config (TOML; `base` followed).
    #[arg(long)]
    pub config: PathBuf,
    /// Address to listen on (port 0 picks a free port).
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_SCHEDULER_ADDR)]
    pub listen: String,
    /// State file: restored at start when present, kept up to date while running.
    #[arg(long, default_value = "scheduler-state.json")]
    pub state_file: PathBuf,
    /// Run id (names the shared-memory services of a local training).
    #[arg(long, default_value = "default")]
    pub run_id: String,
    /// Lease duration in milliseconds.
    #[arg(long, default_value_t = 60_000)]
    pub lease_ms: u64,
    /// Write the state at most this often while it changes (and at every CEM round).
    #[arg(long, default_value_t = 500)]
    pub persist_every_ms: u64,
    /// Write `{"role","addr","pid","metrics_addr"}` here once listening.
    #[arg(long)]
    pub ready_file: Option<PathBuf>,
    /// Prometheus `/metrics` address (port 0 picks a free port; `off` turns it off). Default
    /// 127.0.0.1:9101, best effort: if that port is busy the scheduler runs without metrics.
    #[arg(long)]
    pub metrics_listen: Option<String>,
    /// Most leases outstanding at once (more: RESOURCE_EXHAUSTED).
    #[arg(long, default_value_t = limits::DEFAULT_MAX_LEASES)]
    pub max_leases: usize,
    /// Most leases one worker id holds at once (more: RESOURCE_EXHAUSTED).
    #[arg(long, default_value_t = limits::DEFAULT_MAX_LEASES_PER_WORKER)]
    pub max_leases_per_worker: usize,
    /// TLS and tokens; a supervisor passes them in `SACMRL_*` variables, not as flags.
    #[command(flatten)]
    #[serde(skip)]
    pub security: sacmrl_runtime::security::SecurityArgs,
}

impl SchedulerCli {
    /// The arguments of a scheduler on `config` with every other argument at its default.
    pub fn new(config: PathBuf) -> anyhow::Result<Self> {
        // The defaults are clap's: parse with a stand-in for the one required argument.
        let mut cli: Self = sacmrl_runtime::argv::from_argv(&["--config=-".to_owned()])?;
        cli.config = config;
        Ok(cli)
    }
}

/// Runs the scheduler process until SIGTERM/SIGINT.
pub fn run_cli(cli: SchedulerCli) -> anyhow::Result<()> {
    let security = cli.security.server("scheduler", &cli.listen)?;
    let config = load_config(&cli.config)?;
    let args = SchedulerArgs {
        config,
        listen: cli.listen,
        state_file: cli.state_file,
        run_id: cli.run_id,
        lease_ms: cli.lease_ms,
        persist_every_ms: cli.persist_every_ms,
        ready_file: cli.ready_file,
        metrics_listen: cli.metrics_listen,
        lease_limits: LeaseLimits {
            max_outstanding: cli.max_leases.max(1),
            max_per_worker: cli.max_leases_per_worker.max(1),
        },
        security,
    };
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    rt.block_on(async move {
        let shutdown = Shutdown::new();
        shutdown.on_signals()?;
        serve(args, shutdown, |_| {}).await
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use sacmrl_runtime::argv::{from_argv, to_argv};
    use tonic::Code;

    /// The embedded default config with a CEM batch of 4 (a round after 4 reports).
    fn config(seed: u64) -> TrainConfig {
        let text = include_str!("../../../configs/train.toml")
            .replace("batch_size = 32", "batch_size = 4");
        let mut c = TrainConfig::from_toml_str(&text, "train.toml").unwrap();
        c.seed = seed;
        c
    }

    fn args(state_file: &Path, seed: u64) -> SchedulerArgs {
        SchedulerArgs {
            config: config(seed),
            listen: "127.0.0.1:0".into(),
            state_file: state_file.to_path_buf(),
            run_id: "unit".into(),
            lease_ms: 60_000,
            persist_every_ms: 500,
            ready_file: None,
            metrics_listen: None,
            lease_limits: LeaseLimits::UNLIMITED,
            security: sacmrl_runtime::security::SecurityArgs {
                insecure: true,
                ..Default::default()
            }
            .server("scheduler", "127.0.0.1:0")
            .unwrap(),
        }
    }

    fn rt() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    fn lease(
        rt: &tokio::runtime::Runtime,
        svc: &SchedulerService,
        worker: &str,
        n: u32,
    ) -> Vec<v1::Task> {
        rt.block_on(svc.lease(Request::new(v1::LeaseRequest {
            worker_id: worker.into(),
            max_tasks: n,
        })))
        .unwrap()
        .into_inner()
        .tasks
    }

    fn report(
        rt: &tokio::runtime::Runtime,
        svc: &SchedulerService,
        req: v1::ReportRequest,
    ) -> Result<v1::ReportReply, Status> {
        rt.block_on(svc.report(Request::new(req)))
            .map(Response::into_inner)
    }

    #[test]
    fn a_cem_round_is_saved_and_a_restarted_scheduler_goes_on_from_it() {
        let dir = tempfile::tempdir().unwrap();
        let file = dir.path().join("state.json");
        let rt = rt();
        let svc = SchedulerService::new(&args(&file, 3)).unwrap();
        let tasks = lease(&rt, &svc, "w1", 4);
        assert_eq!(tasks.len(), 4);
        let mut last = None;
        for (i, t) in tasks.iter().enumerate() {
            last = Some(
                report(
                    &rt,
                    &svc,
                    v1::ReportRequest {
                        task_id: t.task_id,
                        meta_return: -(i as f64),
                        worker_id: "w1".into(),
                        ..Default::default()
                    },
                )
                .unwrap(),
            );
        }
        let last = last.unwrap();
        assert!(last.round_completed && last.round == 1, "{last:?}");
        // The completed round was written before the answer.
        let saved = StateFile::read(&file).unwrap();
        assert_eq!((saved.run_id.as_str(), saved.seed), ("unit", 3));
        let restarted = SchedulerService::new(&args(&file, 3)).unwrap();
        let st = restarted.state();
        assert_eq!((st.round, st.completed, st.outstanding), (1, 4, 0));
        assert_eq!(st.phi, svc.state().phi);
        // A state file of another run's seed is refused, not silently mixed in.
        let e = SchedulerService::new(&args(&file, 4)).unwrap_err();
        assert!(format!("{e:#}").contains("seed 3"), "{e:#}");
    }

    #[test]
    fn reports_of_other_workers_unknown_tasks_and_implausible_values_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let rt = rt();
        let svc = SchedulerService::new(&args(&dir.path().join("s.json"), 1)).unwrap();
        let t = lease(&rt, &svc, "w1", 1).remove(0);
        let req = |worker: &str, meta_return: f64| v1::ReportRequest {
            task_id: t.task_id,
            meta_return,
            worker_id: worker.into(),
            ..Default::default()
        };
        let code = |r: Result<v1::ReportReply, Status>| r.unwrap_err().code();
        assert_eq!(
            code(report(&rt, &svc, req("w2", 1.0))),
            Code::FailedPrecondition
        );
        assert_eq!(
            code(report(&rt, &svc, req("w1", f64::NAN))),
            Code::InvalidArgument
        );
        assert_eq!(
            code(report(&rt, &svc, req("w1", 1e12))),
            Code::InvalidArgument
        );
        let ahead = v1::ReportRequest {
            policy_version: limits::MAX_REPORT_VERSION_AHEAD + 1,
            ..req("w1", 1.0)
        };
        assert_eq!(code(report(&rt, &svc, ahead)), Code::FailedPrecondition);
        let too_many = v1::ReportRequest {
            episodes: vec![v1::EpisodeOutcome::default(); 2],
            ..req("w1", 1.0)
        };
        assert_eq!(code(report(&rt, &svc, too_many)), Code::InvalidArgument);
        // None of those counted: the owner's report is taken, once.
        assert!(report(&rt, &svc, req("w1", 1.0)).is_ok());
        assert_eq!(code(report(&rt, &svc, req("w1", 1.0))), Code::NotFound);
        assert_eq!(svc.state().completed, 1);
    }

    #[test]
    fn abandon_releases_only_the_callers_own_leases() {
        let dir = tempfile::tempdir().unwrap();
        let rt = rt();
        let svc = SchedulerService::new(&args(&dir.path().join("s.json"), 1)).unwrap();
        let ids: Vec<u64> = lease(&rt, &svc, "w1", 2)
            .iter()
            .map(|t| t.task_id)
            .collect();
        let abandon = |worker: &str| {
            rt.block_on(svc.abandon(Request::new(v1::AbandonRequest {
                task_ids: ids.clone(),
                worker_id: worker.into(),
            })))
            .unwrap()
            .into_inner()
            .released
        };
        assert_eq!(abandon("w2"), 0);
        assert_eq!(svc.state().abandoned, 0);
        assert_eq!(abandon("w1"), 2);
        assert_eq!(svc.state().abandoned, 2);
        // An abandoned task is the next one handed out, to anyone.
        let again: Vec<u64> = lease(&rt, &svc, "w2", 2)
            .iter()
            .map(|t| t.task_id)
            .collect();
        let (mut a, mut b) = (again.clone(), ids.clone());
        a.sort_unstable();
        b.sort_unstable();
        assert_eq!(a, b);
        assert_eq!(svc.state().issued, 2, "re-issued, not drawn anew");
    }

    #[test]
    fn check_task_compares_worker_z_and_weight_with_the_lease_and_remembers_reports() {
        let dir = tempfile::tempdir().unwrap();
        let rt = rt();
        let svc = SchedulerService::new(&args(&dir.path().join("s.json"), 1)).unwrap();
        let t = lease(&rt, &svc, "w1", 1).remove(0);
        let check = |worker: &str, z: Vec<f64>, w: f64| {
            rt.block_on(svc.check_task(Request::new(v1::CheckTaskRequest {
                task_id: t.task_id,
                worker_id: worker.into(),
                z,
                importance_weight: w,
                learner_policy_version: 0,
            })))
            .unwrap()
            .into_inner()
        };
        let ok = check("w1", t.z.clone(), t.importance_weight);
        assert!(ok.leased && ok.matches && !ok.recently_reported, "{ok:?}");
        let other = check("w2", t.z.clone(), t.importance_weight);
        assert_eq!(
            (other.matches, other.mismatch.as_str()),
            (false, "worker_id")
        );
        let mut z = t.z.clone();
        z[0] = 1.0 - z[0];
        let moved = check("w1", z, t.importance_weight);
        assert_eq!(
            (moved.matches, moved.mismatch.as_str()),
            (false, "z_or_importance_weight")
        );
        let reweighted = check("w1", t.z.clone(), t.importance_weight * 2.0);
        assert!(!reweighted.matches);
        report(
            &rt,
            &svc,
            v1::ReportRequest {
                task_id: t.task_id,
                meta_return: 0.5,
                worker_id: "w1".into(),
                ..Default::default()
            },
        )
        .unwrap();
        let after = check("w1", t.z.clone(), t.importance_weight);
        assert!(
            !after.leased && after.recently_reported && after.matches,
            "{after:?}"
        );
    }

    #[test]
    fn the_command_line_a_supervisor_builds_parses_back() {
        let cli = SchedulerCli {
            listen: "0.0.0.0:0".into(),
            state_file: "run dir/scheduler-state.json".into(),
            run_id: "r-1".into(),
            lease_ms: 1234,
            ready_file: Some("run dir/.scheduler.ready".into()),
            metrics_listen: Some("off".into()),
            max_leases: 9,
            ..SchedulerCli::new("configs/train.toml".into()).unwrap()
        };
        let back: SchedulerCli = from_argv(&to_argv(&cli).unwrap()).unwrap();
        assert_eq!(
            serde_json::to_value(&back).unwrap(),
            serde_json::to_value(&cli).unwrap()
        );
        // `new` leaves clap's defaults.
        let d = SchedulerCli::new("x.toml".into()).unwrap();
        assert_eq!(d.lease_ms, 60_000);
        assert_eq!(d.config, std::path::PathBuf::from("x.toml"));
        assert!(d.ready_file.is_none());
    }
}

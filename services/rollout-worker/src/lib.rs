//! The rollout-worker service: lease tasks from the scheduler, run them as RL² meta-rollouts
//! with the pure-Rust policy (`sacmrl-rollout`), push each finished meta-rollout whole to the
//! learner (iceoryx2 shared memory on the learner's host, gRPC from anywhere), then report its
//! outcome to the scheduler.
//!
//! Design decisions:
//! - Two halves: a rollout thread (the simulator and the network: CPU-bound, no async) and a
//!   small tokio runtime for the network (lease prefetch, pushes, reports, heartbeats, policy
//!   watch). They meet in bounded channels, so a slow learner or scheduler stalls the
//!   simulator instead of growing memory.
//! - Nothing half-written reaches the learner: only finished meta-rollouts are sent, each as
//!   one `PushTrajectories` call or one shared-memory sample.
//! - Every RPC retries with exponential backoff while the peer is unavailable, so a worker
//!   rides out a restart of the scheduler or the learner; answers that will not change
//!   (stale, unknown task, invalid) are logged and the meta-rollout is dropped.
//! - Metrics (`sacmrl_worker_*`) are off unless `--metrics-listen` is given: a host runs many
//!   workers, and the learner already counts what they deliver.
//! - SIGTERM/SIGINT: the rollout thread stops at the next step; meta-rollouts already finished
//!   are still pushed and reported (within a grace period); every other lease the worker holds
//!   is abandoned, so the scheduler re-issues it at once; the worker says it is leaving.

use std::collections::HashSet;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::Context as _;
use prost::Message as _;
use sacmrl_runtime::Channel;
use tokio::sync::mpsc;
use tonic::Code;

use sacmrl_infer::PolicyWeights;
use sacmrl_proto::v1;
use sacmrl_proto::v1::learner_client::LearnerClient;
use sacmrl_proto::v1::scheduler_client::SchedulerClient;
use sacmrl_rollout::{MetaRollout, RolloutError, RolloutWorker, TaskSupplier, WorkerConfig};
use sacmrl_runtime::Shutdown;
use sacmrl_runtime::net::Backoff;
use sacmrl_scheduler::TaskSpec;
use sacmrl_sim::EnvConfig;

/// How trajectories and policies travel.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum, serde::Serialize)]
#[serde(rename_all = "kebab-case")]
pub enum TransportKind {
    /// iceoryx2 shared memory (the learner's host only).
    Shm,
    /// gRPC (any host).
    Grpc,
}

impl TransportKind {
    pub fn label(self) -> &'static str {
        match self {
            Self::Shm => "shm",
            Self::Grpc => "grpc",
        }
    }
}

/// Command-line arguments of a worker (`sacmrl worker` and `sacmrl-rollout-worker`).
/// `sacmrl_runtime::argv::to_argv` turns them back into a command line (security aside).
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct WorkerCli {
    /// The scheduler's address.
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_SCHEDULER_ADDR)]
    pub scheduler: String,
    /// The learner's address.
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_LEARNER_ADDR)]
    pub learner: String,
    /// Trajectory and policy transport: shm (same host as the learner) or grpc.
    #[arg(long, value_enum, default_value_t = TransportKind::Grpc)]
    pub transport: TransportKind,
    /// Worker id (default: host name and process id).
    #[arg(long)]
    pub worker_id: Option<String>,
    /// Seed of the action draws (default: mixed from the run seed and the worker id).
    #[arg(long)]
    pub seed: Option<u64>,
    /// Tasks leased ahead of need.
    #[arg(long, default_value_t = 4)]
    pub prefetch: usize,
    /// Overrides the run config's worker.n_envs.
    #[arg(long)]
    pub n_envs: Option<usize>,
    /// Seconds to finish pushing completed meta-rollouts after SIGTERM.
    #[arg(long, default_value_t = 10)]
    pub grace_s: u64,
    /// Prometheus `/metrics` address (port 0 picks a free port). Off unless given: workers are
    /// many, so a fixed default port would clash on one host; in a container use
    /// 0.0.0.0:9103. The bound address is logged.
    #[arg(long)]
    pub metrics_listen: Option<String>,
    /// TLS (the CA that signed the servers' certificates) and the worker token it presents.
    /// A supervisor passes them in `SACMRL_*` variables, not as flags.
    #[command(flatten)]
    #[serde(skip)]
    pub security: sacmrl_runtime::security::SecurityArgs,
}

impl WorkerCli {
    /// A worker's arguments with every one at its default.
    pub fn new() -> anyhow::Result<Self> {
        sacmrl_runtime::argv::from_argv(&[])
    }
}

/// Leases the worker holds and has not reported (abandoned at shutdown).
type Held = Arc<Mutex<HashSet<u64>>>;

/// The rollout thread's task supplier: tasks the prefetcher leased.
struct ChannelSupplier {
    rx: mpsc::Receiver<TaskSpec>,
}

impl TaskSupplier for ChannelSupplier {
    fn next_task(&mut self) -> Result<TaskSpec, RolloutError> {
        self.rx
            .blocking_recv()
            .ok_or_else(|| RolloutError::Supplier("the worker is shutting down".into()))
    }
}

/// A finished meta-rollout on its way out.
struct Outgoing {
    rollout: MetaRollout,
    /// Already delivered over shared memory: only the report is left.
    delivered: bool,
}

/// The seed of a worker's episodes: the run seed mixed with the worker's id.
fn worker_seed(run_seed: u64, worker_id: &str) -> u64 {
    use sacmrl_sim::seed::{mix_seed, name_stream};
    mix_seed(run_seed, name_stream(worker_id))
}

fn retryable(code: Code) -> bool {
    matches!(
        code,
        Code::Unavailable
            | Code::Unknown
            | Code::DeadlineExceeded
            | Code::ResourceExhausted
            | Code::Cancelled
    )
}

/// Calls `f` until it succeeds, a non-retryable status comes back, or shutdown.
async fn with_retry<T, F, Fut>(
    what: &str,
    shutdown: &Shutdown,
    mut f: F,
) -> Result<T, tonic::Status>
where
    F: FnMut() -> Fut,
    Fut: std::future::Future<Output = Result<T, tonic::Status>>,
{
    let mut backoff = Backoff::new(Duration::from_millis(100), Duration::from_secs(5));
    let mut warned = false;
    loop {
        match f().await {
            Ok(v) => {
                if warned {
                    tracing::info!("{what}: reconnected");
                }
                return Ok(v);
            }
            Err(s) if retryable(s.code()) && !shutdown.is_triggered() => {
                if !warned {
                    tracing::warn!("{what}: {} — retrying with backoff", s.message());
                    warned = true;
                }
                let d = backoff.next_delay();
                tokio::select! {
                    _ = tokio::time::sleep(d) => {}
                    _ = shutdown.wait() => return Err(tonic::Status::cancelled("shutting down")),
                }
            }
            Err(s) => return Err(s),
        }
    }
}

/// Everything a worker learns from the cluster at start.
struct Setup {
    env: EnvConfig,
    worker: WorkerConfig,
    max_vessels: usize,
    run_id: String,
    seed: u64,
    weights: PolicyWeights,
}

async fn setup(
    cli: &WorkerCli,
    scheduler: &mut SchedulerClient<Channel>,
    learner: &mut LearnerClient<Channel>,
    shutdown: &Shutdown,
) -> anyhow::Result<Setup> {
    let rc = with_retry("scheduler GetRunConfig", shutdown, || {
        let mut s = scheduler.clone();
        async move { s.get_run_config(v1::GetRunConfigRequest {}).await }
    })
    .await
    .context("getting the run config from the scheduler")?
    .into_inner();
    let env: EnvConfig = toml::from_str(&rc.env_toml).context("the run config's env section")?;
    let env = env.resolved();
    let mut worker: WorkerConfig =
        toml::from_str(&rc.worker_toml).context("the run config's worker section")?;
    if let Some(n) = cli.n_envs {
        worker.n_envs = n;
    }
    let snap = with_retry("learner GetPolicy", shutdown, || {
        let mut l = learner.clone();
        async move {
            l.get_policy(v1::GetPolicyRequest { policy_version: 0 })
                .await
        }
    })
    .await
    .context("getting the policy from the learner")?
    .into_inner();
    let weights = sacmrl_proto::weights_of(&snap)?;
    Ok(Setup {
        env,
        worker,
        max_vessels: rc.max_vessels as usize,
        run_id: rc.run_id,
        seed: rc.seed,
        weights,
    })
}

/// Runs one worker until SIGTERM/SIGINT (or `shutdown`).
pub fn run(cli: WorkerCli, shutdown: Shutdown) -> anyhow::Result<()> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let worker_id = cli.worker_id.clone().unwrap_or_else(|| {
        let host = std::fs::read_to_string("/etc/hostname")
            .map(|h| h.trim().to_string())
            .unwrap_or_else(|_| "host".into());
        format!("{host}-{}", std::process::id())
    });
    let security = cli.security.client(&[&cli.scheduler, &cli.learner])?;
    let _enter = rt.enter();
    let scheduler = SchedulerClient::new(sacmrl_runtime::channel(&cli.scheduler, &security)?)
        .max_decoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES);
    let learner = LearnerClient::new(sacmrl_runtime::channel(&cli.learner, &security)?)
        .max_decoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES)
        .max_encoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES);
    let metrics = sacmrl_metrics::WorkerMetrics::new()?;
    {
        let sd = shutdown.clone();
        rt.block_on(sacmrl_metrics::serve_flag(
            cli.metrics_listen.as_deref(),
            None,
            metrics.registry.clone(),
            None,
            async move { sd.wait().await },
        ))?;
    }
    let setup = {
        let (mut s, mut l) = (scheduler.clone(), learner.clone());
        rt.block_on(setup(&cli, &mut s, &mut l, &shutdown))?
    };
    metrics
        .policy_version
        .set(setup.weights.policy_version as i64);
    let seed = cli
        .seed
        .unwrap_or_else(|| worker_seed(setup.seed, &worker_id));
    tracing::info!(
        worker = %worker_id,
        transport = cli.transport.label(),
        seed,
        n_envs = setup.worker.n_envs,
        policy_version = setup.weights.policy_version,
        "worker starting"
    );

    let held: Held = Arc::new(Mutex::new(HashSet::new()));
    let version = Arc::new(AtomicU64::new(setup.weights.policy_version));
    let vessel_steps = Arc::new(AtomicU64::new(0));
    let (task_tx, task_rx) = mpsc::channel::<TaskSpec>(cli.prefetch.max(1));
    let (out_tx, out_rx) = mpsc::channel::<Outgoing>(4);
    let policy_slot: Arc<Mutex<Option<PolicyWeights>>> = Arc::new(Mutex::new(None));
    let stop_rollout = Shutdown::new();

    // Network tasks.
    let prefetch = rt.spawn(prefetch_tasks(
        scheduler.clone(),
        worker_id.clone(),
        setup.env.clone(),
        task_tx,
        held.clone(),
        shutdown.clone(),
    ));
    let heartbeat = rt.spawn(heartbeats(
        learner.clone(),
        worker_id.clone(),
        cli.transport,
        version.clone(),
        vessel_steps.clone(),
        shutdown.clone(),
    ));
    let watcher = (cli.transport == TransportKind::Grpc).then(|| {
        rt.spawn(watch_policy(
            learner.clone(),
            worker_id.clone(),
            version.clone(),
            policy_slot.clone(),
            shutdown.clone(),
        ))
    });
    let drain_shutdown = Shutdown::new();
    let outbox = rt.spawn(drain_outbox(
        out_rx,
        learner.clone(),
        scheduler.clone(),
        worker_id.clone(),
        held.clone(),
        metrics.clone(),
        drain_shutdown.clone(),
    ));

    // The rollout thread.
    let rollout = {
        let ctx = RolloutLoop {
            transport: cli.transport,
            worker_id: worker_id.clone(),
            setup,
            seed,
            tasks: task_rx,
            out: out_tx,
            policy_slot: policy_slot.clone(),
            version: version.clone(),
            vessel_steps: vessel_steps.clone(),
            metrics: metrics.clone(),
            stop: stop_rollout.clone(),
            shutdown: shutdown.clone(),
        };
        std::thread::Builder::new()
            .name("rollout".into())
            .spawn(move || rollout_loop(ctx))?
    };

    // Wait for the rollout thread (it ends on shutdown or on an error).
    let rollout_result = rollout
        .join()
        .map_err(|_| anyhow::anyhow!("the rollout thread panicked"))?;
    if let Err(e) = &rollout_result {
        tracing::error!("rollout stopped: {e:#}");
    }
    shutdown.trigger();
    let grace = Duration::from_secs(cli.grace_s);
    rt.block_on(async {
        let _ = prefetch.await;
        // Finished meta-rollouts: push and report them within the grace period.
        if tokio::time::timeout(grace, outbox).await.is_err() {
            drain_shutdown.trigger();
            tracing::warn!("grace period over: dropping unsent meta-rollouts");
        }
        abandon_held(&scheduler, &held, &worker_id).await;
        if let Some(w) = watcher {
            w.abort();
        }
        heartbeat.abort();
        let mut l = learner.clone();
        let _ = tokio::time::timeout(
            Duration::from_secs(2),
            l.heartbeat(v1::WorkerHeartbeat {
                worker_id: worker_id.clone(),
                transport: cli.transport.label().into(),
                policy_version: version.load(Ordering::Acquire),
                vessel_steps: vessel_steps.load(Ordering::Relaxed),
                leaving: true,
            }),
        )
        .await;
    });
    tracing::info!(worker = %worker_id, "worker stopped");
    rollout_result
}

/// Gives the scheduler back the leases this worker still holds (their meta-rollouts will not
/// come), so they are re-issued at once instead of at their deadline.
async fn abandon_held(scheduler: &SchedulerClient<Channel>, held: &Held, worker_id: &str) {
    let ids: Vec<u64> = held.lock().expect("held").drain().collect();
    if !ids.is_empty() {
        let mut s = scheduler.clone();
        match tokio::time::timeout(
            Duration::from_secs(3),
            s.abandon(v1::AbandonRequest {
                task_ids: ids.clone(),
                worker_id: worker_id.to_owned(),
            }),
        )
        .await
        {
            Ok(Ok(r)) => tracing::info!(
                released = r.into_inner().released,
                "abandoned unfinished leases"
            ),
            _ => tracing::warn!(
                leases = ids.len(),
                "could not abandon leases; they expire at their deadline"
            ),
        }
    }
}

/// What the rollout thread runs with.
struct RolloutLoop {
    transport: TransportKind,
    worker_id: String,
    setup: Setup,
    seed: u64,
    /// Leased tasks, from the prefetcher.
    tasks: mpsc::Receiver<TaskSpec>,
    /// Finished meta-rollouts, to the outbox (push when not sent over shm, then report).
    out: mpsc::Sender<Outgoing>,
    /// The newest policy from `WatchPolicy` (gRPC transport).
    policy_slot: Arc<Mutex<Option<PolicyWeights>>>,
    version: Arc<AtomicU64>,
    vessel_steps: Arc<AtomicU64>,
    metrics: sacmrl_metrics::WorkerMetrics,
    stop: Shutdown,
    shutdown: Shutdown,
}

/// The rollout thread: steps the simulator with the newest policy, sends each finished
/// meta-rollout over shared memory (shm transport) and hands it to the outbox, until shutdown,
/// the end of the task supply, or an error.
fn rollout_loop(ctx: RolloutLoop) -> anyhow::Result<()> {
    let RolloutLoop {
        transport,
        worker_id,
        setup,
        seed,
        tasks,
        out,
        policy_slot,
        version,
        vessel_steps,
        metrics,
        stop,
        shutdown,
    } = ctx;
    let max_workers = 64;
    let shm_cfg = sacmrl_shm::ShmConfig::new(&setup.run_id, max_workers);
    let mut shm = match transport {
        TransportKind::Shm => Some((
            sacmrl_shm::TrajectorySender::open(&shm_cfg, &worker_id)?,
            sacmrl_shm::PolicySubscriber::open(&shm_cfg)?,
        )),
        TransportKind::Grpc => None,
    };
    let mut supplier = ChannelSupplier { rx: tasks };
    let mut worker = RolloutWorker::new(
        setup.worker.clone(),
        setup.env.clone(),
        setup.max_vessels,
        &setup.weights,
        seed,
        &mut supplier,
    )?;
    while !stop.is_triggered() && !shutdown.is_triggered() {
        // A new policy?
        let newest = match &mut shm {
            Some((_, sub)) => match sub.try_latest()? {
                Some(bytes) => {
                    let snap = v1::PolicySnapshot::decode(bytes.as_slice())?;
                    Some(sacmrl_proto::weights_of(&snap)?)
                }
                None => None,
            },
            None => policy_slot.lock().expect("policy slot").take(),
        };
        if let Some(w) = newest
            && w.policy_version != worker.policy_version()
        {
            worker.set_policy(&w)?;
            version.store(w.policy_version, Ordering::Release);
            metrics.policy_version.set(w.policy_version as i64);
        }
        let finished = match worker.step(&mut supplier) {
            Ok(f) => f,
            Err(RolloutError::Supplier(_)) => break,
            Err(e) => return Err(e.into()),
        };
        for m in finished {
            vessel_steps.fetch_add(m.vessel_steps, Ordering::Relaxed);
            metrics.vessel_steps.inc_by(m.vessel_steps);
            let delivered = match &mut shm {
                Some((sender, _)) => {
                    let ok = send_shm(sender, &m, &worker_id, &shutdown)?;
                    if ok {
                        metrics.pushed("shm");
                    } else {
                        metrics.push_failures.inc();
                    }
                    ok
                }
                None => false,
            };
            if out
                .blocking_send(Outgoing {
                    rollout: m,
                    delivered,
                })
                .is_err()
            {
                return Ok(());
            }
        }
    }
    Ok(())
}

/// Publishes a meta-rollout over shared memory, waiting while the learner's buffer is full.
/// Returns false when no learner is listening for longer than a few seconds (the meta-rollout
/// is then only reported).
fn send_shm(
    sender: &mut sacmrl_shm::TrajectorySender,
    m: &MetaRollout,
    worker_id: &str,
    shutdown: &Shutdown,
) -> anyhow::Result<bool> {
    let bytes =
        sacmrl_proto::bundle_of(m, worker_id, sacmrl_runtime::net::unix_ns()).encode_to_vec();
    let started = Instant::now();
    loop {
        match sender.send(&bytes, Duration::from_millis(200)) {
            Ok(true) => return Ok(true),
            Ok(false) => {
                if started.elapsed() > Duration::from_secs(5) || shutdown.is_triggered() {
                    tracing::warn!(
                        task = m.task_id,
                        "no learner on shared memory: meta-rollout not delivered"
                    );
                    return Ok(false);
                }
                std::thread::sleep(Duration::from_millis(100));
            }
            Err(sacmrl_shm::ShmError::Timeout { .. }) => {
                if shutdown.is_triggered() {
                    return Ok(false);
                }
            }
            Err(e) => return Err(e.into()),
        }
    }
}

async fn prefetch_tasks(
    scheduler: SchedulerClient<Channel>,
    worker_id: String,
    env: EnvConfig,
    tx: mpsc::Sender<TaskSpec>,
    held: Held,
    shutdown: Shutdown,
) {
    loop {
        // Wait for room in the buffer.
        let permit = tokio::select! {
            p = tx.reserve() => match p { Ok(p) => p, Err(_) => return },
            _ = shutdown.wait() => return,
        };
        let reply = with_retry("scheduler Lease", &shutdown, || {
            let mut s = scheduler.clone();
            let id = worker_id.clone();
            async move {
                s.lease(v1::LeaseRequest {
                    worker_id: id,
                    max_tasks: 1,
                })
                .await
            }
        })
        .await;
        let tasks = match reply {
            Ok(r) => r.into_inner().tasks,
            Err(s) if s.code() == Code::Cancelled => return,
            Err(s) => {
                tracing::error!("scheduler Lease: {}", s.message());
                tokio::time::sleep(Duration::from_secs(1)).await;
                continue;
            }
        };
        let Some(task) = tasks.into_iter().next() else {
            continue;
        };
        match sacmrl_proto::task_from_proto(&task, &env) {
            Ok(spec) => {
                held.lock().expect("held").insert(spec.task_id);
                permit.send(spec);
            }
            Err(e) => {
                tracing::error!(task = task.task_id, "a leased task is invalid: {e}");
            }
        }
    }
}

async fn heartbeats(
    learner: LearnerClient<Channel>,
    worker_id: String,
    transport: TransportKind,
    version: Arc<AtomicU64>,
    vessel_steps: Arc<AtomicU64>,
    shutdown: Shutdown,
) {
    let mut tick = tokio::time::interval(Duration::from_secs(1));
    loop {
        tokio::select! {
            _ = tick.tick() => {}
            _ = shutdown.wait() => return,
        }
        let mut l = learner.clone();
        let _ = tokio::time::timeout(
            Duration::from_secs(2),
            l.heartbeat(v1::WorkerHeartbeat {
                worker_id: worker_id.clone(),
                transport: transport.label().into(),
                policy_version: version.load(Ordering::Acquire),
                vessel_steps: vessel_steps.load(Ordering::Relaxed),
                leaving: false,
            }),
        )
        .await;
    }
}

async fn watch_policy(
    learner: LearnerClient<Channel>,
    worker_id: String,
    version: Arc<AtomicU64>,
    slot: Arc<Mutex<Option<PolicyWeights>>>,
    shutdown: Shutdown,
) {
    let mut backoff = Backoff::new(Duration::from_millis(100), Duration::from_secs(5));
    loop {
        if shutdown.is_triggered() {
            return;
        }
        let mut l = learner.clone();
        let req = v1::WatchPolicyRequest {
            after_version: version.load(Ordering::Acquire),
            worker_id: worker_id.clone(),
        };
        match l.watch_policy(req).await {
            Ok(resp) => {
                backoff.reset();
                let mut stream = resp.into_inner();
                loop {
                    let msg = tokio::select! {
                        m = stream.message() => m,
                        _ = shutdown.wait() => return,
                    };
                    match msg {
                        Ok(Some(snap)) => match sacmrl_proto::weights_of(&snap) {
                            Ok(w) => *slot.lock().expect("policy slot") = Some(w),
                            Err(e) => tracing::error!("a policy snapshot is invalid: {e}"),
                        },
                        Ok(None) => break,
                        Err(s) => {
                            tracing::warn!("policy stream: {}", s.message());
                            break;
                        }
                    }
                }
            }
            Err(s) => tracing::debug!("WatchPolicy: {}", s.message()),
        }
        tokio::select! {
            _ = tokio::time::sleep(backoff.next_delay()) => {}
            _ = shutdown.wait() => return,
        }
    }
}

async fn drain_outbox(
    mut rx: mpsc::Receiver<Outgoing>,
    learner: LearnerClient<Channel>,
    scheduler: SchedulerClient<Channel>,
    worker_id: String,
    held: Held,
    metrics: sacmrl_metrics::WorkerMetrics,
    stop: Shutdown,
) {
    while let Some(out) = tokio::select! {
        m = rx.recv() => m,
        _ = stop.wait() => None,
    } {
        let m = out.rollout;
        if !out.delivered {
            let messages =
                sacmrl_proto::messages_of(&m, &worker_id, sacmrl_runtime::net::unix_ns());
            let pushed = with_retry("learner PushTrajectories", &stop, || {
                let mut l = learner.clone();
                let msgs = messages.clone();
                async move { l.push_trajectories(tokio_stream::iter(msgs)).await }
            })
            .await;
            match pushed {
                Ok(_) => metrics.pushed("grpc"),
                Err(s) => {
                    metrics.push_failures.inc();
                    tracing::info!(
                    task = m.task_id,
                    code = ?s.code(),
                        "the learner did not take a meta-rollout: {}",
                        s.message()
                    )
                }
            }
        }
        let report = with_retry("scheduler Report", &stop, || {
            let mut s = scheduler.clone();
            let req = v1::ReportRequest {
                task_id: m.task_id,
                meta_return: m.meta_return,
                worker_id: worker_id.clone(),
                policy_version: m.newest_policy_version,
                episodes: m
                    .episodes
                    .iter()
                    .map(sacmrl_proto::episode_to_proto)
                    .collect(),
            };
            async move { s.report(req).await }
        })
        .await;
        if let Err(s) = report {
            tracing::info!(
                task = m.task_id,
                "the scheduler did not take a report: {}",
                s.message()
            );
        }
        held.lock().expect("held").remove(&m.task_id);
    }
}

/// Runs a worker process until SIGTERM/SIGINT.
pub fn run_cli(cli: WorkerCli) -> anyhow::Result<()> {
    let shutdown = Shutdown::with_signal_thread()?;
    run(cli, shutdown)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_command_line_a_supervisor_builds_parses_back() {
        use sacmrl_runtime::argv::{from_argv, to_argv};
        let cli = WorkerCli {
            scheduler: "https://127.0.0.1:1".into(),
            learner: "https://127.0.0.1:2".into(),
            transport: TransportKind::Shm,
            worker_id: Some("w3".into()),
            n_envs: Some(2),
            metrics_listen: Some("127.0.0.1:0".into()),
            ..WorkerCli::new().unwrap()
        };
        let argv = to_argv(&cli).unwrap();
        assert!(argv.contains(&"--transport=shm".to_owned()), "{argv:?}");
        let back: WorkerCli = from_argv(&argv).unwrap();
        assert_eq!(back.transport, TransportKind::Shm);
        assert_eq!(back.worker_id.as_deref(), Some("w3"));
        assert_eq!(back.n_envs, Some(2));
        assert_eq!(back.prefetch, cli.prefetch);
        assert_eq!(back.seed, None);
    }

    /// The transient statuses a restarted or overloaded server answers with are retried;
    /// what a retry cannot change (a bad request, a refused token) is not.
    #[test]
    fn only_transient_statuses_are_retried() {
        for code in [
            Code::Unavailable,
            Code::Unknown,
            Code::DeadlineExceeded,
            Code::ResourceExhausted,
            Code::Cancelled,
        ] {
            assert!(retryable(code), "{code:?}");
        }
        for code in [
            Code::InvalidArgument,
            Code::Unauthenticated,
            Code::PermissionDenied,
            Code::NotFound,
            Code::FailedPrecondition,
            Code::Internal,
        ] {
            assert!(!retryable(code), "{code:?}");
        }
    }

    #[test]
    fn worker_seeds_differ_by_id_and_run_seed() {
        assert_eq!(worker_seed(7, "w-1"), worker_seed(7, "w-1"));
        let seeds: HashSet<u64> = ["w-0", "w-1", "w-2", "a", ""]
            .iter()
            .flat_map(|id| (0..4).map(move |s| worker_seed(s, id)))
            .collect();
        assert_eq!(seeds.len(), 20);
    }

    fn runtime() -> tokio::runtime::Runtime {
        tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()
            .unwrap()
    }

    /// Two `Unavailable` answers, then success: three calls, one value.
    #[test]
    fn with_retry_retries_transient_failures_until_success() {
        let calls = AtomicU64::new(0);
        let got = runtime().block_on(with_retry("lease", &Shutdown::new(), || {
            let n = calls.fetch_add(1, Ordering::SeqCst);
            async move {
                if n < 2 {
                    Err(tonic::Status::unavailable("restarting"))
                } else {
                    Ok(n)
                }
            }
        }));
        assert_eq!(got.unwrap(), 2);
        assert_eq!(calls.load(Ordering::SeqCst), 3);
    }

    #[test]
    fn with_retry_returns_a_permanent_failure_at_once() {
        let calls = AtomicU64::new(0);
        let got: Result<(), _> = runtime().block_on(with_retry("report", &Shutdown::new(), || {
            calls.fetch_add(1, Ordering::SeqCst);
            async { Err(tonic::Status::invalid_argument("bad chunk")) }
        }));
        assert_eq!(got.unwrap_err().code(), Code::InvalidArgument);
        assert_eq!(calls.load(Ordering::SeqCst), 1);
    }

    /// A server that never comes back does not hold a worker that is shutting down.
    #[test]
    fn with_retry_gives_up_on_shutdown() {
        let shutdown = Shutdown::new();
        let got: Result<(), _> = runtime().block_on(async {
            let s = shutdown.clone();
            tokio::spawn(async move {
                tokio::time::sleep(Duration::from_millis(300)).await;
                s.trigger();
            });
            tokio::time::timeout(
                Duration::from_secs(10),
                with_retry("lease", &shutdown, || async {
                    Err(tonic::Status::unavailable("gone"))
                }),
            )
            .await
            .expect("with_retry returned after the shutdown")
        });
        assert_eq!(got.unwrap_err().code(), Code::Cancelled);
    }
}

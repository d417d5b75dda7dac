//! The learner service: one bounded ingest queue fed by both transports (gRPC
//! `PushTrajectories` from remote workers and external simulators; iceoryx2 shared memory from
//! workers on this host), the inner actor-critic and outer SGMRA updates with tch, versioned
//! policy snapshots (gRPC `WatchPolicy`/`GetPolicy` and a shared-memory policy service),
//! checkpoints and resume, and batched inference (`Act`) with the pure-Rust network.
//!
//! Design decisions:
//! - Three kinds of thread: the tokio runtime (gRPC), one shared-memory ingest thread (iceoryx2
//!   objects stay on the thread that made them) and the training thread, which owns the tch
//!   model. They meet in [`state::Shared`].
//! - One admission gate ([`state::Shared::admit`]) for both transports: shapes and values
//!   (`sacmrl_proto::meta_rollout_from_proto`), the policy version against the learner's (too
//!   old or from the future), the task id against the scheduler's leases. A gRPC caller gets
//!   the status; a shared-memory sample is counted and dropped. Nothing changes unless a whole
//!   meta-rollout is admitted.
//! - Backpressure: the queue is bounded; a full queue makes `admit` wait, which stalls gRPC
//!   streams (HTTP/2 flow control) and the shared-memory thread (whose subscriber buffer then
//!   fills, and workers' sends wait). Nothing is dropped for being late except by the
//!   documented staleness rule.
//! - Metrics (`/metrics`, Prometheus text format) are counted where the facts arise (the
//!   admission gate, the training thread) in `Shared::metrics`; what is kept elsewhere (connected
//!   workers, queue depth) is copied in at scrape time. GetStatus stays as it was.
//! - The training thread runs the project's one update driver (`sacmrl_train::driver`, the
//!   same loop as `sacmrl train --in-process`): the ingest queue is its source, the snapshot
//!   publisher its sink. So `training.csv` (with the scheduler's CEM round), the curves and
//!   `checkpoint/` are written as in process (`sacmrl_train::checkpoint`).
//! - A restarted learner resumes from `out/checkpoint/` (weights, optimiser, counters); its
//!   policy version may be lower than what workers last saw; they take what it publishes. On
//!   SIGTERM it checkpoints the updates it has not saved yet.

pub mod service;
pub mod state;
pub mod train_loop;

use std::net::SocketAddr;
use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use std::time::Duration;

use anyhow::Context as _;
use prost::Message as _;

use sacmrl_config::TrainConfig;
use sacmrl_proto::v1;
use sacmrl_proto::v1::learner_server::LearnerServer;
use sacmrl_proto::v1::scheduler_client::SchedulerClient;
use sacmrl_runtime::Shutdown;

use crate::state::{Shared, SharedSettings, Snapshot, Transport};

/// Command-line arguments of the learner (`sacmrl learner` and `sacmrl-learner`).
#[derive(Debug, Clone, clap::Args, serde::Serialize)]
pub struct LearnerCli {
    /// Training config (TOML; `base` followed).
    #[arg(long)]
    pub config: PathBuf,
    /// Run directory: training.csv, the curves and checkpoint/ (resumed from when present).
    #[arg(long)]
    pub out: PathBuf,
    /// Address to listen on (port 0 picks a free port).
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_LEARNER_ADDR)]
    pub listen: String,
    /// The scheduler's address (task ids of pushed trajectories are checked there).
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_SCHEDULER_ADDR)]
    pub scheduler: String,
    /// Run id (names the shared-memory services).
    #[arg(long, default_value = "default")]
    pub run_id: String,
    /// Serve shared-memory workers on this host (iceoryx2).
    #[arg(long, default_value_t = true, action = clap::ArgAction::Set)]
    pub shm: bool,
    /// Most shared-memory workers at once.
    #[arg(long, default_value_t = 64)]
    pub max_workers: usize,
    /// A worker not heard from for this long no longer counts as connected.
    #[arg(long, default_value_t = 10_000)]
    pub worker_timeout_ms: u64,
    /// Overrides run.updates.
    #[arg(long)]
    pub updates: Option<u64>,
    /// Rollout-worker processes on this host. With `learner.torch_threads = 0` the learner
    /// takes the cores less these for libtorch (the supervisor of `sacmrl train` passes its
    /// worker count).
    #[arg(long, default_value_t = 0)]
    pub colocated_workers: usize,
    /// Write `{"role","addr","pid","metrics_addr"}` here once listening.
    #[arg(long)]
    pub ready_file: Option<PathBuf>,
    /// Prometheus `/metrics` address (port 0 picks a free port; `off` turns it off). Default
    /// 127.0.0.1:9102, best effort: if that port is busy the learner runs without metrics.
    #[arg(long)]
    pub metrics_listen: Option<String>,
    /// Most PushTrajectories streams read at once (more: RESOURCE_EXHAUSTED, retried).
    #[arg(long, default_value_t = sacmrl_proto::limits::DEFAULT_MAX_PUSH_STREAMS)]
    pub max_push_streams: usize,
    /// Most Act calls computed at once (more: RESOURCE_EXHAUSTED, retried).
    #[arg(long, default_value_t = sacmrl_proto::limits::DEFAULT_MAX_CONCURRENT_ACTS)]
    pub max_concurrent_acts: usize,
    /// A push stream with no message for this long is cancelled (DEADLINE_EXCEEDED).
    #[arg(long, default_value_t = sacmrl_proto::limits::DEFAULT_PUSH_IDLE_TIMEOUT_MS)]
    pub push_idle_timeout_ms: u64,
    /// A push stream not received whole within this long is cancelled (DEADLINE_EXCEEDED).
    #[arg(long, default_value_t = sacmrl_proto::limits::DEFAULT_PUSH_STREAM_TIMEOUT_MS)]
    pub push_stream_timeout_ms: u64,
    /// TLS and tokens: what the server accepts and what its scheduler client presents.
    /// A supervisor passes them in `SACMRL_*` variables, not as flags.
    #[command(flatten)]
    #[serde(skip)]
    pub security: sacmrl_runtime::security::SecurityArgs,
}

impl LearnerCli {
    /// The arguments of a learner on `config` writing to `out`, every other argument at its
    /// default.
    pub fn new(config: PathBuf, out: PathBuf) -> anyhow::Result<Self> {
        // The defaults are clap's: parse with stand-ins for the two required arguments.
        let mut cli: Self =
            sacmrl_runtime::argv::from_argv(&["--config=-".to_owned(), "--out=-".to_owned()])?;
        cli.config = config;
        cli.out = out;
        Ok(cli)
    }
}

/// The services the learner's health reports on (besides the whole server, `""`).
const HEALTH_SERVICES: &[&str] = &["sacmrl.v1.Learner"];

/// How long a learner whose training thread failed waits for its server to shut down before
/// it exits anyway: a backstop for a client stream that outlives the graceful shutdown
/// (policy watches end with the shutdown; push streams have their own time limits).
const FAILED_EXIT_GRACE: Duration = Duration::from_secs(10);

/// Largest encoded trajectory message accepted (one chunk).
pub const MAX_TRAJECTORY_MESSAGE_BYTES: usize = 4 * 1024 * 1024;

/// The largest encoded meta-rollout of a run (one push stream's byte limit): twice the bytes
/// of the most steps a meta-rollout can have (K × `env.max_steps`) in the run's vessel
/// slots, observation and hidden sizes, with the chunks' own overhead and 1 MiB for the
/// header. A stream over it is refused (RESOURCE_EXHAUSTED) as it arrives.
pub fn max_rollout_bytes(expect: &sacmrl_proto::Expect, max_steps: usize) -> usize {
    let v = expect.n_vessels;
    // Per step: obs f32, comm_mask f32, prev_action and action i64, seven f32 per slot.
    let per_step = v * expect.obs_dim * 4 + v * v * 4 + v * (2 * 8 + 7 * 4);
    let per_chunk = v * expect.hidden * 4 + 1024;
    (2 * (max_steps * per_step + expect.max_chunks * per_chunk)).saturating_add(1 << 20)
}

/// The limits a pushed meta-rollout is held to, from the config.
pub fn expectations(config: &TrainConfig) -> anyhow::Result<sacmrl_proto::Expect> {
    let generator = config.task.generator()?;
    let steps = config.task.episodes_per_task as usize * config.env.max_steps as usize;
    let chunk = config.worker.chunk_steps;
    Ok(sacmrl_proto::Expect {
        obs_dim: config.env.obs_dim(),
        hidden: config.model.gru_hidden,
        n_vessels: generator.max_vessels(),
        z_dim: generator.dims().len(),
        max_episodes: config.task.episodes_per_task as usize,
        max_chunks: steps.div_ceil(chunk).max(1) * 4,
        max_chunk_steps: chunk.max(256),
    })
}

/// Runs the learner until training finished and `shutdown` fired.
pub fn run(cli: LearnerCli, shutdown: Shutdown) -> anyhow::Result<()> {
    let server_security = cli.security.server("learner", &cli.listen)?;
    let client_security = cli.security.client(&[&cli.scheduler])?;
    let mut config = TrainConfig::load(&cli.config)
        .with_context(|| format!("loading {}", cli.config.display()))?;
    if let Some(u) = cli.updates {
        config.run.updates = u;
    }
    // A restarted learner resumes its own directory (`checkpoint::Resume::IfPresent`).
    sacmrl_train::checkpoint::prepare_run_dir(
        &cli.out,
        &config,
        sacmrl_train::checkpoint::Resume::IfPresent,
    )
    .with_context(|| format!("preparing {}", cli.out.display()))?;
    let expect = expectations(&config)?;
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;

    // The training thread builds (or restores) the tch learner and hands back the first snapshot.
    let (started_tx, started_rx) = std::sync::mpsc::channel::<anyhow::Result<Started>>();
    let (shared_tx, shared_rx) =
        std::sync::mpsc::channel::<(Arc<Shared>, tokio::sync::mpsc::Receiver<state::Ingested>)>();
    let shm_cfg = cli.shm.then(|| {
        let mut c = sacmrl_shm::ShmConfig::new(&cli.run_id, cli.max_workers);
        // A short buffer per worker keeps the policy lag of what waits in it small; the
        // ingest queue is the real buffer.
        c.trajectory_buffer = 4;
        c
    });
    let (health, health_server) = rt.block_on(sacmrl_runtime::health_service_with_reporter(
        HEALTH_SERVICES,
    ));
    let thread = TrainThread {
        config: config.clone(),
        out_dir: cli.out.clone(),
        colocated_workers: cli.colocated_workers,
        shm: shm_cfg.clone(),
        handle: rt.handle().clone(),
        started: started_tx,
        shared: shared_rx,
    };
    let fail_handle = rt.handle().clone();
    let stop_on_error = shutdown.clone();
    let trainer =
        std::thread::Builder::new()
            .name("train".into())
            .spawn(move || -> anyhow::Result<()> {
                let result =
                    std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| train_thread(thread)))
                        .unwrap_or_else(|panic| {
                            let what = panic
                                .downcast_ref::<String>()
                                .cloned()
                                .or_else(|| panic.downcast_ref::<&str>().map(|s| s.to_string()))
                                .unwrap_or_else(|| "a panic".into());
                            Err(anyhow::anyhow!("the training thread panicked: {what}"))
                        });
                if let Err(e) = &result {
                    stop_after_training_failed(e, &health, &fail_handle, &stop_on_error);
                }
                result
            })?;
    let Started { snapshot, counters } = started_rx.recv().context("learner start-up")??;
    let _enter = rt.enter();
    let scheduler =
        SchedulerClient::new(sacmrl_runtime::channel(&cli.scheduler, &client_security)?)
            .max_decoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES);
    let rollout_bytes = max_rollout_bytes(
        &expect,
        config.task.episodes_per_task as usize * config.env.max_steps as usize,
    );
    let (shared, rx) = Shared::new(
        SharedSettings {
            run_id: cli.run_id.clone(),
            expect,
            max_policy_lag: config.learner.max_policy_lag,
            max_message_bytes: MAX_TRAJECTORY_MESSAGE_BYTES,
            max_rollout_bytes: rollout_bytes,
            queue_capacity: config.run.queue_capacity,
            worker_timeout: Duration::from_millis(cli.worker_timeout_ms),
            retain_snapshots: 16,
            max_push_streams: cli.max_push_streams.max(1),
            push_idle_timeout: Duration::from_millis(cli.push_idle_timeout_ms.max(1)),
            push_stream_timeout: Duration::from_millis(cli.push_stream_timeout_ms.max(1)),
        },
        Arc::new(snapshot),
        scheduler,
        config.run.updates,
    );
    shared.restore_counters(
        counters.vessel_steps,
        counters.agent_steps,
        counters.episodes,
    );
    {
        let mut p = shared.progress.lock().expect("progress lock");
        p.updates = counters.updates;
        p.finished = counters.updates >= config.run.updates;
    }
    shared_tx
        .send((shared.clone(), rx))
        .map_err(|_| anyhow::anyhow!("the training thread stopped at start-up"))?;

    let shm_thread = match shm_cfg {
        Some(cfg) => Some(spawn_shm_ingest(
            cfg,
            shared.clone(),
            rt.handle().clone(),
            shutdown.clone(),
        )?),
        None => None,
    };

    let served = rt.block_on(serve(
        &cli,
        &server_security,
        shared.clone(),
        shutdown.clone(),
        health_server,
    ));
    shared.stopping.store(true, Ordering::Relaxed);
    if let Some(t) = shm_thread {
        let _ = t.join();
    }
    let trained = trainer
        .join()
        .map_err(|_| anyhow::anyhow!("the training thread panicked"))?;
    served?;
    trained
}

/// What the training thread hands back before it trains: the first policy snapshot and the
/// run's counters as restored (zero for a fresh run).
struct Started {
    snapshot: Snapshot,
    counters: sacmrl_train::checkpoint::Counters,
}

/// What the training thread starts from.
struct TrainThread {
    config: TrainConfig,
    out_dir: PathBuf,
    colocated_workers: usize,
    /// The shared-memory policy service to publish on, when workers use shared memory.
    shm: Option<sacmrl_shm::ShmConfig>,
    handle: tokio::runtime::Handle,
    started: std::sync::mpsc::Sender<anyhow::Result<Started>>,
    shared: std::sync::mpsc::Receiver<(Arc<Shared>, tokio::sync::mpsc::Receiver<state::Ingested>)>,
}

/// The training thread: builds or restores the tch learner, reports [`Started`], waits for the
/// shared state, publishes the first policy over shared memory and runs the training loop.
fn train_thread(t: TrainThread) -> anyhow::Result<()> {
    let restored = match train_loop::restore(&t.config, &t.out_dir) {
        Ok(r) => r,
        Err(e) => {
            let _ = t.started.send(Err(anyhow::anyhow!("{e:#}")));
            return Err(e);
        }
    };
    let threads = t.config.learner.threads_for(
        sacmrl_learner::learner::available_cores(),
        t.colocated_workers,
    );
    sacmrl_learner::learner::set_torch_threads(threads);
    tracing::info!(
        threads,
        colocated_workers = t.colocated_workers,
        "libtorch threads"
    );
    if let Some(dir) = &restored.resumed_from {
        tracing::info!(
            version = restored.learner.policy_version(),
            updates = restored.manifest.counters.updates,
            "resumed from {}",
            dir.display()
        );
    }
    let weights = restored.learner.weights()?;
    let counters = restored.manifest.counters;
    let _ = t.started.send(Ok(Started {
        snapshot: Snapshot::new(&weights, counters.updates)?,
        counters,
    }));
    let (shared, rx) = t.shared.recv().context("learner start-up")?;
    let mut publisher = match &t.shm {
        Some(cfg) => Some(sacmrl_shm::PolicyPublisher::open(cfg)?),
        None => None,
    };
    if let Some(p) = publisher.as_mut() {
        p.publish(
            &shared
                .snapshot(0)
                .expect("first snapshot")
                .proto
                .encode_to_vec(),
        )?;
    }
    train_loop::run(
        &t.config,
        &t.out_dir,
        restored,
        shared.clone(),
        rx,
        t.handle,
        |snap| {
            if let Some(p) = publisher.as_mut()
                && let Err(e) = p.publish(&snap.proto.encode_to_vec())
            {
                tracing::warn!("publishing the policy over shared memory: {e}");
            }
        },
    )
}

/// A learner that cannot train must not look alive: NOT_SERVING, then stop the process
/// (non-zero exit), and exit for sure if streams hold it open.
fn stop_after_training_failed(
    e: &anyhow::Error,
    health: &tonic_health::server::HealthReporter,
    handle: &tokio::runtime::Handle,
    shutdown: &Shutdown,
) {
    tracing::error!("training stopped: {e:#}");
    handle.block_on(sacmrl_runtime::set_not_serving(health, HEALTH_SERVICES));
    shutdown.trigger();
    let _ = std::thread::Builder::new()
        .name("exit-watchdog".into())
        .spawn(|| {
            std::thread::sleep(FAILED_EXIT_GRACE);
            eprintln!(
                "error: training stopped and the server did not shut down within {} s; exiting",
                FAILED_EXIT_GRACE.as_secs()
            );
            std::process::exit(1);
        });
}

async fn serve(
    cli: &LearnerCli,
    security: &sacmrl_runtime::security::ServerSecurity,
    shared: Arc<Shared>,
    shutdown: Shutdown,
    health: tonic_health::pb::health_server::HealthServer<
        impl tonic_health::pb::health_server::Health,
    >,
) -> anyhow::Result<()> {
    let (listener, addr): (_, SocketAddr) = sacmrl_runtime::bind(&cli.listen).await?;
    let refresh: sacmrl_metrics::Refresh = {
        let shared = shared.clone();
        Arc::new(move || shared.refresh_metrics())
    };
    let metrics_addr = {
        let sd = shutdown.clone();
        sacmrl_metrics::serve_flag(
            cli.metrics_listen.as_deref(),
            Some(sacmrl_metrics::DEFAULT_LEARNER_METRICS_ADDR),
            shared.metrics.registry.clone(),
            Some(refresh),
            async move { sd.wait().await },
        )
        .await?
    };
    if let Some(path) = &cli.ready_file {
        sacmrl_runtime::write_ready_file_with_metrics(path, "learner", addr, metrics_addr)?;
    }
    tracing::info!(%addr, run_id = %cli.run_id, shm = cli.shm, "learner listening");
    let api = LearnerServer::new(service::LearnerService::new(
        shared,
        cli.max_concurrent_acts,
        shutdown.clone(),
    ))
    .max_decoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES)
    .max_encoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES);
    security
        .server()?
        .add_service(health)
        .add_service(sacmrl_proto::net::reflection_service())
        .add_service(api)
        .serve_with_incoming_shutdown(
            tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
            async move { shutdown.wait().await },
        )
        .await
        .context("learner server")
}

/// The shared-memory ingest thread: receives whole meta-rollouts (one sample each), decodes
/// them in place and passes them through the same gate as gRPC; cleans up dead workers'
/// resources every few seconds.
fn spawn_shm_ingest(
    cfg: sacmrl_shm::ShmConfig,
    shared: Arc<Shared>,
    handle: tokio::runtime::Handle,
    shutdown: Shutdown,
) -> anyhow::Result<std::thread::JoinHandle<()>> {
    Ok(std::thread::Builder::new()
        .name("shm-ingest".into())
        .spawn(move || {
            let mut rx = match sacmrl_shm::TrajectoryReceiver::open(&cfg) {
                Ok(r) => r,
                Err(e) => {
                    tracing::error!("opening the shared-memory trajectory service: {e}");
                    return;
                }
            };
            let mut last_cleanup = std::time::Instant::now();
            while !shutdown.is_triggered() && !shared.stopping.load(Ordering::Relaxed) {
                let got = rx.try_recv(|bytes| (v1::MetaRolloutBundle::decode(bytes), bytes.len()));
                match got {
                    Ok(Some((Ok(bundle), len))) => {
                        let Some(header) = bundle.header else {
                            shared.count_rejected("missing");
                            continue;
                        };
                        if let Err(status) = handle.block_on(shared.admit(
                            header,
                            bundle.chunks,
                            Transport::Shm,
                            len,
                        )) {
                            tracing::debug!(
                                "shared-memory meta-rollout rejected: {}",
                                status.message()
                            );
                        }
                    }
                    Ok(Some((Err(e), _))) => {
                        shared.count_rejected("decode");
                        tracing::warn!("undecodable shared-memory sample: {e}");
                    }
                    Ok(None) => std::thread::sleep(Duration::from_micros(200)),
                    Err(e) => {
                        tracing::warn!("shared-memory receive: {e}");
                        std::thread::sleep(Duration::from_millis(50));
                    }
                }
                if last_cleanup.elapsed() > Duration::from_secs(5) {
                    last_cleanup = std::time::Instant::now();
                    match sacmrl_shm::cleanup_dead_nodes() {
                        Ok(0) => {}
                        Ok(n) => tracing::info!(nodes = n, "cleaned up dead shared-memory nodes"),
                        Err(e) => tracing::warn!("cleaning up dead nodes: {e}"),
                    }
                }
            }
        })?)
}

/// Runs the learner process until SIGTERM/SIGINT.
pub fn run_cli(cli: LearnerCli) -> anyhow::Result<()> {
    let shutdown = Shutdown::with_signal_thread()?;
    run(cli, shutdown)
}

#[cfg(test)]
mod tests {
    use super::LearnerCli;
    use sacmrl_runtime::argv::{from_argv, to_argv};

    #[test]
    fn the_command_line_a_supervisor_builds_parses_back() {
        let cli = LearnerCli {
            listen: "127.0.0.1:0".into(),
            scheduler: "https://127.0.0.1:50051".into(),
            run_id: "r-1".into(),
            shm: false,
            colocated_workers: 3,
            updates: Some(17),
            ready_file: Some("out/.learner.ready".into()),
            metrics_listen: Some("127.0.0.1:0".into()),
            ..LearnerCli::new("configs/train.toml".into(), "runs/a".into()).unwrap()
        };
        let argv = to_argv(&cli).unwrap();
        assert!(argv.contains(&"--shm=false".to_owned()), "{argv:?}");
        let back: LearnerCli = from_argv(&argv).unwrap();
        assert_eq!(
            serde_json::to_value(&back).unwrap(),
            serde_json::to_value(&cli).unwrap()
        );
        let d = LearnerCli::new("c.toml".into(), "o".into()).unwrap();
        assert!(d.shm && d.updates.is_none() && d.colocated_workers == 0);
    }
}

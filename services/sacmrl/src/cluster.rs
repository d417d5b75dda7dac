//! `sacmrl train` (the local training cluster), `sacmrl status` and `sacmrl scale`.
//!
//! `sacmrl train` is a supervisor: it starts the scheduler, the learner and N rollout workers
//! as child processes of this same binary on this host (workers over shared memory), draws the
//! progress bar from the learner's status, serves the `sacmrl.v1.Control` API through which
//! `sacmrl scale` changes the worker count, and stops everything in order when training is
//! done (workers first, so their last leases are abandoned cleanly; then the learner; then the
//! scheduler, which saves its state; the supervisor then copies that state into the learner's
//! checkpoint as `scheduler.json`, so both modes leave the same run directory). It records
//! where everything listens in
//! `<out>/cluster.json` and in a discovery file under the temporary directory, which is how
//! `sacmrl status` and `sacmrl scale` find a local training without addresses. `cluster.json`
//! also records the scheduler's and the learner's bound Prometheus `/metrics` addresses (from
//! their ready files), which is how a scrape config finds them with port 0.
//!
//! Security: per run, the supervisor generates TLS material (a self-signed CA and a server
//! certificate for 127.0.0.1 and localhost) and a worker and an admin token into
//! `<out>/secrets/` (mode 0700, files 0600; `sacmrl_runtime::security::generate_secrets`), and
//! hands them to its children as file paths in environment variables (`SACMRL_TLS_*`,
//! `SACMRL_*_TOKEN_FILE`), never as values on a command line. The servers (scheduler,
//! learner, Control) serve TLS and check tokens; workers present the worker token. The
//! discovery file and `cluster.json` (both mode 0600) name the CA and the admin token file, so
//! `sacmrl status` and `sacmrl scale` of the same user connect without flags. `--insecure`
//! (plaintext, no tokens) is refused unless every listen address is loopback.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use clap::Args;
use serde::{Deserialize, Serialize};
use tonic::{Request, Response, Status};

use sacmrl_config::TrainConfig;
use sacmrl_proto::v1;
use sacmrl_proto::v1::control_server::{Control, ControlServer};
use sacmrl_proto::v1::learner_client::LearnerClient;
use sacmrl_runtime::argv::to_argv;
use sacmrl_train::checkpoint;

/// Where a local training listens; `<out>/cluster.json` and the discovery file.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct ClusterFile {
    pub run_id: String,
    pub supervisor_pid: u32,
    pub scheduler_addr: String,
    pub learner_addr: String,
    pub control_addr: String,
    pub out_dir: String,
    pub seed: u64,
    pub started_unix_ms: u64,
    /// The scheduler's bound Prometheus `/metrics` address (absent when off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub scheduler_metrics_addr: Option<String>,
    /// The learner's bound Prometheus `/metrics` address (absent when off).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learner_metrics_addr: Option<String>,
    /// The CA certificate that signed the servers' certificates (absent: `--insecure`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub tls_ca: Option<String>,
    /// The admin token's file (what `sacmrl status` and `sacmrl scale` present).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub admin_token_file: Option<String>,
    /// Plaintext without tokens (`sacmrl train --insecure`, loopback only).
    #[serde(default)]
    pub insecure: bool,
}

impl ClusterFile {
    /// The client security to talk to this training: its CA and admin token, or plaintext.
    pub fn client_security(&self) -> Result<sacmrl_runtime::security::ClientSecurity> {
        if self.insecure {
            return Ok(sacmrl_runtime::security::ClientSecurity::insecure());
        }
        let args = sacmrl_runtime::security::SecurityArgs {
            tls_ca: self.tls_ca.as_ref().map(PathBuf::from),
            token_file: self.admin_token_file.as_ref().map(PathBuf::from),
            ..Default::default()
        };
        args.client(&[&self.learner_addr, &self.control_addr])
    }
}

/// The directory of discovery files (one per running local training).
pub fn discovery_dir() -> PathBuf {
    std::env::temp_dir().join("sacmrl")
}

fn pid_alive(pid: u32) -> bool {
    Path::new(&format!("/proc/{pid}")).exists()
}

/// The newest local training whose supervisor is alive.
pub fn discover() -> Option<ClusterFile> {
    let mut found: Vec<ClusterFile> = std::fs::read_dir(discovery_dir())
        .ok()?
        .filter_map(|e| e.ok())
        .filter_map(|e| std::fs::read_to_string(e.path()).ok())
        .filter_map(|t| serde_json::from_str::<ClusterFile>(&t).ok())
        .filter(|c| pid_alive(c.supervisor_pid))
        .collect();
    found.sort_by_key(|c| c.started_unix_ms);
    found.pop()
}

/// Flags of the local cluster (part of `sacmrl train`).
#[derive(Debug, Clone, Args)]
pub struct ClusterArgs {
    /// Scheduler listen address (port 0 picks a free port).
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_SCHEDULER_ADDR)]
    pub scheduler_listen: String,
    /// Learner listen address.
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_LEARNER_ADDR)]
    pub learner_listen: String,
    /// Control (scale) listen address.
    #[arg(long, default_value = sacmrl_runtime::net::DEFAULT_CONTROL_ADDR)]
    pub control_listen: String,
    /// Worker transport: shm (default) or grpc.
    #[arg(long, value_enum, default_value_t = sacmrl_rollout_worker::TransportKind::Shm)]
    pub transport: sacmrl_rollout_worker::TransportKind,
    /// Lease duration of the scheduler in milliseconds.
    #[arg(long, default_value_t = 60_000)]
    pub lease_ms: u64,
    /// Environments per worker (default: the config's worker.n_envs).
    #[arg(long)]
    pub n_envs: Option<usize>,
    /// Scheduler Prometheus `/metrics` address (default 127.0.0.1:9101, best effort; `off`).
    #[arg(long)]
    pub scheduler_metrics_listen: Option<String>,
    /// Learner Prometheus `/metrics` address (default 127.0.0.1:9102, best effort; `off`).
    #[arg(long)]
    pub learner_metrics_listen: Option<String>,
    /// Every worker's `/metrics` address (default off; use port 0 with several workers: each
    /// logs its bound address).
    #[arg(long)]
    pub worker_metrics_listen: Option<String>,
    /// Plaintext gRPC without TLS or tokens. Refused unless every listen address is loopback;
    /// by default each run gets its own certificates and tokens in `<out>/secrets/`.
    #[arg(long, env = "SACMRL_INSECURE")]
    pub insecure: bool,
}

/// The worker processes of a local training.
struct Workers {
    exe: PathBuf,
    /// Every worker's arguments but its id.
    template: sacmrl_rollout_worker::WorkerCli,
    log_dir: PathBuf,
    /// The workers' TLS CA and token (or `--insecure`).
    security: sacmrl_runtime::security::SecurityArgs,
    next_index: usize,
    children: Vec<(String, Child)>,
    /// Exit times of crashed workers in the last minute (a crash loop stops the training).
    crashes: std::collections::VecDeque<Instant>,
}

fn terminate(child: &mut Child) {
    let pid = nix::unistd::Pid::from_raw(child.id() as i32);
    let _ = nix::sys::signal::kill(pid, nix::sys::signal::Signal::SIGTERM);
}

fn wait_or_kill(child: &mut Child, timeout: Duration) {
    let start = Instant::now();
    while start.elapsed() < timeout {
        if let Ok(Some(_)) = child.try_wait() {
            return;
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let _ = child.kill();
    let _ = child.wait();
}

/// Gives a child process `security` through environment variables (file paths, never token
/// values) and removes token values the supervisor's own environment may hold.
fn with_security(cmd: &mut Command, security: &sacmrl_runtime::security::SecurityArgs) {
    for k in sacmrl_runtime::security::SecurityArgs::ENV {
        cmd.env_remove(k);
    }
    cmd.envs(security.to_env());
}

fn log_file(dir: &Path, name: &str) -> Result<std::fs::File> {
    std::fs::create_dir_all(dir)?;
    std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(dir.join(format!("{name}.log")))
        .with_context(|| format!("opening {}/{name}.log", dir.display()))
}

impl Workers {
    fn spawn_one(&mut self) -> Result<()> {
        let id = format!("w{}", self.next_index);
        self.next_index += 1;
        let cli = sacmrl_rollout_worker::WorkerCli {
            worker_id: Some(id.clone()),
            ..self.template.clone()
        };
        let mut cmd = Command::new(&self.exe);
        cmd.arg("worker").args(to_argv(&cli)?);
        with_security(&mut cmd, &self.security);
        sacmrl_runtime::pass_log_format(&mut cmd);
        let log = log_file(&self.log_dir, &format!("worker-{id}"))?;
        let child = cmd
            .stdin(Stdio::null())
            .stdout(log.try_clone()?)
            .stderr(log)
            .spawn()
            .context("starting a worker process")?;
        tracing::debug!(worker = %id, pid = child.id(), "worker started");
        self.children.push((id, child));
        Ok(())
    }

    /// Reaps exited workers (a crashed worker is replaced).
    fn reap(&mut self) -> Result<()> {
        let mut crashed = 0;
        self.children.retain_mut(|(id, c)| match c.try_wait() {
            Ok(Some(status)) => {
                tracing::warn!(worker = %id, %status, "worker exited; starting a replacement");
                crashed += 1;
                false
            }
            _ => true,
        });
        let now = Instant::now();
        for _ in 0..crashed {
            self.crashes.push_back(now);
        }
        while self
            .crashes
            .front()
            .is_some_and(|t| now.duration_since(*t) > Duration::from_secs(60))
        {
            self.crashes.pop_front();
        }
        if self.crashes.len() > 5 + 2 * self.children.len() {
            bail!(
                "{} worker processes exited within a minute; see {}/worker-*.log",
                self.crashes.len(),
                self.log_dir.display()
            );
        }
        for _ in 0..crashed {
            self.spawn_one()?;
        }
        Ok(())
    }

    fn scale(&mut self, n: usize) -> Result<usize> {
        let before = self.children.len();
        while self.children.len() < n {
            self.spawn_one()?;
        }
        let mut stopping = Vec::new();
        while self.children.len() > n {
            let (id, mut c) = self.children.pop().expect("non-empty");
            terminate(&mut c);
            stopping.push((id, c));
        }
        // Stopped workers finish their pushes and abandon their leases in the background.
        if !stopping.is_empty() {
            std::thread::spawn(move || {
                for (_, mut c) in stopping {
                    wait_or_kill(&mut c, Duration::from_secs(20));
                }
            });
        }
        Ok(before)
    }

    fn stop_all(&mut self) {
        for (_, c) in &mut self.children {
            terminate(c);
        }
        for (_, c) in &mut self.children {
            wait_or_kill(c, Duration::from_secs(20));
        }
        self.children.clear();
    }
}

#[derive(Clone)]
struct ControlService {
    workers: Arc<Mutex<Workers>>,
    info: Arc<ClusterFile>,
    transport: &'static str,
}

#[tonic::async_trait]
impl Control for ControlService {
    async fn scale(
        &self,
        req: Request<v1::ScaleRequest>,
    ) -> Result<Response<v1::ScaleReply>, Status> {
        let n = req.into_inner().workers as usize;
        if n > 256 {
            return Err(Status::invalid_argument(format!("{n} workers is over 256")));
        }
        let mut w = self.workers.lock().expect("workers lock");
        let before = w.scale(n).map_err(|e| Status::internal(format!("{e:#}")))?;
        tracing::info!(from = before, to = n, "scaled the workers");
        Ok(Response::new(v1::ScaleReply {
            previous: before as u32,
            workers: n as u32,
        }))
    }

    async fn get_cluster(
        &self,
        _req: Request<v1::GetClusterRequest>,
    ) -> Result<Response<v1::ClusterInfo>, Status> {
        let w = self.workers.lock().expect("workers lock");
        Ok(Response::new(v1::ClusterInfo {
            run_id: self.info.run_id.clone(),
            scheduler_addr: self.info.scheduler_addr.clone(),
            learner_addr: self.info.learner_addr.clone(),
            control_addr: self.info.control_addr.clone(),
            workers: w.children.len() as u32,
            worker_pids: w.children.iter().map(|(_, c)| c.id()).collect(),
            transport: self.transport.into(),
            out_dir: self.info.out_dir.clone(),
        }))
    }
}

/// A child service process and its ready file.
struct Service {
    name: &'static str,
    child: Child,
}

/// Starts `sacmrl <name> <argv>` (whose arguments name `ready` as the ready file) and waits
/// for its ready file.
fn start_service(
    exe: &Path,
    name: &'static str,
    argv: Vec<String>,
    security: &sacmrl_runtime::security::SecurityArgs,
    ready: &Path,
    log_dir: &Path,
) -> Result<(Service, sacmrl_runtime::ReadyFile)> {
    let _ = std::fs::remove_file(ready);
    let log = log_file(log_dir, name)?;
    let mut cmd = Command::new(exe);
    with_security(&mut cmd, security);
    sacmrl_runtime::pass_log_format(&mut cmd);
    let mut child = cmd
        .arg(name)
        .args(argv)
        .stdin(Stdio::null())
        .stdout(log.try_clone()?)
        .stderr(log)
        .spawn()
        .with_context(|| format!("starting the {name}"))?;
    let start = Instant::now();
    loop {
        if let Ok(text) = std::fs::read_to_string(ready)
            && let Ok(r) = serde_json::from_str::<sacmrl_runtime::ReadyFile>(&text)
        {
            return Ok((Service { name, child }, r));
        }
        if let Ok(Some(status)) = child.try_wait() {
            bail!(
                "the {name} exited at start ({status}); see {}/{name}.log",
                log_dir.display()
            );
        }
        if start.elapsed() > Duration::from_secs(120) {
            let _ = child.kill();
            bail!(
                "the {name} did not start within 120 s; see {}/{name}.log",
                log_dir.display()
            );
        }
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// What a finished local training leaves.
#[derive(Debug)]
pub struct ClusterOutcome {
    pub checkpoint_dir: PathBuf,
    pub updates: u64,
    pub seconds: f64,
}

fn status_line(s: &v1::TrainingStatus) -> String {
    format!(
        "v{}  workers {}  episodes {}  collisions {:.0}%  success {:.0}%  {:.0} vessel-steps/s",
        s.policy_version,
        s.workers,
        s.episodes,
        100.0 * s.collision_rate,
        100.0 * s.success_rate,
        s.vessel_steps_per_sec
    )
}

/// Runs a local training cluster with `n_workers` worker processes until `config.run.updates`.
pub fn run_cluster(
    config: &TrainConfig,
    out: &Path,
    n_workers: usize,
    args: &ClusterArgs,
    pb: &indicatif::ProgressBar,
) -> Result<ClusterOutcome> {
    let started = Instant::now();
    let exe = std::env::current_exe().context("finding the sacmrl binary")?;
    crate::files::create_dir(out)?;
    let resolved = out.join("config.resolved.toml");
    std::fs::write(&resolved, config.to_toml_string())
        .with_context(|| format!("writing {}", resolved.display()))?;
    let log_dir = out.join("logs");
    let run_id = format!(
        "{}-{}-{}",
        config
            .name
            .replace(|c: char| !c.is_ascii_alphanumeric(), "-"),
        sacmrl_runtime::net::unix_ms(),
        std::process::id()
    );
    let security = RunSecurity::prepare(out, args)?;
    let Roles {
        mut scheduler,
        scheduler_ready,
        mut learner,
        learner_ready,
    } = start_roles(
        &exe, &resolved, out, &run_id, n_workers, args, &security, &log_dir,
    )?;
    let scheduler_addr = scheduler_ready.addr.clone();
    let learner_addr = learner_ready.addr.clone();
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(1)
        .enable_all()
        .build()?;
    let workers = Arc::new(Mutex::new(Workers {
        exe: exe.clone(),
        template: sacmrl_rollout_worker::WorkerCli {
            scheduler: scheduler_addr.clone(),
            learner: learner_addr.clone(),
            transport: args.transport,
            n_envs: args.n_envs,
            metrics_listen: args.worker_metrics_listen.clone(),
            ..sacmrl_rollout_worker::WorkerCli::new()?
        },
        log_dir: log_dir.clone(),
        security: security.workers.clone(),
        next_index: 0,
        children: Vec::new(),
        crashes: Default::default(),
    }));
    let result = (|| -> Result<ClusterOutcome> {
        workers.lock().expect("workers lock").scale(n_workers)?;
        let (listener, control_addr) = rt.block_on(sacmrl_runtime::bind(&args.control_listen))?;
        let info = ClusterFile {
            run_id: run_id.clone(),
            supervisor_pid: std::process::id(),
            scheduler_addr: scheduler_addr.clone(),
            learner_addr: learner_addr.clone(),
            control_addr: control_addr.to_string(),
            out_dir: out.display().to_string(),
            seed: config.seed,
            started_unix_ms: sacmrl_runtime::net::unix_ms(),
            scheduler_metrics_addr: scheduler_ready.metrics_addr.clone(),
            learner_metrics_addr: learner_ready.metrics_addr.clone(),
            tls_ca: security.ca_file.as_ref().map(|p| p.display().to_string()),
            admin_token_file: security
                .admin_token_file
                .as_ref()
                .map(|p| p.display().to_string()),
            insecure: args.insecure,
        };
        let json = serde_json::to_string_pretty(&info)?;
        sacmrl_runtime::write_atomic_private(&out.join("cluster.json"), json.as_bytes())?;
        let discovery = discovery_dir().join(format!("{run_id}.json"));
        sacmrl_runtime::write_atomic_private(&discovery, json.as_bytes())?;
        let _cleanup = RemoveOnDrop(discovery);
        let control = ControlService {
            workers: workers.clone(),
            info: Arc::new(info),
            transport: args.transport.label(),
        };
        let stop_control = sacmrl_runtime::Shutdown::new();
        let sc = stop_control.clone();
        let health = rt.block_on(sacmrl_runtime::health_service(&["sacmrl.v1.Control"]));
        let mut control_server = security
            .servers
            .server("control", &args.control_listen)?
            .server()?;
        let server = rt.spawn(async move {
            control_server
                .add_service(health)
                .add_service(sacmrl_proto::net::reflection_service())
                .add_service(ControlServer::new(control))
                .serve_with_incoming_shutdown(
                    tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
                    async move { sc.wait().await },
                )
                .await
        });
        let interrupted = sacmrl_runtime::Shutdown::with_signal_thread()?;
        let _enter = rt.enter();
        let client_security = security.servers.client(&[&learner_addr])?;
        let mut client =
            LearnerClient::new(sacmrl_runtime::channel(&learner_addr, &client_security)?);
        let (finished, last_updates) = follow_training(
            &rt,
            &mut client,
            &mut learner,
            &mut scheduler,
            &workers,
            &interrupted,
            &log_dir,
            pb,
        )?;
        stop_control.trigger();
        let _ = rt.block_on(server);
        if !finished {
            tracing::warn!("interrupted: stopping the training (resume with --resume)");
        }
        Ok(ClusterOutcome {
            checkpoint_dir: out.join(checkpoint::CHECKPOINT),
            updates: last_updates,
            seconds: started.elapsed().as_secs_f64(),
        })
    })();
    // Stop in order: workers, learner, scheduler.
    workers.lock().expect("workers lock").stop_all();
    for svc in [&mut learner, &mut scheduler] {
        terminate(&mut svc.child);
        wait_or_kill(&mut svc.child, Duration::from_secs(30));
        tracing::debug!(service = svc.name, "stopped");
    }
    if let Err(e) = checkpoint_scheduler_state(out) {
        tracing::warn!("adding the sampler state to the checkpoint: {e:#}");
    }
    result
}

/// The scheduler and learner processes of a local training, started and ready.
struct Roles {
    scheduler: Service,
    scheduler_ready: sacmrl_runtime::ReadyFile,
    learner: Service,
    learner_ready: sacmrl_runtime::ReadyFile,
}

/// Starts the scheduler, waits for it, then the learner pointed at it (the scheduler is
/// stopped again when the learner does not come up).
#[allow(clippy::too_many_arguments)]
fn start_roles(
    exe: &Path,
    resolved: &Path,
    out: &Path,
    run_id: &str,
    n_workers: usize,
    args: &ClusterArgs,
    security: &RunSecurity,
    log_dir: &Path,
) -> Result<Roles> {
    let scheduler_ready_file = out.join(".scheduler.ready");
    let scheduler_cli = sacmrl_scheduler_svc::SchedulerCli {
        listen: args.scheduler_listen.clone(),
        state_file: out.join(checkpoint::SCHEDULER_STATE_FILE),
        run_id: run_id.to_owned(),
        lease_ms: args.lease_ms,
        ready_file: Some(scheduler_ready_file.clone()),
        metrics_listen: args.scheduler_metrics_listen.clone(),
        ..sacmrl_scheduler_svc::SchedulerCli::new(resolved.to_path_buf())?
    };
    let (mut scheduler, scheduler_ready) = start_service(
        exe,
        "scheduler",
        to_argv(&scheduler_cli)?,
        &security.servers,
        &scheduler_ready_file,
        log_dir,
    )?;
    let learner_ready_file = out.join(".learner.ready");
    let learner_cli = sacmrl_learner_svc::LearnerCli {
        listen: args.learner_listen.clone(),
        scheduler: scheduler_ready.addr.clone(),
        run_id: run_id.to_owned(),
        shm: args.transport == sacmrl_rollout_worker::TransportKind::Shm,
        colocated_workers: n_workers,
        ready_file: Some(learner_ready_file.clone()),
        metrics_listen: args.learner_metrics_listen.clone(),
        ..sacmrl_learner_svc::LearnerCli::new(resolved.to_path_buf(), out.to_path_buf())?
    };
    let learner_started = to_argv(&learner_cli).and_then(|argv| {
        start_service(
            exe,
            "learner",
            argv,
            &security.servers,
            &learner_ready_file,
            log_dir,
        )
    });
    match learner_started {
        Ok((learner, learner_ready)) => Ok(Roles {
            scheduler,
            scheduler_ready,
            learner,
            learner_ready,
        }),
        Err(e) => {
            terminate(&mut scheduler.child);
            wait_or_kill(&mut scheduler.child, Duration::from_secs(10));
            Err(e)
        }
    }
}

/// Follows a running training every 500 ms until the learner says it is finished (true) or
/// SIGINT/SIGTERM (false), with the number of updates last seen: the progress bar from the
/// learner's status, crashed workers replaced, and an error when the learner or the scheduler
/// exits.
#[allow(clippy::too_many_arguments)]
fn follow_training(
    rt: &tokio::runtime::Runtime,
    client: &mut LearnerClient<sacmrl_runtime::Channel>,
    learner: &mut Service,
    scheduler: &mut Service,
    workers: &Mutex<Workers>,
    interrupted: &sacmrl_runtime::Shutdown,
    log_dir: &Path,
    pb: &indicatif::ProgressBar,
) -> Result<(bool, u64)> {
    let mut last_updates = 0;
    loop {
        std::thread::sleep(Duration::from_millis(500));
        if interrupted.is_triggered() {
            return Ok((false, last_updates));
        }
        if let Ok(Some(status)) = learner.child.try_wait() {
            bail!(
                "the learner exited ({status}); see {}/learner.log",
                log_dir.display()
            );
        }
        if let Ok(Some(status)) = scheduler.child.try_wait() {
            bail!(
                "the scheduler exited ({status}); see {}/scheduler.log",
                log_dir.display()
            );
        }
        workers.lock().expect("workers lock").reap()?;
        let st = rt.block_on(async {
            tokio::time::timeout(
                Duration::from_secs(2),
                client.get_status(v1::GetStatusRequest {}),
            )
            .await
        });
        if let Ok(Ok(st)) = st {
            let st = st.into_inner();
            pb.set_position(st.updates);
            pb.set_message(status_line(&st));
            last_updates = st.updates;
            if st.finished {
                return Ok((true, last_updates));
            }
        }
    }
}

/// The TLS material and tokens of one local training, and what each child gets.
struct RunSecurity {
    /// The scheduler's, the learner's and the Control server's settings (their own client
    /// calls present the worker token).
    servers: sacmrl_runtime::security::SecurityArgs,
    /// The workers' settings: the CA and the worker token.
    workers: sacmrl_runtime::security::SecurityArgs,
    ca_file: Option<PathBuf>,
    admin_token_file: Option<PathBuf>,
}

impl RunSecurity {
    /// Fresh secrets in `<out>/secrets/` (or plaintext with `--insecure` on loopback).
    fn prepare(out: &Path, args: &ClusterArgs) -> Result<Self> {
        use sacmrl_runtime::security::{Role, SecurityArgs, generate_secrets, is_loopback};
        if args.insecure {
            for (flag, addr) in [
                ("--scheduler-listen", &args.scheduler_listen),
                ("--learner-listen", &args.learner_listen),
                ("--control-listen", &args.control_listen),
            ] {
                if !is_loopback(addr) {
                    bail!(
                        "--insecure (plaintext gRPC without tokens) is only allowed on loopback                          addresses; {flag} is `{addr}`"
                    );
                }
            }
            tracing::warn!("--insecure: plaintext gRPC without tokens on loopback");
            let insecure = SecurityArgs {
                insecure: true,
                ..Default::default()
            };
            return Ok(Self {
                servers: insecure.clone(),
                workers: insecure,
                ca_file: None,
                admin_token_file: None,
            });
        }
        let dir = out.join("secrets");
        let names: Vec<String> = ["127.0.0.1", "localhost", "::1"]
            .iter()
            .map(|s| s.to_string())
            .collect();
        let files = generate_secrets(&dir, &names)
            .with_context(|| format!("generating this run's TLS material in {}", dir.display()))?;
        let servers = SecurityArgs::from_dir(&dir, Role::Worker);
        let workers = SecurityArgs {
            tls_ca: Some(files.ca_cert()),
            token_file: Some(files.worker_token()),
            ..Default::default()
        };
        Ok(Self {
            servers,
            workers,
            ca_file: Some(files.ca_cert()),
            admin_token_file: Some(files.admin_token()),
        })
    }
}

/// Puts the sampler state that the stopped scheduler saved into the learner's checkpoint as
/// `scheduler.json`, so that a cluster run leaves the same run directory as an in-process one
/// (`sacmrl_train::checkpoint`). The scheduler's own state file stays what it resumes from.
fn checkpoint_scheduler_state(out: &Path) -> Result<()> {
    let dir = out.join(checkpoint::CHECKPOINT);
    let file = out.join(checkpoint::SCHEDULER_STATE_FILE);
    if !dir.join(checkpoint::LEARNER_WEIGHTS).exists() || !file.exists() {
        return Ok(());
    }
    let saved = sacmrl_scheduler_svc::StateFile::read(&file)?;
    checkpoint::write_scheduler_state(&dir, &saved.scheduler)?;
    Ok(())
}

struct RemoveOnDrop(PathBuf);

impl Drop for RemoveOnDrop {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.0);
    }
}

/// `sacmrl status`.
#[derive(Debug, Args)]
pub struct StatusArgs {
    /// The learner's address (default: the training running on this host, else 127.0.0.1:50052).
    #[arg(long)]
    pub learner: Option<String>,
    /// Print one JSON object (keys include policy_version, vessel_steps, workers, collision_rate).
    #[arg(long)]
    pub json: bool,
    /// TLS CA and token (default: those of the training running on this host).
    #[command(flatten)]
    pub security: sacmrl_runtime::security::SecurityArgs,
}

/// The client security of `status`/`scale`: explicit flags or environment first, else the
/// discovered local training's CA and admin token.
fn cli_security(
    args: &sacmrl_runtime::security::SecurityArgs,
    discovered: Option<&ClusterFile>,
    addr: &str,
) -> Result<sacmrl_runtime::security::ClientSecurity> {
    let explicit = args.insecure
        || args
            .tls_ca
            .as_ref()
            .is_some_and(|p| !p.as_os_str().is_empty());
    match discovered {
        Some(c) if !explicit => c.client_security(),
        _ => args.client(&[addr]),
    }
}

/// The status JSON of `sacmrl status --json`: the learner's `v1::TrainingStatus` as it is (its
/// proto field names, serde-derived on the generated type) and the address that answered.
#[derive(Debug, Serialize)]
struct StatusJson<'a> {
    learner: &'a str,
    #[serde(flatten)]
    status: &'a v1::TrainingStatus,
}

pub fn run_status(args: StatusArgs) -> Result<()> {
    let discovered =
        discover().filter(|c| args.learner.as_deref().is_none_or(|l| l == c.learner_addr));
    let addr = args
        .learner
        .clone()
        .or_else(|| discovered.as_ref().map(|c| c.learner_addr.clone()))
        .unwrap_or_else(|| sacmrl_runtime::net::DEFAULT_LEARNER_ADDR.to_string());
    let security = cli_security(&args.security, discovered.as_ref(), &addr)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let st = rt
        .block_on(async {
            let mut c = LearnerClient::new(sacmrl_runtime::channel(&addr, &security)?);
            let r = tokio::time::timeout(
                Duration::from_secs(5),
                c.get_status(v1::GetStatusRequest {}),
            )
            .await
            .context("timed out")??;
            anyhow::Ok(r.into_inner())
        })
        .with_context(|| {
            format!(
                "asking the learner at {addr} for its status (is a training running? `sacmrl \
                 train` starts one; --learner ADDR names another)"
            )
        })?;
    if args.json {
        let j = StatusJson {
            learner: &addr,
            status: &st,
        };
        println!("{}", serde_json::to_string(&j)?);
    } else {
        println!("run {} at {addr}", st.run_id);
        println!(
            "  policy version {}  updates {}/{}{}",
            st.policy_version,
            st.updates,
            st.updates_total,
            if st.finished { " (finished)" } else { "" }
        );
        println!("  {}", status_line(&st));
        println!(
            "  ingest queue {}/{}  meta-rollouts {} (shm {}, grpc {})  stale dropped {}",
            st.ingest_queue_depth,
            st.ingest_queue_capacity,
            st.meta_rollouts_ingested,
            st.meta_rollouts_by_shm,
            st.meta_rollouts_by_grpc,
            st.stale_dropped
        );
        for w in &st.worker_list {
            println!(
                "  worker {} ({}) at policy v{}",
                w.worker_id, w.transport, w.policy_version
            );
        }
        for r in &st.rejected {
            println!("  rejected {}: {}", r.reason, r.count);
        }
    }
    Ok(())
}

/// `sacmrl scale`.
#[derive(Debug, Args)]
pub struct ScaleArgs {
    /// The number of worker processes to run.
    #[arg(long)]
    pub workers: u32,
    /// The control address of the `sacmrl train` supervisor (default: the training running on
    /// this host, else 127.0.0.1:50053).
    #[arg(long)]
    pub control: Option<String>,
    /// TLS CA and admin token (default: those of the training running on this host).
    #[command(flatten)]
    pub security: sacmrl_runtime::security::SecurityArgs,
}

pub fn run_scale(args: ScaleArgs) -> Result<()> {
    let discovered =
        discover().filter(|c| args.control.as_deref().is_none_or(|a| a == c.control_addr));
    let addr = args
        .control
        .clone()
        .or_else(|| discovered.as_ref().map(|c| c.control_addr.clone()))
        .unwrap_or_else(|| sacmrl_runtime::net::DEFAULT_CONTROL_ADDR.to_string());
    let security = cli_security(&args.security, discovered.as_ref(), &addr)?;
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let reply = rt
        .block_on(async {
            let mut c =
                v1::control_client::ControlClient::new(sacmrl_runtime::channel(&addr, &security)?);
            let r = tokio::time::timeout(
                Duration::from_secs(10),
                c.scale(v1::ScaleRequest {
                    workers: args.workers,
                }),
            )
            .await
            .context("timed out")??;
            anyhow::Ok(r.into_inner())
        })
        .with_context(|| {
            format!(
                "asking the supervisor at {addr} to scale (only a running `sacmrl train` owns \
                 worker processes; --control ADDR names one)"
            )
        })?;
    println!("workers: {} -> {}", reply.previous, reply.workers);
    Ok(())
}

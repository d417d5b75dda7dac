//! Real processes on loopback: start the scheduler, learner and workers of the `sacmrl` binary,
//! talk to them over gRPC, stop or kill them.
//!
//! Security set-up lives here, once: every test binary generates one set of TLS material and
//! tokens ([`secrets`]); [`spawn`] gives it to the role processes (`scheduler`, `learner`,
//! `worker`) through environment variables (file paths only), [`client_security`] and the
//! clients below use it (the worker token), and [`command`] runs any other `sacmrl` command
//! with it (the admin token). `sacmrl train` makes its own per-run secrets.

#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::Mutex;
use std::time::{Duration, Instant};

use sacmrl_proto::v1;
use sacmrl_rollout::{MetaRollout, RolloutError, RolloutWorker, TaskSupplier, WorkerConfig};
use sacmrl_runtime::security::{ClientSecurity, Role, SecurityArgs};
use sacmrl_scheduler::TaskSpec;
use sacmrl_sim::EnvConfig;

/// The cluster tests run one at a time: each starts several CPU-hungry processes.
pub static SERIAL: Mutex<()> = Mutex::new(());

pub fn serial() -> std::sync::MutexGuard<'static, ()> {
    SERIAL.lock().unwrap_or_else(|p| p.into_inner())
}

pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .and_then(Path::parent)
        .expect("services/sacmrl lives two levels down")
        .to_path_buf()
}

pub fn fixture(name: &str) -> PathBuf {
    repo_root().join("tests/fixtures").join(name)
}

pub fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_sacmrl")
}

/// A child process killed when dropped; its log is kept in the test's directory.
#[derive(Debug)]
pub struct Proc {
    pub name: String,
    pub child: Option<Child>,
    pub log: PathBuf,
}

impl Proc {
    pub fn pid(&self) -> u32 {
        self.child.as_ref().expect("running").id()
    }

    pub fn kill9(&mut self) {
        if let Some(mut c) = self.child.take() {
            let _ = c.kill();
            let _ = c.wait();
        }
    }

    /// SIGTERM, then wait for the exit (SIGKILL after `timeout`); returns whether it exited 0.
    pub fn terminate(&mut self, timeout: Duration) -> bool {
        let Some(mut c) = self.child.take() else {
            return false;
        };
        let _ = nix::sys::signal::kill(
            nix::unistd::Pid::from_raw(c.id() as i32),
            nix::sys::signal::Signal::SIGTERM,
        );
        let start = Instant::now();
        while start.elapsed() < timeout {
            if let Ok(Some(s)) = c.try_wait() {
                return s.success();
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = c.kill();
        let _ = c.wait();
        false
    }

    pub fn log_text(&self) -> String {
        std::fs::read_to_string(&self.log).unwrap_or_default()
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        self.kill9();
    }
}

/// This test binary's TLS material and tokens (generated once, in a temporary directory).
pub fn secrets() -> &'static Path {
    static DIR: std::sync::OnceLock<PathBuf> = std::sync::OnceLock::new();
    DIR.get_or_init(|| {
        let dir = tempfile::Builder::new()
            .prefix("sacmrl-test-secrets-")
            .tempdir()
            .unwrap()
            .keep();
        let names: Vec<String> = ["127.0.0.1", "localhost"].map(String::from).to_vec();
        sacmrl_runtime::security::generate_secrets(&dir, &names).unwrap();
        dir
    })
}

/// The environment that gives a process the test secrets, presenting the token of `role`.
pub fn security_env(role: Role) -> Vec<(&'static str, String)> {
    SecurityArgs::from_dir(secrets(), role).to_env()
}

/// The token of `role`.
pub fn token(role: Role) -> String {
    let f = match role {
        Role::Worker => sacmrl_runtime::security::WORKER_TOKEN_FILE,
        Role::Admin => sacmrl_runtime::security::ADMIN_TOKEN_FILE,
    };
    std::fs::read_to_string(secrets().join(f)).unwrap()
}

/// A client of the test's servers: the test CA and the token of `role`.
pub fn client_security(role: Role) -> ClientSecurity {
    SecurityArgs::from_dir(secrets(), role)
        .client(&["127.0.0.1:1"])
        .unwrap()
}

/// `sacmrl <args>` with the test secrets and the admin token (for `status --learner ADDR`
/// and other clients of servers started by [`spawn`]).
pub fn command(args: &[&str]) -> Command {
    let mut c = Command::new(bin());
    for k in SecurityArgs::ENV {
        c.env_remove(k);
    }
    c.args(args).envs(security_env(Role::Admin));
    c
}

/// Starts `sacmrl <args>`; the roles (`scheduler`, `learner`, `worker`) get the test secrets.
pub fn spawn(dir: &Path, name: &str, args: &[String]) -> Proc {
    spawn_with_env(dir, name, args, &[])
}

/// [`spawn`] with extra environment variables (which override the security ones).
pub fn spawn_with_env(dir: &Path, name: &str, args: &[String], envs: &[(&str, &str)]) -> Proc {
    let is_role = matches!(
        args.first().map(String::as_str),
        Some("scheduler" | "learner" | "worker")
    );
    let security = if is_role {
        security_env(Role::Worker)
    } else {
        Vec::new()
    };
    let log = dir.join(format!("{name}.log"));
    let f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&log)
        .unwrap();
    let child = Command::new(bin())
        .args(args)
        .current_dir(repo_root())
        .env("TMPDIR", dir)
        .env("RUST_LOG", "info")
        .envs(security)
        .envs(envs.iter().copied())
        .stdin(Stdio::null())
        .stdout(f.try_clone().unwrap())
        .stderr(f)
        .spawn()
        .unwrap();
    Proc {
        name: name.into(),
        child: Some(child),
        log,
    }
}

fn wait_ready(dir: &Path, ready: &Path, proc: &mut Proc) -> String {
    let start = Instant::now();
    loop {
        if let Ok(t) = std::fs::read_to_string(ready)
            && let Ok(v) = serde_json::from_str::<serde_json::Value>(&t)
        {
            return v["addr"].as_str().unwrap().to_string();
        }
        if let Some(Ok(Some(s))) = proc.child.as_mut().map(|c| c.try_wait()) {
            panic!("{} exited at start ({s}):\n{}", proc.name, proc.log_text());
        }
        assert!(
            start.elapsed() < Duration::from_secs(120),
            "{} did not start; log in {}",
            proc.name,
            dir.display()
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// The scheduler role's arguments every test gives: config, listen address, state file, run id.
pub fn scheduler_args(config: &Path, listen: &str, state_file: &Path, run_id: &str) -> Vec<String> {
    vec![
        "scheduler".into(),
        "--config".into(),
        config.display().to_string(),
        "--listen".into(),
        listen.into(),
        "--state-file".into(),
        state_file.display().to_string(),
        "--run-id".into(),
        run_id.into(),
    ]
}

pub fn start_scheduler(dir: &Path, config: &Path, lease_ms: u64, run_id: &str) -> (Proc, String) {
    start_scheduler_at(dir, config, lease_ms, run_id, "127.0.0.1:0")
}

pub fn start_scheduler_at(
    dir: &Path,
    config: &Path,
    lease_ms: u64,
    run_id: &str,
    listen: &str,
) -> (Proc, String) {
    let ready = dir.join("scheduler.ready");
    let _ = std::fs::remove_file(&ready);
    let mut p = spawn(
        dir,
        "scheduler",
        &[
            scheduler_args(config, listen, &dir.join("scheduler-state.json"), run_id),
            vec![
                "--lease-ms".into(),
                lease_ms.to_string(),
                "--persist-every-ms".into(),
                "100".into(),
                "--ready-file".into(),
                ready.display().to_string(),
            ],
        ]
        .concat(),
    );
    let addr = wait_ready(dir, &ready, &mut p);
    (p, addr)
}

pub fn start_learner(
    dir: &Path,
    config: &Path,
    scheduler: &str,
    run_id: &str,
    listen: &str,
) -> (Proc, String) {
    start_learner_with_env(dir, config, scheduler, run_id, listen, &[])
}

/// The arguments of a learner of run directory `dir/run`.
pub fn learner_args(
    dir: &Path,
    config: &Path,
    scheduler: &str,
    run_id: &str,
    listen: &str,
) -> Vec<String> {
    vec![
        "learner".into(),
        "--config".into(),
        config.display().to_string(),
        "--out".into(),
        dir.join("run").display().to_string(),
        "--listen".into(),
        listen.into(),
        "--scheduler".into(),
        scheduler.into(),
        "--run-id".into(),
        run_id.into(),
        "--worker-timeout-ms".into(),
        "4000".into(),
        "--ready-file".into(),
        dir.join("learner.ready").display().to_string(),
    ]
}

/// [`start_learner`] with extra environment variables.
pub fn start_learner_with_env(
    dir: &Path,
    config: &Path,
    scheduler: &str,
    run_id: &str,
    listen: &str,
    envs: &[(&str, &str)],
) -> (Proc, String) {
    let ready = dir.join("learner.ready");
    let _ = std::fs::remove_file(&ready);
    let mut p = spawn_with_env(
        dir,
        "learner",
        &learner_args(dir, config, scheduler, run_id, listen),
        envs,
    );
    let addr = wait_ready(dir, &ready, &mut p);
    (p, addr)
}

pub fn start_worker(dir: &Path, scheduler: &str, learner: &str, transport: &str, id: &str) -> Proc {
    spawn(
        dir,
        &format!("worker-{id}"),
        &[
            "worker".into(),
            "--scheduler".into(),
            scheduler.into(),
            "--learner".into(),
            learner.into(),
            "--transport".into(),
            transport.into(),
            "--worker-id".into(),
            id.into(),
        ],
    )
}

pub fn unique_run_id(tag: &str) -> String {
    format!(
        "test-{tag}-{}-{}",
        std::process::id(),
        std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .unwrap()
            .as_millis()
    )
}

pub fn rt() -> tokio::runtime::Runtime {
    tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .unwrap()
}

/// A lazily connecting channel to a test server with `security`.
pub fn channel_with(addr: &str, security: &ClientSecurity) -> sacmrl_runtime::Channel {
    sacmrl_runtime::channel(addr, security).unwrap()
}

/// A channel to a test server with the worker token.
pub fn channel(addr: &str) -> sacmrl_runtime::Channel {
    channel_with(addr, &client_security(Role::Worker))
}

pub fn learner_client(addr: &str) -> v1::learner_client::LearnerClient<sacmrl_runtime::Channel> {
    v1::learner_client::LearnerClient::new(channel(addr))
        .max_decoding_message_size(64 << 20)
        .max_encoding_message_size(64 << 20)
}

pub fn scheduler_client(
    addr: &str,
) -> v1::scheduler_client::SchedulerClient<sacmrl_runtime::Channel> {
    v1::scheduler_client::SchedulerClient::new(channel(addr))
}

/// A client of a `sacmrl train` run (run directory `out`), which makes its own secrets: its
/// CA and worker token from `<out>/secrets/`.
pub fn train_client_security(out: &Path) -> ClientSecurity {
    let dir = out.join("secrets");
    SecurityArgs {
        tls_ca: Some(dir.join(sacmrl_runtime::security::CA_CERT_FILE)),
        token_file: Some(dir.join(sacmrl_runtime::security::WORKER_TOKEN_FILE)),
        ..Default::default()
    }
    .client(&["127.0.0.1:1"])
    .unwrap()
}

pub fn status(rt: &tokio::runtime::Runtime, addr: &str) -> Option<v1::TrainingStatus> {
    status_with(rt, addr, &client_security(Role::Worker))
}

/// [`status`] of a server with other secrets (a `sacmrl train` run: [`train_client_security`]).
pub fn status_with(
    rt: &tokio::runtime::Runtime,
    addr: &str,
    security: &ClientSecurity,
) -> Option<v1::TrainingStatus> {
    let mut c = v1::learner_client::LearnerClient::new(channel_with(addr, security));
    rt.block_on(async {
        tokio::time::timeout(
            Duration::from_secs(3),
            c.get_status(v1::GetStatusRequest {}),
        )
        .await
    })
    .ok()?
    .ok()
    .map(|r| r.into_inner())
}

pub fn scheduler_state(rt: &tokio::runtime::Runtime, addr: &str) -> Option<v1::SchedulerState> {
    let mut c = scheduler_client(addr);
    rt.block_on(async {
        tokio::time::timeout(Duration::from_secs(3), c.get_state(v1::GetStateRequest {})).await
    })
    .ok()?
    .ok()
    .map(|r| r.into_inner())
}

/// Polls `f` until it returns Some, panicking with `what` after `timeout`.
pub fn wait_for<T>(what: &str, timeout: Duration, f: impl FnMut() -> Option<T>) -> T {
    wait_for_logged(what, timeout, &[], f)
}

/// [`wait_for`], with the logs of `procs` in the panic message on a timeout.
pub fn wait_for_logged<T>(
    what: &str,
    timeout: Duration,
    procs: &[&Proc],
    mut f: impl FnMut() -> Option<T>,
) -> T {
    let start = Instant::now();
    loop {
        if let Some(v) = f() {
            return v;
        }
        if start.elapsed() >= timeout {
            let logs: String = procs
                .iter()
                .map(|p| format!("\n--- {} ---\n{}", p.name, p.log_text()))
                .collect();
            panic!("timed out waiting for {what}{logs}");
        }
        std::thread::sleep(Duration::from_millis(200));
    }
}

pub fn rejected(st: &v1::TrainingStatus, reason: &str) -> u64 {
    st.rejected
        .iter()
        .find(|r| r.reason == reason)
        .map(|r| r.count)
        .unwrap_or(0)
}

/// A free loopback port (bound and released: a restarted learner can listen on it again).
pub fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The gRPC health of the whole server (`""`): `Some(status)` (1 = SERVING, 2 = NOT_SERVING)
/// or `None` when it does not answer.
pub fn health(rt: &tokio::runtime::Runtime, addr: &str) -> Option<i32> {
    let mut c = tonic_health::pb::health_client::HealthClient::new(channel(addr));
    rt.block_on(async {
        tokio::time::timeout(
            Duration::from_secs(3),
            c.check(tonic_health::pb::HealthCheckRequest {
                service: String::new(),
            }),
        )
        .await
    })
    .ok()?
    .ok()
    .map(|r| r.into_inner().status)
}

/// Leases tasks from the scheduler at `saddr` and runs them with the learner's current policy
/// here, in the test, until `n` meta-rollouts finished. Returns them with the run config.
pub fn make_rollouts(
    rt: &tokio::runtime::Runtime,
    saddr: &str,
    laddr: &str,
    n: usize,
) -> (Vec<MetaRollout>, v1::RunConfig) {
    let mut sched = scheduler_client(saddr);
    let rc = rt
        .block_on(sched.get_run_config(v1::GetRunConfigRequest {}))
        .unwrap()
        .into_inner();
    let env: EnvConfig = toml::from_str::<EnvConfig>(&rc.env_toml)
        .unwrap()
        .resolved();
    let mut worker_cfg: WorkerConfig = toml::from_str(&rc.worker_toml).unwrap();
    worker_cfg.n_envs = 2;
    let snap = rt
        .block_on(learner_client(laddr).get_policy(v1::GetPolicyRequest { policy_version: 0 }))
        .unwrap()
        .into_inner();
    let weights = sacmrl_proto::weights_of(&snap).unwrap();
    let mut supplier = GrpcSupplier {
        rt,
        client: sched.clone(),
        env: env.clone(),
    };
    let mut worker = RolloutWorker::new(
        worker_cfg,
        env,
        rc.max_vessels as usize,
        &weights,
        5,
        &mut supplier,
    )
    .unwrap();
    let mut rollouts = Vec::new();
    while rollouts.len() < n {
        rollouts.extend(worker.step(&mut supplier).unwrap());
    }
    (rollouts, rc)
}

pub struct GrpcSupplier<'a> {
    pub rt: &'a tokio::runtime::Runtime,
    pub client: v1::scheduler_client::SchedulerClient<sacmrl_runtime::Channel>,
    pub env: EnvConfig,
}

impl TaskSupplier for GrpcSupplier<'_> {
    fn next_task(&mut self) -> Result<TaskSpec, RolloutError> {
        let reply = self
            .rt
            .block_on(self.client.lease(v1::LeaseRequest {
                worker_id: "test".into(),
                max_tasks: 1,
            }))
            .map_err(|e| RolloutError::Supplier(e.to_string()))?;
        let task = &reply.into_inner().tasks[0];
        sacmrl_proto::task_from_proto(task, &self.env)
            .map_err(|e| RolloutError::Supplier(e.to_string()))
    }
}

pub fn push(
    rt: &tokio::runtime::Runtime,
    addr: &str,
    msgs: Vec<v1::TrajectoryMessage>,
) -> Result<v1::PushReply, tonic::Status> {
    let mut c = learner_client(addr);
    rt.block_on(c.push_trajectories(tokio_stream::iter(msgs)))
        .map(|r| r.into_inner())
}

pub fn msgs(m: &MetaRollout) -> Vec<v1::TrajectoryMessage> {
    sacmrl_proto::messages_of(m, "test", 0)
}

pub fn chunk_mut(msgs: &mut [v1::TrajectoryMessage], i: usize) -> &mut v1::TrajectoryChunk {
    match msgs[i + 1].kind.as_mut().unwrap() {
        v1::trajectory_message::Kind::Chunk(c) => c,
        _ => panic!("not a chunk"),
    }
}

pub fn header_mut(msgs: &mut [v1::TrajectoryMessage]) -> &mut v1::MetaRolloutHeader {
    match msgs[0].kind.as_mut().unwrap() {
        v1::trajectory_message::Kind::Header(h) => h,
        _ => panic!("not a header"),
    }
}

pub fn set_f32(t: &mut Option<v1::Tensor>, index: usize, value: f32) {
    let t = t.as_mut().unwrap();
    t.data[index * 4..index * 4 + 4].copy_from_slice(&value.to_le_bytes());
}

/// [`Proc::terminate`] while `rt` keeps running: a server's graceful shutdown waits for its
/// clients' HTTP/2 connections to acknowledge it, and the test's own (idle) clients live on
/// `rt`, which must be polled for that.
pub fn terminate_driving(rt: &tokio::runtime::Runtime, proc: &mut Proc, timeout: Duration) -> bool {
    let mut owned = Proc {
        name: proc.name.clone(),
        child: proc.child.take(),
        log: proc.log.clone(),
    };
    rt.block_on(async move {
        tokio::task::spawn_blocking(move || owned.terminate(timeout))
            .await
            .expect("terminate")
    })
}

/// [`start_scheduler`] with extra command-line arguments (caps, limits).
pub fn start_scheduler_with_args(
    dir: &Path,
    config: &Path,
    lease_ms: u64,
    run_id: &str,
    extra: &[&str],
) -> (Proc, String) {
    let ready = dir.join("scheduler.ready");
    let _ = std::fs::remove_file(&ready);
    let mut args = scheduler_args(
        config,
        "127.0.0.1:0",
        &dir.join("scheduler-state.json"),
        run_id,
    );
    args.extend([
        "--lease-ms".to_string(),
        lease_ms.to_string(),
        "--persist-every-ms".into(),
        "100".into(),
        "--ready-file".into(),
        ready.display().to_string(),
    ]);
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut p = spawn(dir, "scheduler", &args);
    let addr = wait_ready(dir, &ready, &mut p);
    (p, addr)
}

/// [`start_learner`] with extra command-line arguments (caps, limits).
pub fn start_learner_with_args(
    dir: &Path,
    config: &Path,
    scheduler: &str,
    run_id: &str,
    extra: &[&str],
) -> (Proc, String) {
    let ready = dir.join("learner.ready");
    let _ = std::fs::remove_file(&ready);
    let mut args = learner_args(dir, config, scheduler, run_id, "127.0.0.1:0");
    // A flag given in `extra` replaces the default of `learner_args` (clap takes each once).
    for (i, flag) in extra.iter().enumerate() {
        if flag.starts_with("--")
            && i + 1 < extra.len()
            && let Some(k) = args.iter().position(|a| a == flag)
        {
            args.drain(k..k + 2);
        }
    }
    args.extend(extra.iter().map(|s| s.to_string()));
    let mut p = spawn(dir, "learner", &args);
    let addr = wait_ready(dir, &ready, &mut p);
    (p, addr)
}

/// A gRPC method called with raw request bytes (what a client with a broken or hostile
/// encoder sends): the server's status, or `Ok` with the raw reply bytes.
pub async fn raw_call(
    addr: &str,
    path: &'static str,
    body: Vec<u8>,
) -> Result<Vec<u8>, tonic::Status> {
    let mut grpc = tonic::client::Grpc::new(channel(addr));
    grpc.ready()
        .await
        .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
    let path = tonic::codegen::http::uri::PathAndQuery::from_static(path);
    grpc.unary(tonic::Request::new(body), path, RawCodec)
        .await
        .map(|r| r.into_inner())
}

/// Bytes in, bytes out: no protobuf on the client side.
#[derive(Debug, Clone, Copy, Default)]
pub struct RawCodec;

impl tonic::codec::Codec for RawCodec {
    type Encode = Vec<u8>;
    type Decode = Vec<u8>;
    type Encoder = RawCodec;
    type Decoder = RawCodec;
    fn encoder(&mut self) -> Self::Encoder {
        RawCodec
    }
    fn decoder(&mut self) -> Self::Decoder {
        RawCodec
    }
}

impl tonic::codec::Encoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn encode(
        &mut self,
        item: Vec<u8>,
        dst: &mut tonic::codec::EncodeBuf<'_>,
    ) -> Result<(), tonic::Status> {
        bytes_put(dst, &item);
        Ok(())
    }
}

fn bytes_put(dst: &mut tonic::codec::EncodeBuf<'_>, item: &[u8]) {
    use prost::bytes::BufMut as _;
    dst.put_slice(item);
}

impl tonic::codec::Decoder for RawCodec {
    type Item = Vec<u8>;
    type Error = tonic::Status;
    fn decode(
        &mut self,
        src: &mut tonic::codec::DecodeBuf<'_>,
    ) -> Result<Option<Vec<u8>>, tonic::Status> {
        use prost::bytes::Buf as _;
        let mut out = vec![0; src.remaining()];
        src.copy_to_slice(&mut out);
        Ok(Some(out))
    }
}

/// The resident set size of process `pid` in KiB (`VmRSS` of `/proc/<pid>/status`).
pub fn rss_kib(pid: u32) -> u64 {
    let text = std::fs::read_to_string(format!("/proc/{pid}/status")).unwrap_or_default();
    text.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .unwrap_or(0)
}

/// Reports a meta-rollout's outcome to the scheduler as `worker`.
pub fn report(
    rt: &tokio::runtime::Runtime,
    saddr: &str,
    m: &MetaRollout,
    worker: &str,
) -> Result<v1::ReportReply, tonic::Status> {
    let mut c = scheduler_client(saddr);
    rt.block_on(
        c.report(v1::ReportRequest {
            task_id: m.task_id,
            meta_return: m.meta_return,
            worker_id: worker.into(),
            policy_version: m.newest_policy_version,
            episodes: m
                .episodes
                .iter()
                .map(sacmrl_proto::episode_to_proto)
                .collect(),
        }),
    )
    .map(|r| r.into_inner())
}

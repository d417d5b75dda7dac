//! `sacmrl bench transport` and `sacmrl bench cluster`: the trajectory transports on the same
//! chunk stream, and the whole local cluster end to end.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{Context, Result, bail};
use prost::Message as _;
use serde::Serialize;
use tonic::{Request, Response, Status, Streaming};

use sacmrl_proto::v1;
use sacmrl_proto::v1::learner_server::{Learner as LearnerApi, LearnerServer};
use sacmrl_rollout::MetaRollout;

/// A real chunk stream: meta-rollouts of the config's task with its untrained policy.
fn chunk_stream(config: &sacmrl_config::TrainConfig, n: usize) -> Result<Vec<MetaRollout>> {
    let (mut worker, mut supplier, _) = crate::bench::worker_for(config)?;
    let mut out = Vec::with_capacity(n);
    while out.len() < n {
        out.extend(worker.step(&mut supplier)?);
    }
    out.truncate(n);
    Ok(out)
}

#[derive(Debug, Clone, Serialize)]
pub struct TransportFigures {
    pub transport: String,
    pub meta_rollouts: usize,
    pub chunks: usize,
    pub megabytes: f64,
    pub seconds: f64,
    pub mb_per_sec: f64,
    pub chunks_per_sec: f64,
    pub meta_rollouts_per_sec: f64,
    /// Send to decoded-and-validated at the receiver, per meta-rollout.
    pub latency_p50_ms: f64,
    pub latency_p99_ms: f64,
    /// CPU time of the receiving side (decode + validation) per chunk.
    pub receiver_us_per_chunk: f64,
}

#[derive(Default)]
struct Recv {
    latencies_ms: Vec<f64>,
    receiver_seconds: f64,
    chunks: usize,
}

fn figures(transport: &str, n: usize, bytes: usize, secs: f64, r: &Recv) -> TransportFigures {
    let mut lat = r.latencies_ms.clone();
    lat.sort_by(f64::total_cmp);
    let q = |p: f64| {
        lat.get(((lat.len() as f64 - 1.0) * p).round() as usize)
            .copied()
            .unwrap_or(0.0)
    };
    TransportFigures {
        transport: transport.into(),
        meta_rollouts: n,
        chunks: r.chunks,
        megabytes: bytes as f64 / 1e6,
        seconds: secs,
        mb_per_sec: bytes as f64 / 1e6 / secs,
        chunks_per_sec: r.chunks as f64 / secs,
        meta_rollouts_per_sec: n as f64 / secs,
        latency_p50_ms: q(0.5),
        latency_p99_ms: q(0.99),
        receiver_us_per_chunk: 1e6 * r.receiver_seconds / r.chunks.max(1) as f64,
    }
}

fn receive(
    header: v1::MetaRolloutHeader,
    chunks: Vec<v1::TrajectoryChunk>,
    expect: &sacmrl_proto::Expect,
    started: Instant,
    recv: &Mutex<Recv>,
) -> Result<(), sacmrl_proto::WireError> {
    let sent = header.sent_unix_ns;
    let received = sacmrl_proto::meta_rollout_from_proto(header, chunks, expect)?;
    let now = sacmrl_runtime::net::unix_ns();
    let mut r = recv.lock().expect("recv lock");
    r.latencies_ms.push(now.saturating_sub(sent) as f64 / 1e6);
    r.receiver_seconds += started.elapsed().as_secs_f64();
    r.chunks += received.rollout.chunks.len();
    Ok(())
}

fn bench_shm(
    stream: &[MetaRollout],
    repeats: usize,
    expect: &sacmrl_proto::Expect,
) -> Result<TransportFigures> {
    let run_id = format!("bench-{}", std::process::id());
    let cfg = sacmrl_shm::ShmConfig::new(&run_id, 4);
    let recv = Arc::new(Mutex::new(Recv::default()));
    let total = stream.len() * repeats;
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let receiver = {
        let cfg = cfg.clone();
        let recv = recv.clone();
        let expect = expect.clone();
        std::thread::spawn(move || -> Result<()> {
            let mut rx = sacmrl_shm::TrajectoryReceiver::open(&cfg)?;
            let _ = ready_tx.send(());
            let mut got = 0;
            let deadline = Instant::now() + Duration::from_secs(300);
            while got < total {
                let r = rx.try_recv(|bytes| {
                    let t = Instant::now();
                    let bundle = v1::MetaRolloutBundle::decode(bytes)?;
                    anyhow::Ok((bundle, t))
                })?;
                match r {
                    Some(Ok((b, t))) => {
                        receive(b.header.context("no header")?, b.chunks, &expect, t, &recv)?;
                        got += 1;
                    }
                    Some(Err(e)) => return Err(e),
                    None => std::hint::spin_loop(),
                }
                if Instant::now() > deadline {
                    bail!("shm bench: only {got} of {total} arrived");
                }
            }
            Ok(())
        })
    };
    ready_rx.recv().context("the shm receiver did not start")?;
    let mut sender = sacmrl_shm::TrajectorySender::open(&cfg, "bench")?;
    let mut bytes = 0;
    let started = Instant::now();
    for _ in 0..repeats {
        for m in stream {
            let payload =
                sacmrl_proto::bundle_of(m, "bench", sacmrl_runtime::net::unix_ns()).encode_to_vec();
            bytes += payload.len();
            loop {
                match sender.send(&payload, Duration::from_millis(500)) {
                    Ok(true) => break,
                    Ok(false) => std::thread::sleep(Duration::from_millis(1)),
                    Err(sacmrl_shm::ShmError::Timeout { .. }) => continue,
                    Err(e) => return Err(e.into()),
                }
            }
        }
    }
    receiver
        .join()
        .map_err(|_| anyhow::anyhow!("receiver panicked"))??;
    let secs = started.elapsed().as_secs_f64();
    let r = recv.lock().expect("recv lock");
    Ok(figures("shm", total, bytes, secs, &r))
}

/// A server with the learner's push endpoint doing what the learner's gate does with the
/// bytes (decode, validate), without the training behind it.
#[derive(Clone)]
struct PushOnly {
    expect: sacmrl_proto::Expect,
    recv: Arc<Mutex<Recv>>,
}

#[tonic::async_trait]
impl LearnerApi for PushOnly {
    async fn push_trajectories(
        &self,
        request: Request<Streaming<v1::TrajectoryMessage>>,
    ) -> Result<Response<v1::PushReply>, Status> {
        let mut s = request.into_inner();
        let mut header = None;
        let mut chunks = Vec::new();
        let mut busy = Duration::ZERO;
        while let Some(m) = s.message().await? {
            let t = Instant::now();
            match m.kind {
                Some(v1::trajectory_message::Kind::Header(h)) => header = Some(h),
                Some(v1::trajectory_message::Kind::Chunk(c)) => chunks.push(c),
                None => {}
            }
            busy += t.elapsed();
        }
        let t = Instant::now() - busy;
        receive(
            header.ok_or_else(|| Status::invalid_argument("no header"))?,
            chunks,
            &self.expect,
            t,
            &self.recv,
        )
        .map_err(|e| e.to_status())?;
        Ok(Response::new(v1::PushReply::default()))
    }
    type WatchPolicyStream =
        tokio_stream::wrappers::ReceiverStream<Result<v1::PolicySnapshot, Status>>;
    async fn watch_policy(
        &self,
        _: Request<v1::WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        Err(Status::unimplemented("bench server"))
    }
    async fn get_policy(
        &self,
        _: Request<v1::GetPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        Err(Status::unimplemented("bench server"))
    }
    async fn act(&self, _: Request<v1::ActRequest>) -> Result<Response<v1::ActReply>, Status> {
        Err(Status::unimplemented("bench server"))
    }
    async fn get_status(
        &self,
        _: Request<v1::GetStatusRequest>,
    ) -> Result<Response<v1::TrainingStatus>, Status> {
        Err(Status::unimplemented("bench server"))
    }
    async fn heartbeat(
        &self,
        _: Request<v1::WorkerHeartbeat>,
    ) -> Result<Response<v1::HeartbeatReply>, Status> {
        Err(Status::unimplemented("bench server"))
    }
}

fn bench_grpc(
    stream: &[MetaRollout],
    repeats: usize,
    expect: &sacmrl_proto::Expect,
) -> Result<TransportFigures> {
    let rt = tokio::runtime::Builder::new_multi_thread()
        .worker_threads(2)
        .enable_all()
        .build()?;
    let recv = Arc::new(Mutex::new(Recv::default()));
    let server = PushOnly {
        expect: expect.clone(),
        recv: recv.clone(),
    };
    let (listener, addr) = rt.block_on(sacmrl_runtime::bind("127.0.0.1:0"))?;
    rt.spawn(
        tonic::transport::Server::builder()
            .add_service(
                LearnerServer::new(server)
                    .max_decoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES),
            )
            .serve_with_incoming(
                tonic::transport::server::TcpIncoming::from(listener).with_nodelay(Some(true)),
            ),
    );
    let total = stream.len() * repeats;
    let (bytes, secs) = rt.block_on(async {
        let mut client = v1::learner_client::LearnerClient::new(sacmrl_runtime::channel(
            &addr.to_string(),
            // The in-process bench server on loopback measures the transport itself.
            &sacmrl_runtime::security::ClientSecurity::insecure(),
        )?)
        .max_encoding_message_size(sacmrl_proto::MAX_MESSAGE_BYTES);
        let mut bytes = 0;
        let started = Instant::now();
        for _ in 0..repeats {
            for m in stream {
                let msgs = sacmrl_proto::messages_of(m, "bench", sacmrl_runtime::net::unix_ns());
                bytes += msgs.iter().map(|x| x.encoded_len()).sum::<usize>();
                client.push_trajectories(tokio_stream::iter(msgs)).await?;
            }
        }
        anyhow::Ok((bytes, started.elapsed().as_secs_f64()))
    })?;
    let r = recv.lock().expect("recv lock");
    Ok(figures("grpc", total, bytes, secs, &r))
}

/// `sacmrl bench transport`.
pub fn transport(config: &Path, meta_rollouts: usize, repeats: usize, json: bool) -> Result<()> {
    let cfg = sacmrl_config::TrainConfig::load(config)?;
    let stream = chunk_stream(&cfg, meta_rollouts)?;
    let expect = sacmrl_learner_svc::expectations(&cfg)?;
    let shm = bench_shm(&stream, repeats, &expect)?;
    let grpc = bench_grpc(&stream, repeats, &expect)?;
    if json {
        println!(
            "{}",
            serde_json::to_string(&serde_json::json!({ "shm": shm, "grpc": grpc }))?
        );
    } else {
        for f in [&shm, &grpc] {
            println!(
                "{:>4}: {} meta-rollouts ({} chunks, {:.1} MB) in {:.2} s: {:.0} MB/s, {:.0} chunks/s, latency p50 {:.2} ms p99 {:.2} ms, receiver {:.1} µs/chunk",
                f.transport,
                f.meta_rollouts,
                f.chunks,
                f.megabytes,
                f.seconds,
                f.mb_per_sec,
                f.chunks_per_sec,
                f.latency_p50_ms,
                f.latency_p99_ms,
                f.receiver_us_per_chunk
            );
        }
    }
    Ok(())
}

#[derive(Debug, Serialize)]
struct ClusterFigures {
    workers: usize,
    transport: String,
    seconds: f64,
    /// Vessel-steps in the meta-rollouts the learner took, per second.
    vessel_steps_per_sec: f64,
    meta_rollouts_per_sec: f64,
    updates_per_sec: f64,
    /// Shares of the learner's wall time in updates and waiting for batches.
    learner_update_share: f64,
    learner_wait_share: f64,
    /// Admission gate (decode + checks) per meta-rollout.
    admit_us_per_meta_rollout: f64,
    stale_dropped: u64,
}

/// `sacmrl bench cluster`: a real local training for a while; figures from the learner.
pub fn cluster(
    config: &Path,
    workers: usize,
    transport: &str,
    warmup_s: f64,
    seconds: f64,
    json: bool,
) -> Result<()> {
    let out: PathBuf = std::env::temp_dir().join(format!(
        "sacmrl-bench-cluster-{}-{}",
        std::process::id(),
        sacmrl_runtime::net::unix_ms()
    ));
    let exe = std::env::current_exe()?;
    let mut sup = Command::new(&exe)
        .args(["train", "--no-eval", "--updates", "1000000"])
        .arg("--config")
        .arg(config)
        .arg("--out")
        .arg(&out)
        .args(["--workers", &workers.to_string(), "--transport", transport])
        .args([
            "--scheduler-listen",
            "127.0.0.1:0",
            "--learner-listen",
            "127.0.0.1:0",
        ])
        .args(["--control-listen", "127.0.0.1:0"])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()?;
    let result = (|| -> Result<ClusterFigures> {
        let start = Instant::now();
        let info: crate::cluster::ClusterFile = loop {
            if let Ok(t) = std::fs::read_to_string(out.join("cluster.json"))
                && let Ok(c) = serde_json::from_str(&t)
            {
                break c;
            }
            if start.elapsed() > Duration::from_secs(120) {
                bail!(
                    "the cluster did not start; logs in {}",
                    out.join("logs").display()
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        };
        let rt = tokio::runtime::Builder::new_current_thread()
            .enable_all()
            .build()?;
        let _enter = rt.enter();
        let mut c = v1::learner_client::LearnerClient::new(sacmrl_runtime::channel(
            &info.learner_addr,
            &info.client_security()?,
        )?);
        let mut status = || -> Result<v1::TrainingStatus> {
            Ok(rt
                .block_on(c.get_status(v1::GetStatusRequest {}))?
                .into_inner())
        };
        // Warm up until every worker is connected and updates run.
        let w0 = Instant::now();
        loop {
            let s = status();
            if let Ok(s) = &s
                && s.workers as usize == workers
                && s.updates >= 1
                && w0.elapsed().as_secs_f64() >= warmup_s
            {
                break;
            }
            if w0.elapsed() > Duration::from_secs(300) {
                bail!("the cluster did not warm up");
            }
            std::thread::sleep(Duration::from_millis(200));
        }
        let a = status()?;
        let t0 = Instant::now();
        std::thread::sleep(Duration::from_secs_f64(seconds));
        let b = status()?;
        let dt = t0.elapsed().as_secs_f64();
        let learner_time =
            (b.update_seconds - a.update_seconds) + (b.wait_seconds - a.wait_seconds);
        Ok(ClusterFigures {
            workers,
            transport: transport.into(),
            seconds: dt,
            vessel_steps_per_sec: (b.vessel_steps - a.vessel_steps) as f64 / dt,
            meta_rollouts_per_sec: (b.meta_rollouts_ingested - a.meta_rollouts_ingested) as f64
                / dt,
            updates_per_sec: (b.updates - a.updates) as f64 / dt,
            learner_update_share: (b.update_seconds - a.update_seconds) / learner_time.max(1e-9),
            learner_wait_share: (b.wait_seconds - a.wait_seconds) / learner_time.max(1e-9),
            admit_us_per_meta_rollout: 1e6 * (b.admit_seconds - a.admit_seconds)
                / (b.meta_rollouts_ingested - a.meta_rollouts_ingested).max(1) as f64,
            stale_dropped: b.stale_dropped - a.stale_dropped,
        })
    })();
    let _ = nix::sys::signal::kill(
        nix::unistd::Pid::from_raw(sup.id() as i32),
        nix::sys::signal::Signal::SIGTERM,
    );
    let _ = sup.wait();
    let _ = std::fs::remove_dir_all(&out);
    let f = result?;
    if json {
        println!("{}", serde_json::to_string(&f)?);
    } else {
        println!(
            "{} worker(s) over {}: {:.0} vessel-steps/s consumed by the learner, {:.1} meta-rollouts/s, {:.2} updates/s; learner time {:.0}% updating, {:.0}% waiting; gate {:.0} µs per meta-rollout; {} stale dropped",
            f.workers,
            f.transport,
            f.vessel_steps_per_sec,
            f.meta_rollouts_per_sec,
            f.updates_per_sec,
            100.0 * f.learner_update_share,
            100.0 * f.learner_wait_share,
            f.admit_us_per_meta_rollout,
            f.stale_dropped
        );
    }
    Ok(())
}

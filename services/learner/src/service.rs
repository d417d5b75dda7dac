//! The `sacmrl.v1.Learner` gRPC API.

use std::pin::Pin;
use std::sync::Arc;

use prost::Message as _;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tokio_stream::Stream;
use tonic::{Request, Response, Status, Streaming};

use sacmrl_infer::{StepInputs, StepOutputs, greedy_action, sample_action};
use sacmrl_proto::v1;
use sacmrl_proto::v1::learner_server::Learner as LearnerApi;
use sacmrl_proto::v1::trajectory_message::Kind;
use sacmrl_runtime::security::{Caller, check_worker_claim};

use crate::state::{Shared, Transport};

/// Most slots (environments × vessels) one `Act` call may ask for; `n_vessels` is also at
/// most the run's vessel slots.
pub const MAX_ACT_SLOTS: usize = 8192;

/// The gRPC service over the shared learner state.
#[derive(Debug, Clone)]
pub struct LearnerService {
    pub shared: Arc<Shared>,
    /// Permits of the `Act` calls computing now (`--max-concurrent-acts`).
    pub act_permits: Arc<tokio::sync::Semaphore>,
    max_acts: usize,
    /// The process's shutdown: open `WatchPolicy` streams end with it, so that they do not
    /// hold the server's graceful shutdown (and the final checkpoint) open.
    shutdown: sacmrl_runtime::Shutdown,
}

impl LearnerService {
    /// The service of `shared`, computing at most `max_acts` Act calls at once; its policy
    /// watches end when `shutdown` fires.
    pub fn new(shared: Arc<Shared>, max_acts: usize, shutdown: sacmrl_runtime::Shutdown) -> Self {
        let max_acts = max_acts.max(1);
        Self {
            shared,
            act_permits: Arc::new(tokio::sync::Semaphore::new(max_acts)),
            max_acts,
            shutdown,
        }
    }
}

type SnapshotStream = Pin<Box<dyn Stream<Item = Result<v1::PolicySnapshot, Status>> + Send>>;

#[tonic::async_trait]
impl LearnerApi for LearnerService {
    async fn push_trajectories(
        &self,
        request: Request<Streaming<v1::TrajectoryMessage>>,
    ) -> Result<Response<v1::PushReply>, Status> {
        let shared = &self.shared;
        // A bounded number of streams is read at once; more are refused at once (workers
        // retry RESOURCE_EXHAUSTED with backoff) instead of queueing memory.
        let Ok(_permit) = shared.push_streams.clone().try_acquire_owned() else {
            shared.count_rejected("busy");
            return Err(Status::resource_exhausted(format!(
                "{} PushTrajectories streams are being read, the learner's limit: retry later",
                shared.settings.max_push_streams
            )));
        };
        let caller = Caller::of(&request);
        let mut stream = request.into_inner();
        let mut header: Option<v1::MetaRolloutHeader> = None;
        let mut chunks = Vec::new();
        let mut bytes = 0usize;
        let stream_deadline = tokio::time::Instant::now() + shared.settings.push_stream_timeout;
        loop {
            // A stalled stream is cancelled: by the idle limit between messages, and by the
            // limit on the whole stream.
            let next = tokio::time::Instant::now() + shared.settings.push_idle_timeout;
            let msg =
                match tokio::time::timeout_at(next.min(stream_deadline), stream.message()).await {
                    Ok(m) => m?,
                    Err(_) => {
                        shared.count_rejected("timeout");
                        return Err(Status::deadline_exceeded(format!(
                            "the PushTrajectories stream stalled: no message within {} ms, or the \
                         whole stream took over {} ms",
                            shared.settings.push_idle_timeout.as_millis(),
                            shared.settings.push_stream_timeout.as_millis()
                        )));
                    }
                };
            let Some(msg) = msg else { break };
            let len = msg.encoded_len();
            if len > shared.settings.max_message_bytes {
                shared.count_rejected("too_large");
                return Err(Status::resource_exhausted(format!(
                    "a trajectory message of {len} bytes is over the limit of {} bytes: send \
                     smaller chunks",
                    shared.settings.max_message_bytes
                )));
            }
            bytes += len;
            if bytes > shared.settings.max_rollout_bytes {
                shared.count_rejected("too_large");
                return Err(Status::resource_exhausted(format!(
                    "the meta-rollout is over {} bytes",
                    shared.settings.max_rollout_bytes
                )));
            }
            match (msg.kind, &header) {
                (Some(Kind::Header(h)), None) => {
                    if h.n_chunks as usize > shared.settings.expect.max_chunks {
                        shared.count_rejected("too_large");
                        return Err(Status::resource_exhausted(format!(
                            "n_chunks {} is over the limit of {}",
                            h.n_chunks, shared.settings.expect.max_chunks
                        )));
                    }
                    if let Err(status) = check_worker_claim(caller.as_ref(), &h.worker_id) {
                        shared.count_rejected("identity");
                        return Err(status);
                    }
                    header = Some(h);
                }
                (Some(Kind::Header(_)), Some(_)) => {
                    shared.count_rejected("inconsistent");
                    return Err(Status::invalid_argument(
                        "a second header in one PushTrajectories call: one meta-rollout per call",
                    ));
                }
                (Some(Kind::Chunk(_)), None) => {
                    shared.count_rejected("inconsistent");
                    return Err(Status::invalid_argument(
                        "a chunk before the header: the header comes first",
                    ));
                }
                (Some(Kind::Chunk(c)), Some(h)) => {
                    if chunks.len() >= h.n_chunks as usize {
                        shared.count_rejected("inconsistent");
                        return Err(Status::invalid_argument(format!(
                            "more chunks than the header's n_chunks {}",
                            h.n_chunks
                        )));
                    }
                    chunks.push(c);
                }
                (None, _) => {
                    shared.count_rejected("missing");
                    return Err(Status::invalid_argument("a TrajectoryMessage without kind"));
                }
            }
        }
        let Some(header) = header else {
            shared.count_rejected("missing");
            return Err(Status::invalid_argument(
                "no header: the call carried no meta-rollout",
            ));
        };
        let version = shared.admit(header, chunks, Transport::Grpc, bytes).await?;
        Ok(Response::new(v1::PushReply {
            policy_version: version,
            ingest_queue_depth: shared.queue_depth() as u32,
        }))
    }

    type WatchPolicyStream = SnapshotStream;

    async fn watch_policy(
        &self,
        request: Request<v1::WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        let caller = Caller::of(&request);
        let req = request.into_inner();
        if !req.worker_id.is_empty() {
            sacmrl_proto::limits::check_worker_id(&req.worker_id)
                .map_err(|e| Status::invalid_argument(e.to_string()))?;
            check_worker_claim(caller.as_ref(), &req.worker_id)?;
        }
        let after = req.after_version;
        let mut rx = self.shared.policy_tx.subscribe();
        let (tx, out) = tokio::sync::mpsc::channel(2);
        let shutdown = self.shutdown.clone();
        tokio::spawn(async move {
            let watch = async move {
                let mut last = after;
                loop {
                    let snap = rx.borrow_and_update().clone();
                    if snap.proto.policy_version != last {
                        last = snap.proto.policy_version;
                        if tx.send(Ok(snap.proto.clone())).await.is_err() {
                            return;
                        }
                    }
                    if rx.changed().await.is_err() {
                        return;
                    }
                }
            };
            // The stream ends (and its sender drops) when the learner shuts down.
            tokio::select! {
                () = watch => {}
                () = shutdown.wait() => {}
            }
        });
        Ok(Response::new(Box::pin(
            tokio_stream::wrappers::ReceiverStream::new(out),
        )))
    }

    async fn get_policy(
        &self,
        request: Request<v1::GetPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        let v = request.into_inner().policy_version;
        match self.shared.snapshot(v) {
            Some(s) => Ok(Response::new(s.proto.clone())),
            None => Err(Status::not_found(format!(
                "policy version {v} is not retained (newest: {})",
                self.shared.policy_version()
            ))),
        }
    }

    async fn act(
        &self,
        request: Request<v1::ActRequest>,
    ) -> Result<Response<v1::ActReply>, Status> {
        let req = request.into_inner();
        let shared = self.shared.clone();
        let Ok(permit) = self.act_permits.clone().try_acquire_owned() else {
            shared.count_rejected("busy");
            return Err(Status::resource_exhausted(format!(
                "{} Act calls are computing already (the limit); retry with backoff",
                self.max_acts
            )));
        };
        tokio::task::spawn_blocking(move || {
            let _permit = permit;
            act(&shared, req)
        })
        .await
        .map_err(|e| Status::internal(e.to_string()))?
        .map(Response::new)
    }

    async fn get_status(
        &self,
        _request: Request<v1::GetStatusRequest>,
    ) -> Result<Response<v1::TrainingStatus>, Status> {
        Ok(Response::new(self.shared.status()))
    }

    async fn heartbeat(
        &self,
        request: Request<v1::WorkerHeartbeat>,
    ) -> Result<Response<v1::HeartbeatReply>, Status> {
        let caller = Caller::of(&request);
        let hb = request.into_inner();
        sacmrl_proto::limits::check_worker_id(&hb.worker_id)
            .map_err(|e| Status::invalid_argument(e.to_string()))?;
        check_worker_claim(caller.as_ref(), &hb.worker_id)?;
        if !sacmrl_proto::limits::TRANSPORTS.contains(&hb.transport.as_str()) {
            return Err(Status::invalid_argument(format!(
                "transport `{}` is not one of {:?}",
                sacmrl_proto::limits::for_log(&hb.transport),
                sacmrl_proto::limits::TRANSPORTS
            )));
        }
        self.shared.heartbeat(&hb)?;
        Ok(Response::new(v1::HeartbeatReply {
            policy_version: self.shared.policy_version(),
        }))
    }
}

fn act(shared: &Shared, req: v1::ActRequest) -> Result<v1::ActReply, Status> {
    let snap = shared.snapshot(req.policy_version).ok_or_else(|| {
        Status::not_found(format!(
            "policy version {} is not retained (newest: {})",
            req.policy_version,
            shared.policy_version()
        ))
    })?;
    let cfg = snap.policy.config().clone();
    let (e, v) = (req.n_envs as usize, req.n_vessels as usize);
    if e == 0 || v == 0 {
        return Err(Status::invalid_argument("n_envs and n_vessels must be ≥ 1"));
    }
    let max_vessels = shared.settings.expect.n_vessels;
    if v > max_vessels {
        shared.count_rejected("out_of_range");
        return Err(Status::invalid_argument(format!(
            "n_vessels {v} is over the run's {max_vessels} vessel slots"
        )));
    }
    if e.saturating_mul(v) > MAX_ACT_SLOTS {
        shared.count_rejected("too_large");
        return Err(Status::resource_exhausted(format!(
            "{} slots is over the limit of {MAX_ACT_SLOTS} per Act call",
            e * v
        )));
    }
    let bad = |err: sacmrl_proto::WireError| {
        shared.count_rejected(err.reason());
        err.to_status()
    };
    // The same plausible ranges and exact rules as a pushed chunk's inputs
    // (`sacmrl_proto::limits`): the network's arithmetic stays finite for every accepted input.
    use sacmrl_proto::limits::{MAX_ABS_HIDDEN, MAX_ABS_OBS, MAX_ABS_STEP_REWARD};
    let within = |x: &[f32], field: &str, limit: f32| -> Result<(), Status> {
        match x.iter().position(|a| a.abs() > limit) {
            None => Ok(()),
            Some(i) => {
                shared.count_rejected("out_of_range");
                Err(Status::invalid_argument(format!(
                    "{field}: value {} at flat index {i} is outside the plausible range \
                     [-{limit}, {limit}]",
                    x[i]
                )))
            }
        }
    };
    let mask = |x: &[f32], field: &str| -> Result<(), Status> {
        match x.iter().position(|&a| a != 0.0 && a != 1.0) {
            None => Ok(()),
            Some(i) => {
                shared.count_rejected("out_of_range");
                Err(Status::invalid_argument(format!(
                    "{field}: value {} at flat index {i} is not 0 or 1",
                    x[i]
                )))
            }
        }
    };
    let obs = sacmrl_proto::read_f32(req.obs.as_ref(), "obs", &[e, v, cfg.obs_dim]).map_err(bad)?;
    within(&obs, "obs", MAX_ABS_OBS)?;
    let prev_action =
        sacmrl_proto::read_i64(req.prev_action.as_ref(), "prev_action", &[e, v]).map_err(bad)?;
    if let Some(a) = prev_action
        .iter()
        .find(|&&a| !(-1..cfg.n_actions as i64).contains(&a))
    {
        shared.count_rejected("out_of_range");
        return Err(Status::invalid_argument(format!(
            "prev_action {a} is outside -1..{}",
            cfg.n_actions
        )));
    }
    let prev_reward =
        sacmrl_proto::read_f32(req.prev_reward.as_ref(), "prev_reward", &[e, v]).map_err(bad)?;
    within(&prev_reward, "prev_reward", MAX_ABS_STEP_REWARD)?;
    let prev_done =
        sacmrl_proto::read_f32(req.prev_done.as_ref(), "prev_done", &[e, v]).map_err(bad)?;
    mask(&prev_done, "prev_done")?;
    let comm_mask = match &req.comm_mask {
        None => vec![0.0; e * v * v],
        Some(t) => sacmrl_proto::read_f32(Some(t), "comm_mask", &[e, v, v]).map_err(bad)?,
    };
    mask(&comm_mask, "comm_mask")?;
    let h = match &req.h {
        None => vec![0.0; e * v * cfg.gru_hidden],
        Some(t) => sacmrl_proto::read_f32(Some(t), "h", &[e, v, cfg.gru_hidden]).map_err(bad)?,
    };
    within(&h, "h", MAX_ABS_HIDDEN)?;
    let inputs = StepInputs {
        n_envs: e,
        n_vessels: v,
        obs: &obs,
        prev_action: &prev_action,
        prev_reward: &prev_reward,
        prev_done: &prev_done,
        comm_mask: &comm_mask,
    };
    let mut out = StepOutputs::new();
    snap.policy
        .forward_step(&inputs, &h, &mut out)
        .map_err(|err| Status::invalid_argument(err.to_string()))?;
    let mut rng = ChaCha8Rng::seed_from_u64(req.seed);
    let n = cfg.n_actions;
    let mut action = Vec::with_capacity(e * v);
    let mut log_prob = Vec::with_capacity(e * v);
    for slot in 0..e * v {
        let logits = &out.logits()[slot * n..(slot + 1) * n];
        let (a, lp) = if req.greedy {
            greedy_action(logits)
        } else {
            sample_action(logits, &mut rng)
        };
        action.push(a as i64);
        log_prob.push(lp);
    }
    Ok(v1::ActReply {
        policy_version: snap.proto.policy_version,
        action: Some(sacmrl_proto::i64_tensor(&[e, v], &action)),
        log_prob: Some(sacmrl_proto::f32_tensor(&[e, v], &log_prob)),
        value: Some(sacmrl_proto::f32_tensor(&[e, v], out.value())),
        logits: Some(sacmrl_proto::f32_tensor(&[e, v, n], out.logits())),
        h_next: Some(sacmrl_proto::f32_tensor(
            &[e, v, cfg.gru_hidden],
            out.h_next(),
        )),
    })
}

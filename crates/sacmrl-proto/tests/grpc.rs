//! The generated tonic code end to end on 127.0.0.1: a worker pushes a real meta-rollout as a
//! `PushTrajectories` stream, the learner side gates it with `meta_rollout_from_proto`, and a
//! rejection reaches the client as its gRPC status. Also checks the embedded descriptor set.

mod common;

use std::sync::Mutex;

use prost::Message;
use tokio::net::TcpListener;
use tokio_stream::wrappers::TcpListenerStream;
use tonic::{Request, Response, Status, Streaming};

use sacmrl_proto::net::{endpoint_uri, reflection_service};
use sacmrl_proto::v1::learner_client::LearnerClient;
use sacmrl_proto::v1::learner_server::{Learner, LearnerServer};
use sacmrl_proto::v1::trajectory_message::Kind;
use sacmrl_proto::{
    Expect, FILE_DESCRIPTOR_SET, MAX_MESSAGE_BYTES, messages_of, meta_rollout_from_proto, v1,
};
use sacmrl_rollout::MetaRollout;

/// A learner that only ingests: it gates each pushed meta-rollout and keeps what passed.
struct Ingest {
    expect: Expect,
    received: Mutex<Vec<MetaRollout>>,
}

#[tonic::async_trait]
impl Learner for Ingest {
    async fn push_trajectories(
        &self,
        request: Request<Streaming<v1::TrajectoryMessage>>,
    ) -> Result<Response<v1::PushReply>, Status> {
        let mut stream = request.into_inner();
        let header = match stream.message().await?.and_then(|m| m.kind) {
            Some(Kind::Header(h)) => h,
            _ => {
                return Err(Status::invalid_argument(
                    "the first message is not a header",
                ));
            }
        };
        let mut chunks = Vec::new();
        while let Some(m) = stream.message().await? {
            match m.kind {
                Some(Kind::Chunk(c)) => chunks.push(c),
                _ => return Err(Status::invalid_argument("a second header")),
            }
        }
        let got =
            meta_rollout_from_proto(header, chunks, &self.expect).map_err(|e| e.to_status())?;
        let version = got.rollout.newest_policy_version;
        self.received.lock().unwrap().push(got.rollout);
        Ok(Response::new(v1::PushReply {
            policy_version: version,
            ingest_queue_depth: 1,
        }))
    }

    type WatchPolicyStream = tokio_stream::Empty<Result<v1::PolicySnapshot, Status>>;

    async fn watch_policy(
        &self,
        _: Request<v1::WatchPolicyRequest>,
    ) -> Result<Response<Self::WatchPolicyStream>, Status> {
        Err(Status::unimplemented("watch_policy"))
    }

    async fn get_policy(
        &self,
        _: Request<v1::GetPolicyRequest>,
    ) -> Result<Response<v1::PolicySnapshot>, Status> {
        Err(Status::unimplemented("get_policy"))
    }

    async fn act(&self, _: Request<v1::ActRequest>) -> Result<Response<v1::ActReply>, Status> {
        Err(Status::unimplemented("act"))
    }

    async fn get_status(
        &self,
        _: Request<v1::GetStatusRequest>,
    ) -> Result<Response<v1::TrainingStatus>, Status> {
        Err(Status::unimplemented("get_status"))
    }

    async fn heartbeat(
        &self,
        _: Request<v1::WorkerHeartbeat>,
    ) -> Result<Response<v1::HeartbeatReply>, Status> {
        Err(Status::unimplemented("heartbeat"))
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn push_trajectories_over_loopback() {
    let fx = tokio::task::spawn_blocking(|| common::run_worker(2))
        .await
        .unwrap();
    let ingest = std::sync::Arc::new(Ingest {
        expect: fx.expect.clone(),
        received: Mutex::new(Vec::new()),
    });

    let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
    let service = LearnerServer::from_arc(ingest.clone())
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);
    let server = tokio::spawn(
        tonic::transport::Server::builder()
            .add_service(service)
            .add_service(reflection_service())
            .serve_with_incoming_shutdown(TcpListenerStream::new(listener), async {
                let _ = stop_rx.await;
            }),
    );

    let mut client = LearnerClient::connect(endpoint_uri(&addr.to_string()))
        .await
        .unwrap()
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES);

    for m in &fx.rollouts {
        let reply = client
            .push_trajectories(tokio_stream::iter(messages_of(m, "w1", 7)))
            .await
            .unwrap()
            .into_inner();
        assert_eq!(reply.policy_version, m.newest_policy_version);
    }
    {
        let received = ingest.received.lock().unwrap();
        assert_eq!(received.len(), fx.rollouts.len());
        for (got, sent) in received.iter().zip(&fx.rollouts) {
            assert_eq!(*got, common::without_env_index(sent));
        }
    }

    // A meta-rollout missing its last chunk: the gate's status reaches the client.
    let mut messages = messages_of(&fx.rollouts[0], "w1", 7);
    messages.pop();
    let status = client
        .push_trajectories(tokio_stream::iter(messages))
        .await
        .unwrap_err();
    assert_eq!(status.code(), tonic::Code::InvalidArgument);
    assert!(
        status.message().contains("n_chunks"),
        "{}",
        status.message()
    );
    assert_eq!(ingest.received.lock().unwrap().len(), fx.rollouts.len());

    let _ = stop_tx.send(());
    server.await.unwrap().unwrap();
}

// A minimal reading of google.protobuf.FileDescriptorSet: file names, packages, services.
#[derive(Clone, PartialEq, Message)]
struct Fds {
    #[prost(message, repeated, tag = "1")]
    file: Vec<Fdp>,
}

#[derive(Clone, PartialEq, Message)]
struct Fdp {
    #[prost(string, optional, tag = "1")]
    name: Option<String>,
    #[prost(string, optional, tag = "2")]
    package: Option<String>,
    #[prost(message, repeated, tag = "6")]
    service: Vec<Sdp>,
}

#[derive(Clone, PartialEq, Message)]
struct Sdp {
    #[prost(string, optional, tag = "1")]
    name: Option<String>,
}

#[test]
fn descriptor_set_describes_the_three_services() {
    let fds = Fds::decode(FILE_DESCRIPTOR_SET).unwrap();
    let file = fds
        .file
        .iter()
        .find(|f| f.name.as_deref() == Some("sacmrl/v1/sacmrl.proto"))
        .expect("sacmrl/v1/sacmrl.proto is in the set");
    assert_eq!(file.package.as_deref(), Some("sacmrl.v1"));
    let services: Vec<_> = file.service.iter().filter_map(|s| s.name.clone()).collect();
    assert_eq!(services, ["Scheduler", "Learner", "Control"]);
}

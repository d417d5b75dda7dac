//! Authentication and TLS against real processes on loopback: a local `sacmrl train` (its
//! scheduler, learner and Control server, with the TLS material and tokens it generated for
//! the run), every RPC of `proto/sacmrl/v1/sacmrl.proto` called without a token, with a bad
//! token, with the worker token and with the admin token; plaintext and wrong-CA clients;
//! `--insecure` refused off loopback; the run's secret files private.

mod common;

use std::os::unix::fs::PermissionsExt as _;
use std::path::Path;
use std::time::Duration;

use common::*;
use sacmrl_runtime::security::{Access, ClientSecurity, access_of};

const T: Duration = Duration::from_secs(180);

/// Every RPC of the proto as (full method path, service name), from the compiled proto, so
/// that an RPC added there is called here (and needs an entry in the role table).
fn proto_rpcs() -> Vec<(String, String)> {
    sacmrl_proto::rpc_methods()
        .into_iter()
        .map(|m| (m.path, m.service))
        .collect()
}

/// Calls `path` on `addr` with an empty request message (a stream of none for streaming
/// RPCs) and `authorization` (if any); the status of the call's headers: `Ok(())` once the
/// server accepted the call, else its error status.
fn call(
    rt: &tokio::runtime::Runtime,
    addr: &str,
    security: &ClientSecurity,
    path: &str,
    authorization: Option<&str>,
) -> Result<(), tonic::Status> {
    rt.block_on(async {
        let channel = security.endpoint(addr).unwrap().connect_lazy();
        let mut grpc = tonic::client::Grpc::new(channel);
        grpc.ready()
            .await
            .map_err(|e| tonic::Status::unavailable(e.to_string()))?;
        let mut req = tonic::Request::new(tokio_stream::iter(vec![()]));
        if let Some(a) = authorization {
            req.metadata_mut()
                .insert("authorization", a.parse().unwrap());
        }
        let codec = tonic_prost::ProstCodec::<(), ()>::default();
        let path = tonic::codegen::http::uri::PathAndQuery::try_from(path).unwrap();
        match tokio::time::timeout(Duration::from_secs(10), grpc.streaming(req, path, codec)).await
        {
            Ok(r) => r.map(|_| ()),
            Err(_) => Err(tonic::Status::deadline_exceeded("no answer in 10 s")),
        }
    })
}

fn mode(p: &Path) -> u32 {
    std::fs::metadata(p)
        .unwrap_or_else(|e| panic!("{}: {e}", p.display()))
        .permissions()
        .mode()
        & 0o777
}

#[test]
fn every_rpc_refuses_missing_bad_and_underprivileged_tokens() {
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("run");
    let mut sup = spawn(
        d,
        "supervisor",
        &[
            "train",
            "--config",
            &fixture("cluster.toml").display().to_string(),
            "--out",
            &out.display().to_string(),
            "--updates",
            "100000",
            "--workers",
            "1",
            "--no-eval",
            "--scheduler-listen",
            "127.0.0.1:0",
            "--learner-listen",
            "127.0.0.1:0",
            "--control-listen",
            "127.0.0.1:0",
            "--scheduler-metrics-listen",
            "off",
            "--learner-metrics-listen",
            "off",
        ]
        .map(String::from),
    );
    let cluster: serde_json::Value = wait_for("cluster.json", T, || {
        let t = std::fs::read_to_string(out.join("cluster.json")).ok()?;
        serde_json::from_str(&t).ok()
    });
    let addr_of = |service: &str| -> String {
        let key = match service {
            "Scheduler" => "scheduler_addr",
            "Learner" => "learner_addr",
            "Control" => "control_addr",
            other => panic!("a test server for service {other} is missing here"),
        };
        cluster[key].as_str().unwrap().to_string()
    };
    let secrets = out.join("secrets");
    let read = |f: &str| std::fs::read_to_string(secrets.join(f)).unwrap();
    let worker = format!("Bearer {}", read("worker.token").trim());
    let admin = format!("Bearer {}", read("admin.token").trim());
    let tls = ClientSecurity::new(Some(read("ca.pem").into_bytes()), None, None).unwrap();
    let rt = rt();
    let _enter = rt.enter();

    // Everything the run wrote that names or holds a secret is private.
    assert_eq!(mode(&secrets), 0o700);
    for f in [
        "ca.pem",
        "server.pem",
        "server.key",
        "worker.token",
        "admin.token",
    ] {
        assert_eq!(mode(&secrets.join(f)), 0o600, "{f}");
    }
    assert_eq!(mode(&out.join("cluster.json")), 0o600);
    let run_id = cluster["run_id"].as_str().unwrap();
    assert_eq!(
        mode(&d.join("sacmrl").join(format!("{run_id}.json"))),
        0o600,
        "the discovery file"
    );
    assert!(
        !sup.log_text().contains(read("worker.token").trim()),
        "a token reached the log"
    );

    // Wait until the learner answers the worker token (it is up and training).
    wait_for("the learner to answer", T, || {
        call(
            &rt,
            &addr_of("Learner"),
            &tls,
            "/sacmrl.v1.Learner/GetStatus",
            Some(&worker),
        )
        .ok()
    });

    let rpcs = proto_rpcs();
    assert_eq!(rpcs.len(), 14, "{rpcs:?}");
    let code = |r: Result<(), tonic::Status>| r.err().map(|s| s.code());
    let mut admin_only = 0;
    for (path, service) in &rpcs {
        let addr = addr_of(service);
        let access = access_of(path);
        assert_ne!(access, Access::Open, "{path} must need a token");
        assert_eq!(
            code(call(&rt, &addr, &tls, path, None)),
            Some(tonic::Code::Unauthenticated),
            "{path} without a token"
        );
        let bads: Vec<String> = vec![
            "Bearer not-a-token-of-this-run".into(),
            "Bearer ".into(),
            "Basic dXNlcjpwYXNz".into(),
            // The worker token with its last digit changed.
            format!(
                "{}{}",
                &worker[..worker.len() - 1],
                if worker.ends_with('0') { '1' } else { '0' }
            ),
            format!("{worker}x"),
            // The admin token's digits under the worker's scheme twice.
            format!("Bearer Bearer {}", read("admin.token").trim()),
        ];
        for bad in &bads {
            assert_eq!(
                code(call(&rt, &addr, &tls, path, Some(bad.as_str()))),
                Some(tonic::Code::Unauthenticated),
                "{path} with `{bad}`"
            );
        }
        let with_worker = code(call(&rt, &addr, &tls, path, Some(&worker)));
        if access == Access::Admin {
            admin_only += 1;
            assert_eq!(
                with_worker,
                Some(tonic::Code::PermissionDenied),
                "{path} with the worker token"
            );
        } else {
            assert!(
                !matches!(
                    with_worker,
                    Some(tonic::Code::Unauthenticated | tonic::Code::PermissionDenied)
                ),
                "{path} with the worker token: {with_worker:?}"
            );
        }
    }
    assert!(
        admin_only >= 2,
        "Control.Scale and Control.GetCluster are admin RPCs"
    );
    // The admin token may call everything (Scale last: an empty request scales to 0 workers).
    let mut by_admin: Vec<&(String, String)> = rpcs.iter().collect();
    by_admin.sort_by_key(|(p, _)| p.ends_with("/Scale"));
    for (path, service) in by_admin {
        let c = code(call(&rt, &addr_of(service), &tls, path, Some(&admin)));
        assert!(
            !matches!(
                c,
                Some(tonic::Code::Unauthenticated | tonic::Code::PermissionDenied)
            ),
            "{path} with the admin token: {c:?}"
        );
    }

    // Health stays open (probes carry no credentials); reflection needs a token.
    let laddr = addr_of("Learner");
    assert_eq!(
        code(call(
            &rt,
            &laddr,
            &tls,
            "/grpc.health.v1.Health/Check",
            None
        )),
        None
    );
    let reflection = "/grpc.reflection.v1.ServerReflection/ServerReflectionInfo";
    assert_eq!(
        code(call(&rt, &laddr, &tls, reflection, None)),
        Some(tonic::Code::Unauthenticated)
    );
    assert_eq!(
        code(call(&rt, &laddr, &tls, reflection, Some(&worker))),
        None
    );

    // Plaintext, and TLS with another CA (this test binary's), get nowhere.
    let plain = code(call(
        &rt,
        &laddr,
        &ClientSecurity::insecure(),
        "/sacmrl.v1.Learner/GetStatus",
        Some(&worker),
    ));
    assert!(plain.is_some(), "a plaintext call was answered");
    let other_ca = code(call(
        &rt,
        &laddr,
        &client_security(sacmrl_runtime::security::Role::Worker),
        "/sacmrl.v1.Learner/GetStatus",
        Some(&worker),
    ));
    assert!(
        other_ca.is_some(),
        "a server certificate of another CA was accepted"
    );

    // `sacmrl status` finds the run and its CA and admin token through the discovery file.
    let o = std::process::Command::new(bin())
        .args(["status", "--json"])
        .env("TMPDIR", d)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert!(sup.terminate(Duration::from_secs(60)), "{}", sup.log_text());
}

#[test]
fn servers_refuse_to_start_without_tls_or_insecure_off_loopback() {
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml").display().to_string();
    let state = d.join("state.json").display().to_string();
    let run = |args: &[&str]| {
        let mut c = std::process::Command::new(bin());
        c.args(args).env("TMPDIR", d);
        for (k, _) in std::env::vars() {
            if k.starts_with("SACMRL_") {
                c.env_remove(k);
            }
        }
        let o = c.output().unwrap();
        assert!(!o.status.success(), "{args:?} started");
        String::from_utf8_lossy(&o.stderr).into_owned()
    };
    let sched = |listen: &str, extra: &[&str]| {
        let mut a = vec![
            "scheduler",
            "--config",
            cfg.as_str(),
            "--state-file",
            state.as_str(),
            "--listen",
            listen,
            "--metrics-listen",
            "off",
        ];
        a.extend_from_slice(extra);
        run(&a)
    };
    let e = sched("127.0.0.1:0", &[]);
    assert!(e.contains("--tls-cert") && e.contains("--insecure"), "{e}");
    let e = sched("0.0.0.0:0", &["--insecure"]);
    assert!(e.contains("loopback"), "{e}");
    let e = run(&[
        "worker",
        "--scheduler",
        "10.1.2.3:50051",
        "--learner",
        "127.0.0.1:1",
        "--insecure",
    ]);
    assert!(e.contains("loopback"), "{e}");
    let e = run(&[
        "train",
        "--config",
        cfg.as_str(),
        "--out",
        d.join("run").display().to_string().as_str(),
        "--insecure",
        "--scheduler-listen",
        "0.0.0.0:0",
    ]);
    assert!(e.contains("loopback"), "{e}");
}

#[test]
fn worker_identities_bind_worker_ids_to_their_tokens() {
    use sacmrl_proto::v1;
    use sacmrl_runtime::security::{self as sec, Role};
    use tonic::Code;
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let names = ["alice".to_string(), "bob".to_string()];
    sec::generate_identities(d, &names).unwrap();
    let ids = d.join(sec::WORKER_IDENTITIES_FILE).display().to_string();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("identities");
    let extra = ["--worker-identities-file", ids.as_str()];
    let (_s, saddr) = start_scheduler_with_args(d, &cfg, 600_000, &run, &extra);
    let (_l, laddr) = start_learner_with_args(d, &cfg, &saddr, &run, &extra);
    let rt = rt();
    let _enter = rt.enter();
    let ca = std::fs::read(secrets().join(sec::CA_CERT_FILE)).unwrap();
    let security = |name: &str| {
        let token = std::fs::read_to_string(d.join(sec::identity_token_file(name))).unwrap();
        ClientSecurity::new(Some(ca.clone()), None, Some(token.trim())).unwrap()
    };
    let (alice, bob, shared) = (
        security("alice"),
        security("bob"),
        client_security(Role::Worker),
    );
    let sched =
        |s: &ClientSecurity| v1::scheduler_client::SchedulerClient::new(channel_with(&saddr, s));
    let learn =
        |s: &ClientSecurity| v1::learner_client::LearnerClient::new(channel_with(&laddr, s));
    let lease = |s: &ClientSecurity, id: &str| {
        rt.block_on(sched(s).lease(v1::LeaseRequest {
            worker_id: id.into(),
            max_tasks: 1,
        }))
        .map(|r| r.into_inner().tasks)
    };
    let code = |r: Result<Vec<v1::Task>, tonic::Status>| r.map(|_| ()).map_err(|s| s.code());
    let denied = Err(Code::PermissionDenied);

    // Each token leases only under its own ids; the shared token under none of them.
    let mine = lease(&alice, "alice/host-1").unwrap();
    assert_eq!(mine.len(), 1);
    let task = mine[0].task_id;
    assert_eq!(code(lease(&alice, "alice")), Ok(()));
    assert_eq!(code(lease(&alice, "bob/host-1")), denied);
    assert_eq!(code(lease(&alice, "host-1")), denied);
    assert_eq!(code(lease(&shared, "alice/host-1")), denied);
    assert_eq!(code(lease(&shared, "alice")), denied);
    assert_eq!(code(lease(&shared, "host-9")), Ok(()));
    let outstanding = scheduler_state(&rt, &saddr).unwrap().outstanding;

    // Another token cannot touch alice's lease, whichever id it claims.
    let report = |s: &ClientSecurity, id: &str| {
        rt.block_on(sched(s).report(v1::ReportRequest {
            task_id: task,
            meta_return: 0.0,
            worker_id: id.into(),
            policy_version: 0,
            episodes: vec![],
        }))
        .map(|_| ())
        .map_err(|s| s.code())
    };
    let abandon = |s: &ClientSecurity, id: &str| {
        rt.block_on(sched(s).abandon(v1::AbandonRequest {
            task_ids: vec![task],
            worker_id: id.into(),
        }))
        .map(|r| r.into_inner().released)
        .map_err(|s| s.code())
    };
    assert_eq!(report(&bob, "alice/host-1"), denied);
    assert_eq!(report(&shared, "alice/host-1"), denied);
    assert_eq!(report(&bob, "bob/host-1"), Err(Code::FailedPrecondition));
    assert_eq!(abandon(&bob, "alice/host-1"), Err(Code::PermissionDenied));
    assert_eq!(abandon(&bob, "bob/host-1"), Ok(0));
    assert_eq!(
        abandon(&shared, "alice/host-1"),
        Err(Code::PermissionDenied)
    );
    assert_eq!(
        scheduler_state(&rt, &saddr).unwrap().outstanding,
        outstanding,
        "alice's lease is still out"
    );

    // The learner: a push or a heartbeat under alice's ids from another token is refused
    // before anything is read past the header.
    let header = v1::TrajectoryMessage {
        kind: Some(v1::trajectory_message::Kind::Header(
            v1::MetaRolloutHeader {
                task_id: task,
                n_chunks: 1,
                worker_id: "alice/host-1".into(),
                ..Default::default()
            },
        )),
    };
    let pushed = rt.block_on(learn(&bob).push_trajectories(tokio_stream::iter(vec![header])));
    assert_eq!(pushed.unwrap_err().code(), Code::PermissionDenied);
    let heartbeat = |s: &ClientSecurity, id: &str| {
        rt.block_on(learn(s).heartbeat(v1::WorkerHeartbeat {
            worker_id: id.into(),
            transport: "grpc".into(),
            ..Default::default()
        }))
        .map(|_| ())
        .map_err(|s| s.code())
    };
    assert_eq!(heartbeat(&shared, "alice/host-1"), denied);
    assert_eq!(heartbeat(&bob, "alice/host-1"), denied);
    assert_eq!(heartbeat(&alice, "alice/host-1"), Ok(()));
    let st = status(&rt, &laddr).unwrap();
    assert_eq!(rejected(&st, "identity"), 1, "{:?}", st.rejected);

    // Alice herself: her lease is hers to give back.
    assert_eq!(abandon(&alice, "alice/host-1"), Ok(1));
}

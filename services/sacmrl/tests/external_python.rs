//! The external-simulator example (`examples/external_simulator/client.py`: Python, grpcio,
//! its own environment) against a real scheduler and learner of the `sacmrl` binary: its
//! meta-rollouts pass the learner's admission gate over gRPC and train the policy.
//!
//! Needs the project's `.venv` with the example's packages; `scripts/setup.sh` installs them.
//! Without them these tests fail (they are never skipped silently).

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::*;

const EXAMPLE: &str = "examples/external_simulator";

/// The venv's python, checked to have grpcio, grpcio-tools and numpy.
fn python() -> PathBuf {
    let py = repo_root().join(".venv/bin/python");
    match Command::new(&py)
        .args(["-c", "import grpc, grpc_tools, numpy"])
        .output()
    {
        Ok(o) if o.status.success() => py,
        Ok(o) => panic!(
            "{} lacks the external simulator's packages (grpcio, grpcio-tools, numpy): run \
             scripts/setup.sh\n{}",
            py.display(),
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!(
            "cannot run {} ({e}): run scripts/setup.sh to create the project's .venv",
            py.display()
        ),
    }
}

/// Runs `cmd` to its end with its output in files under `dir`: (exit 0, stdout, stderr).
/// Panics with what it printed if it is still running after `limit` (a hang guard, not a
/// speed check).
fn run_until(mut cmd: Command, dir: &Path, name: &str, limit: Duration) -> (bool, String, String) {
    let (out_path, err_path) = (
        dir.join(format!("{name}.stdout")),
        dir.join(format!("{name}.stderr")),
    );
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out_path).unwrap())
        .stderr(std::fs::File::create(&err_path).unwrap())
        .spawn()
        .unwrap();
    let read = |p: &Path| std::fs::read_to_string(p).unwrap_or_default();
    let start = Instant::now();
    loop {
        if let Some(status) = child.try_wait().unwrap() {
            return (status.success(), read(&out_path), read(&err_path));
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "{name} still ran after {limit:?}:\nstdout:\n{}\nstderr:\n{}",
                read(&out_path),
                read(&err_path)
            );
        }
        std::thread::sleep(Duration::from_millis(100));
    }
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn the_python_example_unit_tests_pass() {
    let o = Command::new(python())
        .args(["-m", "unittest", "discover", "-s", EXAMPLE])
        .current_dir(repo_root())
        .output()
        .unwrap();
    let (out, err) = text(&o);
    assert!(
        o.status.success(),
        "the example's unit tests failed ({}):\n{out}\n{err}",
        o.status
    );
    // unittest prints "Ran N tests" and "OK" on stderr.
    assert!(err.contains("OK"), "{err}");
}

#[test]
fn the_python_client_is_accepted_and_trains_the_policy() {
    let _g = serial();
    let py = python();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let cfg = fixture("cluster.toml");
    let run = unique_run_id("python");
    let (_s, saddr) = start_scheduler(d, &cfg, 120_000, &run);
    let (learner, laddr) = start_learner(d, &cfg, &saddr, &run, "127.0.0.1:0");

    let mut client = Command::new(&py);
    client
        .arg(repo_root().join(EXAMPLE).join("client.py"))
        .args(["--scheduler", &saddr, "--learner", &laddr])
        // TLS with the test CA and the worker token, as a remote simulator runs.
        .arg("--tls-ca")
        .arg(secrets().join(sacmrl_runtime::security::CA_CERT_FILE))
        .args(["--tls-domain", "localhost"])
        .env(
            "SACMRL_TOKEN_FILE",
            secrets().join(sacmrl_runtime::security::WORKER_TOKEN_FILE),
        )
        .args([
            "--meta-rollouts",
            "16",
            "--worker-id",
            "python-test",
            "--seed",
            "3",
        ])
        .current_dir(repo_root());
    let (ok, out, err) = run_until(client, d, "client", Duration::from_secs(900));
    assert!(
        ok,
        "client.py failed:\nstdout:\n{out}\nstderr:\n{err}\nlearner log:\n{}",
        learner.log_text()
    );
    // One line per meta-rollout, then the JSON summary.
    let lines: Vec<&str> = out.lines().collect();
    assert_eq!(lines.len(), 17, "{out}");
    assert!(
        lines[..16].iter().all(|l| l.starts_with("meta-rollout ")),
        "{out}"
    );
    let summary: serde_json::Value = serde_json::from_str(lines[16]).unwrap();
    assert_eq!(summary["meta_rollouts"], 16, "{summary}");
    assert_eq!(summary["pushed"], 16, "{summary}");
    let accepted = summary["accepted"].as_u64().unwrap();
    assert!(accepted >= 12, "{summary}");
    // K = 2 episodes per task (cluster.toml).
    assert_eq!(summary["episodes"], 32, "{summary}");

    let rt = rt();
    let _enter = rt.enter(); // the lazy gRPC channels of the helpers need a runtime context
    // cluster.toml updates every 4 meta-rollouts: 12 accepted make at least 3 updates.
    let st = wait_for(
        "the learner to ingest and train on the client's meta-rollouts",
        Duration::from_secs(180),
        || status(&rt, &laddr).filter(|s| s.meta_rollouts_by_grpc >= 12 && s.policy_version >= 2),
    );
    assert_eq!(st.meta_rollouts_by_grpc, accepted, "{st:?}");
    assert_eq!(st.meta_rollouts_by_shm, 0);
    assert_eq!(st.episodes, 2 * accepted, "{st:?}");
    assert!(
        st.agent_steps > 0 && st.vessel_steps > st.agent_steps,
        "{st:?}"
    );
    for reason in [
        "shape",
        "dtype",
        "non_finite",
        "inconsistent",
        "missing",
        "out_of_range",
        "unknown_task",
    ] {
        assert_eq!(
            rejected(&st, reason),
            0,
            "the learner rejected the client's data ({reason}): {:?}\n{out}",
            st.rejected
        );
    }
    // Every task the client ran was reported (accepted or dropped as stale alike).
    let sch = scheduler_state(&rt, &saddr).unwrap();
    assert_eq!((sch.completed, sch.outstanding), (16, 0), "{sch:?}");
}

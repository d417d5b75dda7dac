//! Cross-checks of what an operator deploys against the code it deploys: the Kubernetes
//! manifests (deploy/k8s), docker-compose.yml, the Dockerfiles and the Prometheus configs.
//!
//! Every container's arguments are parsed by the service's own clap definition, so a renamed or
//! removed flag fails here; listen ports are compared with the container ports, the Services,
//! the code's defaults and the Prometheus targets; every address a service dials must name a
//! Service (or compose service) on the right port; every config file a container reads must load
//! as a `TrainConfig` (unknown keys are rejected by the loader); every volume, ConfigMap and
//! build target that is referred to must exist. No cluster or Docker engine is needed.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use clap::Parser;
use sacmrl_config::TrainConfig;
use sacmrl_learner_svc::LearnerCli;
use sacmrl_rollout_worker::{TransportKind, WorkerCli};
use sacmrl_scheduler_svc::SchedulerCli;
use serde::Deserialize;
use serde_json::Value;

#[derive(Debug, Parser)]
struct SchedulerCmd {
    #[command(flatten)]
    args: SchedulerCli,
}

#[derive(Debug, Parser)]
struct LearnerCmd {
    #[command(flatten)]
    args: LearnerCli,
}

#[derive(Debug, Parser)]
struct WorkerCmd {
    #[command(flatten)]
    args: WorkerCli,
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn read(rel: &str) -> String {
    std::fs::read_to_string(repo().join(rel)).unwrap_or_else(|e| panic!("reading {rel}: {e}"))
}

/// Every YAML document of a file, as JSON values (null documents skipped).
fn yaml_docs(rel: &str) -> Vec<Value> {
    let text = read(rel);
    serde_yaml_ng::Deserializer::from_str(&text)
        .map(|d| Value::deserialize(d).unwrap_or_else(|e| panic!("{rel}: {e}")))
        .filter(|v| !v.is_null())
        .collect()
}

fn strings(v: &Value) -> Vec<String> {
    v.as_array()
        .unwrap_or_else(|| panic!("expected a list, got {v}"))
        .iter()
        .map(|a| {
            a.as_str()
                .unwrap_or_else(|| panic!("expected a string, got {a}"))
                .to_string()
        })
        .collect()
}

fn parse<C: Parser>(bin: &str, args: &[String]) -> C {
    C::try_parse_from(std::iter::once(bin.to_string()).chain(args.iter().cloned()))
        .unwrap_or_else(|e| panic!("{bin} {args:?} does not parse with the service's CLI: {e}"))
}

fn port_of(addr: &str) -> u16 {
    addr.rsplit(':')
        .next()
        .and_then(|p| p.parse().ok())
        .unwrap_or_else(|| panic!("no port in {addr:?}"))
}

/// `https://host:port` (or `http://`, for the Grafana datasource) -> (host, port).
fn host_port(url: &str) -> (String, u16) {
    let rest = url
        .strip_prefix("https://")
        .or_else(|| url.strip_prefix("http://"))
        .unwrap_or_else(|| panic!("{url:?} is not an http(s):// address"));
    let (host, port) = rest
        .rsplit_once(':')
        .unwrap_or_else(|| panic!("{url:?} has no port"));
    (host.to_string(), port.parse().unwrap())
}

/// A training config as a container sees it: `/etc/sacmrl/` is the image's copy of configs/
/// (deploy/docker/sacmrl.Dockerfile: `COPY configs /etc/sacmrl`).
fn load_config_text(text: &str, what: &str) -> TrainConfig {
    let dir = tempfile::tempdir().unwrap();
    let configs = repo().join("configs").canonicalize().unwrap();
    let text = text.replace("\"/etc/sacmrl/", &format!("\"{}/", configs.display()));
    let path = dir.path().join("config.toml");
    std::fs::write(&path, text).unwrap();
    TrainConfig::load(&path).unwrap_or_else(|e| panic!("{what} does not load: {e}"))
}

// ------------------------------------------------------------------------------------------
// Dockerfiles

/// Stages (`FROM x AS name`) and each stage's CMD (a JSON array), backslash continuations joined.
fn dockerfile_stages(rel: &str) -> BTreeMap<String, Option<Vec<String>>> {
    let text = read(rel).replace("\\\n", " ");
    let mut stages = BTreeMap::new();
    let mut current: Option<String> = None;
    for line in text.lines().map(str::trim) {
        let upper = line.to_ascii_uppercase();
        if upper.starts_with("FROM ") {
            let words: Vec<&str> = line.split_whitespace().collect();
            current = match words.as_slice() {
                [_, _, as_kw, name] if as_kw.eq_ignore_ascii_case("as") => Some(name.to_string()),
                _ => None,
            };
            if let Some(name) = &current {
                stages.insert(name.clone(), None);
            }
        } else if upper.starts_with("CMD ")
            && let Some(name) = &current
        {
            let json: Value = serde_json::from_str(line[4..].trim())
                .unwrap_or_else(|e| panic!("{rel}: CMD of {name} is not a JSON array: {e}"));
            stages.insert(name.clone(), Some(strings(&json)));
        }
    }
    stages
}

#[test]
fn dockerfile_defaults_parse_and_use_the_default_ports() {
    let stages = dockerfile_stages("deploy/docker/sacmrl.Dockerfile");
    for target in [
        "builder",
        "runtime",
        "scheduler",
        "learner",
        "rollout-worker",
    ] {
        assert!(stages.contains_key(target), "no stage {target}: {stages:?}");
    }
    let sched: SchedulerCmd = parse("sacmrl-scheduler", stages["scheduler"].as_ref().unwrap());
    assert_eq!(
        port_of(&sched.args.listen),
        port_of(sacmrl_runtime::net::DEFAULT_SCHEDULER_ADDR)
    );
    assert_eq!(
        port_of(sched.args.metrics_listen.as_deref().unwrap()),
        port_of(sacmrl_metrics::DEFAULT_SCHEDULER_METRICS_ADDR)
    );
    let learner: LearnerCmd = parse("sacmrl-learner", stages["learner"].as_ref().unwrap());
    assert_eq!(
        port_of(&learner.args.listen),
        port_of(sacmrl_runtime::net::DEFAULT_LEARNER_ADDR)
    );
    assert_eq!(
        port_of(learner.args.metrics_listen.as_deref().unwrap()),
        port_of(sacmrl_metrics::DEFAULT_LEARNER_METRICS_ADDR)
    );
    let worker: WorkerCmd = parse(
        "sacmrl-rollout-worker",
        stages["rollout-worker"].as_ref().unwrap(),
    );
    assert_eq!(
        port_of(worker.args.metrics_listen.as_deref().unwrap()),
        sacmrl_metrics::DEFAULT_WORKER_METRICS_PORT
    );
    // The images' default config is a file of configs/ and loads.
    for cfg in [&sched.args.config, &learner.args.config] {
        let rel = cfg
            .strip_prefix("/etc/sacmrl")
            .unwrap_or_else(|_| panic!("{} is not under /etc/sacmrl", cfg.display()));
        TrainConfig::load(&repo().join("configs").join(rel)).unwrap();
    }
    let text = read("deploy/docker/sacmrl.Dockerfile");
    assert!(
        text.contains("COPY configs /etc/sacmrl"),
        "the images must carry configs/ at /etc/sacmrl"
    );
    // The ARGs scripts/docker-base-images.sh reads to know what to create.
    for arg in ["ARG RUST_IMAGE=rust:", "ARG DEBIAN_IMAGE=debian:"] {
        assert!(text.contains(arg), "sacmrl.Dockerfile lacks {arg}");
    }
    // The rollout-worker and scheduler stages start from the plain runtime and copy nothing of
    // libtorch (their binaries link none: `cargo tree` in the build and `ldd` in the image).
    for stage in ["rollout-worker", "scheduler"] {
        assert!(text.contains(&format!("FROM runtime AS {stage}\n")));
        let body = text
            .split(&format!("AS {stage}\n"))
            .nth(1)
            .and_then(|s| s.split("\nFROM ").next())
            .unwrap();
        let instructions = body.lines().filter(|l| !l.trim_start().starts_with('#'));
        assert!(
            !instructions
                .into_iter()
                .any(|l| l.to_lowercase().contains("torch")),
            "the {stage} image must not carry libtorch"
        );
    }
    no_libtorch_check_reads_library_names(&text);
}

/// The build's "links no libtorch" check, run on `ldd` output: it must find a libtorch or c10
/// library, linked or missing, and must not take a load address for one (addresses are random
/// hex, and `0x00007f189dcc1000` contains "c10": that failed a CI build once).
fn no_libtorch_check_reads_library_names(dockerfile: &str) {
    let line = dockerfile
        .lines()
        .find(|l| l.contains("links libtorch"))
        .expect("sacmrl.Dockerfile has no no-libtorch check");
    let filter = line
        .split_once(r#"ldd "/out/bin/$bin" |"#)
        .and_then(|(_, rest)| rest.split_once("; then"))
        .map(|(filter, _)| filter.trim())
        .expect("the no-libtorch check is `if ldd \"/out/bin/$bin\" | FILTER; then`");
    let matches = |ldd_output: &str| {
        use std::io::Write;
        let mut child = std::process::Command::new("sh")
            .args(["-c", filter])
            .stdin(std::process::Stdio::piped())
            .stdout(std::process::Stdio::null())
            .spawn()
            .unwrap();
        child
            .stdin
            .take()
            .unwrap()
            .write_all(ldd_output.as_bytes())
            .unwrap();
        child.wait().unwrap().success()
    };
    let clean = "\tlinux-vdso.so.1 (0x00007ffd3c10e000)\n\
                 \tlibgcc_s.so.1 => /lib/x86_64-linux-gnu/libgcc_s.so.1 (0x00007f189dcc1000)\n\
                 \tlibc.so.6 => /lib/x86_64-linux-gnu/libc.so.6 (0x00007f189c100000)\n";
    assert!(
        !matches(clean),
        "the check takes a load address for libc10: {filter}"
    );
    for linked in [
        "\tlibtorch_cpu.so => /opt/libtorch/lib/libtorch_cpu.so (0x00007f0000000000)\n",
        "\tlibc10.so => not found\n",
    ] {
        assert!(
            matches(&format!("{clean}{linked}")),
            "the check misses {linked:?}"
        );
    }
}

// ------------------------------------------------------------------------------------------
// docker-compose.yml

/// `${VAR:-default}` and `${VAR}` replaced by the default (or nothing), as compose would with
/// an empty environment.
fn compose_defaults(s: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some(i) = rest.find("${") {
        out.push_str(&rest[..i]);
        let end = rest[i..].find('}').expect("unclosed ${") + i;
        let inner = &rest[i + 2..end];
        if let Some((_, default)) = inner.split_once(":-") {
            out.push_str(default);
        }
        rest = &rest[end + 1..];
    }
    out.push_str(rest);
    out
}

fn compose() -> Value {
    let docs = yaml_docs("docker-compose.yml");
    assert_eq!(docs.len(), 1);
    // Substitute on the text of every string, the way compose interpolates.
    fn subst(v: &Value) -> Value {
        match v {
            Value::String(s) => Value::String(compose_defaults(s)),
            Value::Array(a) => Value::Array(a.iter().map(subst).collect()),
            Value::Object(o) => {
                Value::Object(o.iter().map(|(k, v)| (k.clone(), subst(v))).collect())
            }
            other => other.clone(),
        }
    }
    subst(&docs[0])
}

/// `host_path:container_path[:ro]` or `volume:container_path` -> (source, target).
fn mounts(service: &Value) -> Vec<(String, String)> {
    service["volumes"]
        .as_array()
        .map(|vs| {
            vs.iter()
                .map(|v| {
                    let s = v.as_str().unwrap();
                    let mut parts = s.split(':');
                    (
                        parts.next().unwrap().to_string(),
                        parts.next().unwrap().to_string(),
                    )
                })
                .collect()
        })
        .unwrap_or_default()
}

#[test]
fn compose_file_matches_the_services() {
    let c = compose();
    let services = c["services"].as_object().expect("services");
    let names: BTreeSet<&str> = services.keys().map(String::as_str).collect();
    for want in [
        "scheduler",
        "learner",
        "rollout-worker",
        "prometheus",
        "grafana",
    ] {
        assert!(names.contains(want), "docker-compose.yml lacks {want}");
    }
    let volumes: BTreeSet<String> = c["volumes"]
        .as_object()
        .expect("top-level volumes")
        .keys()
        .cloned()
        .collect();
    // Build targets exist in the Dockerfile; named volumes are declared; bind mounts exist.
    for (name, svc) in services {
        if let Some(build) = svc.get("build") {
            let context = build["context"].as_str().unwrap();
            let dockerfile = build["dockerfile"].as_str().unwrap_or("Dockerfile");
            let rel = format!("{context}/{dockerfile}");
            assert!(repo().join(&rel).is_file(), "{name}: no {rel}");
            if let Some(target) = build["target"].as_str() {
                assert!(
                    dockerfile_stages(&rel).contains_key(target),
                    "{name}: no stage {target} in {rel}"
                );
            }
        }
        for (source, _) in mounts(svc) {
            if source.starts_with("./") {
                assert!(repo().join(&source).exists(), "{name}: {source} missing");
            } else {
                assert!(
                    volumes.contains(&source),
                    "{name}: volume {source} not declared"
                );
            }
        }
    }

    let command = |name: &str| strings(&services[name]["command"]);
    let sched: SchedulerCmd = parse("sacmrl-scheduler", &command("scheduler"));
    let learner: LearnerCmd = parse("sacmrl-learner", &command("learner"));
    let worker: WorkerCmd = parse("sacmrl-rollout-worker", &command("rollout-worker"));

    // TLS and tokens: every file a service's flags name is a compose secret the service has
    // (/run/secrets/<name>), from a file of `sacmrl secrets generate`; workers get only the CA
    // and the worker token.
    let top_secrets = c["secrets"].as_object().expect("top-level secrets");
    let secret_files = |name: &str, sec: &sacmrl_runtime::security::SecurityArgs| {
        assert!(!sec.insecure, "{name}: --insecure");
        let has: BTreeSet<String> = strings(&services[name]["secrets"]).into_iter().collect();
        let mut files = BTreeSet::new();
        for path in [
            &sec.tls_cert,
            &sec.tls_key,
            &sec.tls_ca,
            &sec.token_file,
            &sec.worker_token_file,
            &sec.admin_token_file,
        ]
        .into_iter()
        .flatten()
        {
            let secret = path
                .strip_prefix("/run/secrets")
                .unwrap_or_else(|_| panic!("{name}: {} is not a secret", path.display()))
                .to_string_lossy()
                .into_owned();
            assert!(has.contains(&secret), "{name} lacks secret {secret}");
            let file = top_secrets[&secret]["file"].as_str().unwrap();
            assert!(file.starts_with("./secrets/"), "{secret}: {file}");
            files.insert(file.rsplit('/').next().unwrap().to_string());
        }
        files
    };
    let set = |v: &[&str]| v.iter().map(|s| s.to_string()).collect::<BTreeSet<_>>();
    assert_eq!(
        secret_files("scheduler", &sched.args.security),
        set(&["admin.token", "server.key", "server.pem", "worker.token"])
    );
    assert_eq!(
        secret_files("learner", &learner.args.security),
        set(&[
            "admin.token",
            "ca.pem",
            "server.key",
            "server.pem",
            "worker.token"
        ])
    );
    assert_eq!(
        secret_files("rollout-worker", &worker.args.security),
        set(&["ca.pem", "worker.token"])
    );
    assert_eq!(
        strings(&services["rollout-worker"]["secrets"]).len(),
        2,
        "workers hold no other secret"
    );
    for addr in [
        &learner.args.scheduler,
        &worker.args.scheduler,
        &worker.args.learner,
    ] {
        assert!(addr.starts_with("https://"), "{addr}");
    }
    // The secrets never enter an image or the repository.
    assert!(read(".dockerignore").lines().any(|l| l.trim() == "secrets"));
    assert!(read(".gitignore").lines().any(|l| l.trim() == "/secrets"));

    // Configs come from ./configs mounted at /etc/sacmrl and load.
    for (name, cfg) in [
        ("scheduler", &sched.args.config),
        ("learner", &learner.args.config),
    ] {
        let m = mounts(&services[name]);
        assert!(
            m.iter()
                .any(|(s, t)| s == "./configs" && t == "/etc/sacmrl"),
            "{name}: ./configs not mounted at /etc/sacmrl"
        );
        let rel = cfg.strip_prefix("/etc/sacmrl").unwrap();
        TrainConfig::load(&repo().join("configs").join(rel))
            .unwrap_or_else(|e| panic!("{name}: {} does not load: {e}", cfg.display()));
    }
    // The learner's checkpoints and the scheduler's state live on named volumes.
    let on_volume = |name: &str, path: &Path| {
        mounts(&services[name])
            .iter()
            .any(|(s, t)| volumes.contains(s) && path.starts_with(t))
    };
    assert!(on_volume("learner", &learner.args.out));
    assert!(on_volume("scheduler", &sched.args.state_file));

    // Who dials whom: compose service names on the ports those services listen on.
    let sched_port = port_of(&sched.args.listen);
    let learner_port = port_of(&learner.args.listen);
    assert_eq!(
        host_port(&learner.args.scheduler),
        ("scheduler".into(), sched_port)
    );
    assert_eq!(
        host_port(&worker.args.scheduler),
        ("scheduler".into(), sched_port)
    );
    assert_eq!(
        host_port(&worker.args.learner),
        ("learner".into(), learner_port)
    );

    // The worker scales: no fixed name, no host port. Its default transport is shared memory,
    // which needs the learner's IPC namespace, enough /dev/shm and a common /tmp/iceoryx2.
    let w = &services["rollout-worker"];
    assert!(w.get("container_name").is_none() && w.get("ports").is_none());
    assert_eq!(worker.args.transport, TransportKind::Shm);
    assert!(
        learner.args.shm,
        "the learner must take shared-memory trajectories"
    );
    assert_eq!(w["ipc"], "service:learner");
    assert_eq!(services["learner"]["ipc"], "shareable");
    let shm = services["learner"]["shm_size"].as_str().unwrap();
    let shm_mb: u64 = if let Some(g) = shm.strip_suffix("gb") {
        g.parse::<u64>().unwrap() * 1024
    } else {
        shm.strip_suffix("mb").unwrap().parse().unwrap()
    };
    assert!(shm_mb >= 256, "learner shm_size {shm} is too small");
    let iox = |name: &str| {
        mounts(&services[name])
            .into_iter()
            .find(|(_, t)| t == "/tmp/iceoryx2")
            .map(|(s, _)| s)
    };
    assert!(iox("learner").is_some() && iox("learner") == iox("rollout-worker"));

    // Prometheus in compose scrapes the services on their metrics ports.
    let prom = &yaml_docs("deploy/prometheus/prometheus.compose.yml")[0];
    let mut static_targets = BTreeSet::new();
    let mut dns_names = BTreeMap::new();
    for job in prom["scrape_configs"].as_array().unwrap() {
        for sc in job["static_configs"].as_array().into_iter().flatten() {
            static_targets.extend(strings(&sc["targets"]));
        }
        for dns in job["dns_sd_configs"].as_array().into_iter().flatten() {
            for n in strings(&dns["names"]) {
                dns_names.insert(n, dns["port"].as_u64().unwrap() as u16);
            }
        }
    }
    let expect = |svc: &str, listen: &Option<String>| {
        format!("{svc}:{}", port_of(listen.as_deref().unwrap()))
    };
    assert!(static_targets.contains(&expect("scheduler", &sched.args.metrics_listen)));
    assert!(static_targets.contains(&expect("learner", &learner.args.metrics_listen)));
    assert_eq!(
        dns_names.get("rollout-worker").copied(),
        Some(port_of(worker.args.metrics_listen.as_deref().unwrap()))
    );
    for rules in strings(&prom["rule_files"]) {
        assert!(repo().join("deploy/prometheus").join(&rules).is_file());
    }
    // The Prometheus image reads that file where compose mounts it.
    let prom_cmd = read("deploy/prometheus/Dockerfile");
    let p = &services["prometheus"];
    let mount = mounts(p)
        .into_iter()
        .find(|(s, _)| s == "./deploy/prometheus")
        .expect("deploy/prometheus mounted");
    assert!(prom_cmd.contains(&format!("--config.file={}/prometheus.compose.yml", mount.1)));
    // Grafana's provisioning points at the compose Prometheus.
    let ds = &yaml_docs("deploy/grafana/provisioning/datasources/prometheus.yml")[0];
    assert_eq!(ds["datasources"][0]["url"], "http://prometheus:9090");
}

// ------------------------------------------------------------------------------------------
// deploy/k8s

struct K8s {
    objects: Vec<Value>,
}

impl K8s {
    fn load() -> Self {
        let kust = &yaml_docs("deploy/k8s/kustomization.yaml")[0];
        let resources = strings(&kust["resources"]);
        // Every manifest in the folder is a resource of the kustomization, and vice versa.
        let on_disk: BTreeSet<String> = std::fs::read_dir(repo().join("deploy/k8s"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .filter(|n| n.ends_with(".yaml") && n != "kustomization.yaml")
            .collect();
        assert_eq!(
            on_disk,
            resources.iter().cloned().collect::<BTreeSet<_>>(),
            "deploy/k8s/kustomization.yaml resources vs the files present"
        );
        let objects = resources
            .iter()
            .flat_map(|r| yaml_docs(&format!("deploy/k8s/{r}")))
            .collect();
        K8s { objects }
    }

    fn all(&self, kind: &str) -> Vec<&Value> {
        self.objects.iter().filter(|o| o["kind"] == kind).collect()
    }

    fn get(&self, kind: &str, name: &str) -> &Value {
        self.objects
            .iter()
            .find(|o| o["kind"] == kind && o["metadata"]["name"] == name)
            .unwrap_or_else(|| panic!("no {kind} {name} in deploy/k8s"))
    }

    fn workloads(&self) -> Vec<&Value> {
        self.objects
            .iter()
            .filter(|o| o["kind"] == "Deployment" || o["kind"] == "StatefulSet")
            .collect()
    }

    /// The one workload whose pods carry this image.
    fn workload_of(&self, image: &str) -> &Value {
        let w: Vec<&Value> = self
            .workloads()
            .into_iter()
            .filter(|w| container(w)["image"] == image)
            .collect();
        assert_eq!(w.len(), 1, "workloads running {image}");
        w[0]
    }

    /// The Service named `host` and the workload it selects; panics unless it exposes `port`.
    fn service_for(&self, host: &str, port: u16) -> &Value {
        let svc = self.get("Service", host);
        assert!(
            svc["spec"]["ports"]
                .as_array()
                .unwrap()
                .iter()
                .any(|p| p["port"].as_u64() == Some(port.into())),
            "Service {host} does not expose {port}"
        );
        svc
    }
}

fn container(workload: &Value) -> &Value {
    let cs = workload["spec"]["template"]["spec"]["containers"]
        .as_array()
        .unwrap();
    assert_eq!(cs.len(), 1, "one container per pod");
    &cs[0]
}

fn container_port(c: &Value, name: &str) -> u16 {
    c["ports"]
        .as_array()
        .unwrap()
        .iter()
        .find(|p| p["name"] == name)
        .unwrap_or_else(|| panic!("container {} has no port {name}", c["name"]))["containerPort"]
        .as_u64()
        .unwrap() as u16
}

/// The volume source (as JSON) behind the mount that holds `path`, with the mount path.
fn volume_for<'a>(w: &'a Value, path: &Path) -> (&'a Value, String) {
    let c = container(w);
    let (mount_name, mount_path) = c["volumeMounts"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|m| {
            let mp = m["mountPath"].as_str().unwrap();
            path.starts_with(mp)
                .then(|| (m["name"].as_str().unwrap().to_string(), mp.to_string()))
        })
        .max_by_key(|(_, mp)| mp.len())
        .unwrap_or_else(|| panic!("{} is on no volume of {}", path.display(), c["name"]));
    let spec = &w["spec"];
    if let Some(v) = spec["template"]["spec"]["volumes"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|v| v["name"] == mount_name.as_str())
    {
        return (v, mount_path);
    }
    let claim = spec["volumeClaimTemplates"]
        .as_array()
        .into_iter()
        .flatten()
        .find(|v| v["metadata"]["name"] == mount_name.as_str())
        .unwrap_or_else(|| panic!("volume {mount_name} is not defined"));
    (claim, mount_path)
}

#[test]
fn kubernetes_manifests_match_the_services() {
    let k = K8s::load();

    // Selectors select the pods they own; every Service selects exactly one workload and its
    // named target ports exist on that workload's container with the same numbers.
    for w in k.workloads() {
        let labels = &w["spec"]["template"]["metadata"]["labels"];
        for (key, val) in w["spec"]["selector"]["matchLabels"].as_object().unwrap() {
            assert_eq!(
                &labels[key], val,
                "{}: selector vs pod labels",
                w["metadata"]["name"]
            );
        }
    }
    for svc in k.all("Service") {
        let sel = svc["spec"]["selector"].as_object().unwrap();
        let selected: Vec<&Value> = k
            .workloads()
            .into_iter()
            .filter(|w| {
                sel.iter()
                    .all(|(key, v)| &w["spec"]["template"]["metadata"]["labels"][key] == v)
            })
            .collect();
        assert_eq!(
            selected.len(),
            1,
            "Service {} selects one workload",
            svc["metadata"]["name"]
        );
        let c = container(selected[0]);
        for p in svc["spec"]["ports"].as_array().unwrap() {
            let target = p["targetPort"].as_str().expect("named targetPort");
            assert_eq!(
                p["port"].as_u64().unwrap() as u16,
                container_port(c, target),
                "Service {} port {target}",
                svc["metadata"]["name"]
            );
        }
    }

    let configmap = k.get("ConfigMap", "sacmrl-config");
    let config_of = |w: &Value, path: &Path| {
        let (vol, mount) = volume_for(w, path);
        assert_eq!(
            vol["configMap"]["name"],
            "sacmrl-config",
            "{} not from the ConfigMap",
            path.display()
        );
        let key = path
            .strip_prefix(&mount)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        let text = configmap["data"][key.as_str()]
            .as_str()
            .unwrap_or_else(|| panic!("ConfigMap sacmrl-config has no key {key}"));
        load_config_text(text, &format!("ConfigMap sacmrl-config/{key}"))
    };
    let pvc_backed = |w: &Value, path: &Path| {
        let (vol, _) = volume_for(w, path);
        if let Some(claim) = vol["persistentVolumeClaim"]["claimName"].as_str() {
            k.get("PersistentVolumeClaim", claim);
        } else {
            assert!(
                vol["spec"]["accessModes"].is_array(),
                "{} is not persistent",
                path.display()
            );
        }
    };
    let annotated_metrics = |w: &Value, port: u16| {
        let ann = &w["spec"]["template"]["metadata"]["annotations"];
        assert_eq!(ann["prometheus.io/scrape"], "true");
        assert_eq!(ann["prometheus.io/port"], port.to_string());
    };

    // Scheduler.
    let w = k.workload_of("sacmrl-scheduler");
    let c = container(w);
    let s: SchedulerCmd = parse("sacmrl-scheduler", &strings(&c["args"]));
    let grpc = port_of(&s.args.listen);
    assert_eq!(grpc, container_port(c, "grpc"));
    assert_eq!(grpc, port_of(sacmrl_runtime::net::DEFAULT_SCHEDULER_ADDR));
    let metrics = port_of(s.args.metrics_listen.as_deref().unwrap());
    assert_eq!(metrics, container_port(c, "metrics"));
    assert_eq!(
        metrics,
        port_of(sacmrl_metrics::DEFAULT_SCHEDULER_METRICS_ADDR)
    );
    annotated_metrics(w, metrics);
    let sched_cfg = config_of(w, &s.args.config);
    pvc_backed(w, &s.args.state_file);
    assert_eq!(w["spec"]["replicas"], 1);
    // TCP probes on the gRPC port: the kubelet's gRPC probe speaks no TLS.
    for probe in ["readinessProbe", "livenessProbe"] {
        assert_eq!(c[probe]["tcpSocket"]["port"], "grpc", "scheduler {probe}");
    }
    let sched_secrets = secret_files_of(&k, w, &s.args.security);
    assert_eq!(
        sched_secrets,
        names_set(&["admin.token", "server.key", "server.pem", "worker.token"]),
        "the scheduler's secret files"
    );

    // Learner.
    let w = k.workload_of("sacmrl-learner");
    assert_eq!(w["kind"], "StatefulSet");
    let c = container(w);
    let l: LearnerCmd = parse("sacmrl-learner", &strings(&c["args"]));
    let lgrpc = port_of(&l.args.listen);
    assert_eq!(lgrpc, container_port(c, "grpc"));
    assert_eq!(lgrpc, port_of(sacmrl_runtime::net::DEFAULT_LEARNER_ADDR));
    let lmetrics = port_of(l.args.metrics_listen.as_deref().unwrap());
    assert_eq!(lmetrics, container_port(c, "metrics"));
    assert_eq!(
        lmetrics,
        port_of(sacmrl_metrics::DEFAULT_LEARNER_METRICS_ADDR)
    );
    annotated_metrics(w, lmetrics);
    let learner_cfg = config_of(w, &l.args.config);
    pvc_backed(w, &l.args.out);
    assert!(
        !l.args.shm,
        "pods share no /dev/shm: the learner's shm ingest must be off"
    );
    let (h, p) = host_port(&l.args.scheduler);
    k.service_for(&h, p);
    assert_eq!(p, grpc);
    assert!(l.args.scheduler.starts_with("https://"));
    for probe in ["readinessProbe", "livenessProbe"] {
        assert_eq!(c[probe]["tcpSocket"]["port"], "grpc", "learner {probe}");
    }
    let learner_secrets = secret_files_of(&k, w, &l.args.security);
    assert_eq!(
        learner_secrets,
        names_set(&[
            "admin.token",
            "ca.pem",
            "server.key",
            "server.pem",
            "worker.token"
        ]),
        "the learner's secret files"
    );
    // One config for both, so their task/env expectations agree.
    assert_eq!(sched_cfg.to_toml_string(), learner_cfg.to_toml_string());

    // Workers: gRPC to the Services, a grace period below the pod's.
    let w = k.workload_of("sacmrl-rollout-worker");
    assert_eq!(w["kind"], "Deployment");
    let c = container(w);
    let wk: WorkerCmd = parse("sacmrl-rollout-worker", &strings(&c["args"]));
    assert_eq!(wk.args.transport, TransportKind::Grpc);
    let (h, p) = host_port(&wk.args.scheduler);
    k.service_for(&h, p);
    assert_eq!((h.as_str(), p), ("sacmrl-scheduler", grpc));
    let (h, p) = host_port(&wk.args.learner);
    k.service_for(&h, p);
    assert_eq!((h.as_str(), p), ("sacmrl-learner", lgrpc));
    assert!(wk.args.scheduler.starts_with("https://") && wk.args.learner.starts_with("https://"));
    // A worker pod holds the CA and the worker token, nothing else: no server key, no admin
    // token on any of its volumes.
    let worker_secrets = secret_files_of(&k, w, &wk.args.security);
    assert_eq!(
        worker_secrets,
        names_set(&["ca.pem", "worker.token"]),
        "the worker's secret files"
    );
    for v in w["spec"]["template"]["spec"]["volumes"]
        .as_array()
        .into_iter()
        .flatten()
    {
        if let Some(name) = v["secret"]["secretName"].as_str() {
            let files = generated_secret(&k, name);
            assert!(
                !files.contains("server.key") && !files.contains("admin.token"),
                "worker pods mount {name} with {files:?}"
            );
        }
    }
    network_policies_admit_only_who_needs_each_port(&k);
    let wmetrics = port_of(wk.args.metrics_listen.as_deref().unwrap());
    assert_eq!(wmetrics, container_port(c, "metrics"));
    assert_eq!(wmetrics, sacmrl_metrics::DEFAULT_WORKER_METRICS_PORT);
    annotated_metrics(w, wmetrics);
    let grace = w["spec"]["template"]["spec"]["terminationGracePeriodSeconds"]
        .as_u64()
        .unwrap();
    assert!(
        wk.args.grace_s < grace,
        "worker --grace-s must end before the pod is killed"
    );
    assert!(
        l.args.max_workers >= w["spec"]["replicas"].as_u64().unwrap() as usize,
        "the learner's --max-workers is below the worker replicas"
    );

    // The images are the compose images (the same Dockerfile targets).
    let c = compose();
    let compose_images: BTreeSet<String> = ["scheduler", "learner", "rollout-worker"]
        .iter()
        .map(|s| {
            let img = c["services"][*s]["image"].as_str().unwrap();
            img.split(':').next().unwrap().to_string()
        })
        .collect();
    let k8s_images: BTreeSet<String> = k
        .workloads()
        .iter()
        .map(|w| container(w)["image"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(compose_images, k8s_images);
    let kust = &yaml_docs("deploy/k8s/kustomization.yaml")[0];
    let kust_images: BTreeSet<String> = kust["images"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["name"].as_str().unwrap().to_string())
        .collect();
    assert_eq!(kust_images, k8s_images);
}

fn names_set(v: &[&str]) -> BTreeSet<String> {
    v.iter().map(|s| s.to_string()).collect()
}

/// The file names of the kustomization's generated Secret `name`.
fn generated_secret(_k: &K8s, name: &str) -> BTreeSet<String> {
    let kust = &yaml_docs("deploy/k8s/kustomization.yaml")[0];
    let generator = kust["secretGenerator"]
        .as_array()
        .expect("deploy/k8s/kustomization.yaml has a secretGenerator")
        .iter()
        .find(|g| g["name"] == name)
        .unwrap_or_else(|| panic!("no generated Secret {name}"));
    strings(&generator["files"])
        .iter()
        .map(|f| {
            assert!(
                f.starts_with("secrets/"),
                "{name}: {f} is not a file of `sacmrl secrets generate --out deploy/k8s/secrets`"
            );
            f.rsplit('/').next().unwrap().to_string()
        })
        .collect()
}

/// Every TLS and token file a workload's arguments name, checked to lie on a volume of a
/// generated Secret that holds a file of that name; returns the file names.
fn secret_files_of(
    k: &K8s,
    w: &Value,
    sec: &sacmrl_runtime::security::SecurityArgs,
) -> BTreeSet<String> {
    assert!(!sec.insecure, "{}: --insecure", w["metadata"]["name"]);
    let mut names = BTreeSet::new();
    for path in [
        &sec.tls_cert,
        &sec.tls_key,
        &sec.tls_ca,
        &sec.token_file,
        &sec.worker_token_file,
        &sec.admin_token_file,
    ]
    .into_iter()
    .flatten()
    {
        let (vol, mount) = volume_for(w, path);
        let secret = vol["secret"]["secretName"]
            .as_str()
            .unwrap_or_else(|| panic!("{} is not on a Secret volume", path.display()));
        let file = path
            .strip_prefix(&mount)
            .unwrap()
            .to_string_lossy()
            .into_owned();
        assert!(
            generated_secret(k, secret).contains(&file),
            "Secret {secret} has no {file}"
        );
        names.insert(file);
    }
    names
}

/// One default-deny ingress policy; then, per workload port, the only peers admitted: the
/// scheduler's gRPC from workers and the learner, the learner's gRPC from workers, every
/// metrics port from Prometheus, nothing else.
fn network_policies_admit_only_who_needs_each_port(k: &K8s) {
    let policies = k.all("NetworkPolicy");
    let deny: Vec<&&Value> = policies
        .iter()
        .filter(|p| {
            p["spec"]["podSelector"]
                .as_object()
                .is_some_and(|o| o.is_empty())
                && p["spec"]["ingress"].is_null()
        })
        .collect();
    assert_eq!(deny.len(), 1, "one default-deny ingress policy");
    assert_eq!(strings(&deny[0]["spec"]["policyTypes"]), ["Ingress"]);
    let app_of = |w: &Value| {
        w["spec"]["template"]["metadata"]["labels"]["app"]
            .as_str()
            .unwrap()
            .to_string()
    };
    let expected: BTreeMap<(&str, &str), BTreeSet<String>> = [
        (
            ("sacmrl-scheduler", "grpc"),
            ["app=sacmrl-learner", "app=sacmrl-rollout-worker"],
        ),
        (
            ("sacmrl-learner", "grpc"),
            ["app=sacmrl-rollout-worker", ""],
        ),
        (
            ("sacmrl-scheduler", "metrics"),
            ["app.kubernetes.io/name=prometheus", ""],
        ),
        (
            ("sacmrl-learner", "metrics"),
            ["app.kubernetes.io/name=prometheus", ""],
        ),
        (
            ("sacmrl-rollout-worker", "metrics"),
            ["app.kubernetes.io/name=prometheus", ""],
        ),
    ]
    .into_iter()
    .map(|(k, v)| {
        (
            k,
            v.into_iter()
                .filter(|s| !s.is_empty())
                .map(String::from)
                .collect(),
        )
    })
    .collect();
    let mut seen = BTreeMap::new();
    for p in policies.iter().filter(|p| !p["spec"]["ingress"].is_null()) {
        let app = p["spec"]["podSelector"]["matchLabels"]["app"]
            .as_str()
            .unwrap_or_else(|| panic!("{}: selects no app", p["metadata"]["name"]));
        assert_eq!(strings(&p["spec"]["policyTypes"]), ["Ingress"]);
        for rule in p["spec"]["ingress"].as_array().unwrap() {
            let peers: BTreeSet<String> = rule["from"]
                .as_array()
                .expect("every rule names its peers")
                .iter()
                .map(|f| {
                    let labels = f["podSelector"]["matchLabels"].as_object().unwrap();
                    assert_eq!(labels.len(), 1);
                    let (key, v) = labels.iter().next().unwrap();
                    format!("{key}={}", v.as_str().unwrap())
                })
                .collect();
            for port in rule["ports"].as_array().unwrap() {
                let name = port["port"].as_str().expect("named ports").to_string();
                assert!(
                    seen.insert((app.to_string(), name.clone()), peers.clone())
                        .is_none(),
                    "{app} port {name} is admitted by more than one rule"
                );
            }
        }
    }
    for w in k.workloads() {
        let app = app_of(w);
        for port in container(w)["ports"].as_array().unwrap() {
            let name = port["name"].as_str().unwrap();
            let want = expected
                .get(&(app.as_str(), name))
                .unwrap_or_else(|| panic!("{app} port {name}: no expected peers"));
            assert_eq!(
                seen.get(&(app.clone(), name.to_string())),
                Some(want),
                "who reaches {app} port {name}"
            );
        }
    }
    assert_eq!(seen.len(), expected.len(), "policies for ports no pod has");
}

#[test]
fn compose_interpolation_defaults() {
    assert_eq!(compose_defaults("a=${X:-shm}/b"), "a=shm/b");
    assert_eq!(compose_defaults("${A:-1}:${B}:c"), "1::c");
    assert_eq!(compose_defaults("plain"), "plain");
}

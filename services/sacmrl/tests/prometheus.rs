//! Prometheus against a running local training: `sacmrl train` with every address on port 0,
//! a real `prometheus` (Debian's package, installed by scripts/setup.sh) scraping the bound
//! `/metrics` addresses from `cluster.json` with the recording rules of `deploy/prometheus`,
//! and the collision rate and policy version read back through its HTTP query API. Also checks
//! that every metric the deploy files (rules, Grafana dashboard) name is registered in the code.

mod common;

use std::collections::BTreeSet;
use std::path::Path;
use std::process::{Command, Stdio};
use std::time::Duration;

use common::*;

const PROMETHEUS: &str = "/usr/bin/prometheus";
const T: Duration = Duration::from_secs(240);

/// Every metric name the code registers.
fn registered() -> BTreeSet<&'static str> {
    sacmrl_metrics::LearnerMetrics::NAMES
        .iter()
        .chain(sacmrl_metrics::SchedulerMetrics::NAMES)
        .chain(sacmrl_metrics::WorkerMetrics::NAMES)
        .copied()
        .collect()
}

/// `sacmrl_…` identifiers (raw metric names) and `sacmrl:…` ones (recording rules) in `text`.
fn identifiers(text: &str) -> (BTreeSet<String>, BTreeSet<String>) {
    let (mut raw, mut recorded) = (BTreeSet::new(), BTreeSet::new());
    let bytes = text.as_bytes();
    let ident = |b: u8| b.is_ascii_alphanumeric() || b == b'_' || b == b':';
    let mut i = 0;
    while i < bytes.len() {
        let at_start = i == 0 || !ident(bytes[i - 1]);
        if at_start && (text[i..].starts_with("sacmrl_") || text[i..].starts_with("sacmrl:")) {
            let mut j = i;
            while j < bytes.len() && ident(bytes[j]) {
                j += 1;
            }
            let name = &text[i..j];
            if name.contains(':') {
                recorded.insert(name.to_string());
            } else {
                raw.insert(name.to_string());
            }
            i = j;
        } else {
            i += 1;
        }
    }
    (raw, recorded)
}

/// A histogram's series names carry a suffix; the family name is what is registered.
fn family(name: &str) -> &str {
    for suffix in ["_bucket", "_sum", "_count"] {
        if let Some(base) = name.strip_suffix(suffix)
            && registered().contains(base)
        {
            return base;
        }
    }
    name
}

/// The `record:` names of the rules file (a plain line scan: the file is ours and flat).
fn recorded_in_rules(rules: &str) -> BTreeSet<String> {
    rules
        .lines()
        .filter_map(|l| {
            l.trim()
                .strip_prefix("- record:")
                .or(l.trim().strip_prefix("record:"))
        })
        .map(|r| r.trim().to_string())
        .collect()
}

#[test]
fn every_metric_named_by_the_deploy_files_is_registered() {
    let root = repo_root();
    let rules = std::fs::read_to_string(root.join("deploy/prometheus/rules.yml")).unwrap();
    let recorded = recorded_in_rules(&rules);
    for want in [
        "sacmrl:collision_rate:5m",
        "sacmrl:success_rate:5m",
        "sacmrl:vessel_steps:rate1m",
    ] {
        assert!(
            recorded.contains(want),
            "rules.yml lacks {want}: {recorded:?}"
        );
    }
    let names = registered();
    let (raw, _) = identifiers(&rules);
    assert!(!raw.is_empty());
    for n in &raw {
        assert!(
            names.contains(family(n)),
            "rules.yml uses `{n}`, which no service registers"
        );
    }

    let text = std::fs::read_to_string(root.join("deploy/grafana/dashboards/sacmrl.json")).unwrap();
    let dash: serde_json::Value = serde_json::from_str(&text).expect("the dashboard is JSON");
    let panels = dash["panels"].as_array().expect("panels");
    assert!(panels.len() >= 9, "{} panels", panels.len());
    let mut exprs = Vec::new();
    for p in panels {
        if p["type"] == "row" {
            continue;
        }
        assert_eq!(
            p["datasource"]["uid"], "sacmrl-prometheus",
            "panel {} names its data source by uid",
            p["title"]
        );
        let targets = p["targets"].as_array().expect("targets");
        assert!(!targets.is_empty(), "panel {} has no query", p["title"]);
        for t in targets {
            exprs.push(t["expr"].as_str().expect("expr").to_string());
        }
    }
    let joined = exprs.join("\n");
    let (raw, used_rules) = identifiers(&joined);
    for n in &raw {
        assert!(
            names.contains(family(n)),
            "the dashboard uses `{n}`, which no service registers"
        );
    }
    for r in &used_rules {
        assert!(
            recorded.contains(r),
            "the dashboard uses the recording rule `{r}`, which rules.yml lacks"
        );
    }
    for must in [
        "sacmrl:collision_rate:5m",
        "sacmrl:success_rate:5m",
        "sacmrl_return_cvar",
        "sacmrl_cem_phi",
        "sacmrl_policy_lag_bucket",
        "sacmrl_workers_connected",
        "sacmrl_rejected_total",
        "sacmrl_ingest_queue_depth",
    ] {
        assert!(joined.contains(must), "no dashboard panel shows {must}");
    }

    // The provisioning points at the dashboard directory and the same data source uid.
    let ds = std::fs::read_to_string(
        root.join("deploy/grafana/provisioning/datasources/prometheus.yml"),
    )
    .unwrap();
    assert!(ds.contains("uid: sacmrl-prometheus"), "{ds}");
    let prov =
        std::fs::read_to_string(root.join("deploy/grafana/provisioning/dashboards/sacmrl.yml"))
            .unwrap();
    assert!(prov.contains("path:"), "{prov}");
}

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// The first sample of an instant query, or None (no data yet, Prometheus not up).
fn query(prom: &str, expr: &str) -> Option<f64> {
    let mut resp = ureq::get(format!("http://{prom}/api/v1/query"))
        .query("query", expr)
        .call()
        .ok()?;
    let body = resp.body_mut().read_to_string().ok()?;
    let v: serde_json::Value = serde_json::from_str(&body).ok()?;
    if v["status"] != "success" {
        return None;
    }
    let value = v["data"]["result"].as_array()?.first()?["value"][1]
        .as_str()?
        .parse::<f64>()
        .ok()?;
    Some(value)
}

fn write_prometheus_config(dir: &Path, scheduler: &str, learner: &str) -> std::path::PathBuf {
    let rules = repo_root().join("deploy/prometheus/rules.yml");
    let cfg = format!(
        "global:\n  scrape_interval: 1s\n  evaluation_interval: 1s\n\
         rule_files:\n  - {rules}\n\
         scrape_configs:\n  - job_name: sacmrl-scheduler\n    static_configs:\n      - targets: [\"{scheduler}\"]\n\
         \x20 - job_name: sacmrl-learner\n    static_configs:\n      - targets: [\"{learner}\"]\n",
        rules = rules.display()
    );
    let path = dir.join("prometheus.yml");
    std::fs::write(&path, cfg).unwrap();
    path
}

#[test]
fn prometheus_scrapes_a_local_training_and_answers_collision_rate_and_policy_version() {
    assert!(
        Path::new(PROMETHEUS).exists(),
        "{PROMETHEUS} is missing: run scripts/setup.sh (it installs Debian's prometheus)"
    );
    let _g = serial();
    let dir = tempfile::tempdir().unwrap();
    let d = dir.path();
    let out = d.join("run");
    let args: Vec<String> = [
        "train",
        "--config",
        &fixture("cluster.toml").display().to_string(),
        "--out",
        &out.display().to_string(),
        "--no-eval",
        "--workers",
        "2",
        "--scheduler-listen",
        "127.0.0.1:0",
        "--learner-listen",
        "127.0.0.1:0",
        "--control-listen",
        "127.0.0.1:0",
        "--scheduler-metrics-listen",
        "127.0.0.1:0",
        "--learner-metrics-listen",
        "127.0.0.1:0",
    ]
    .iter()
    .map(|s| s.to_string())
    .collect();
    let mut train = spawn(d, "train", &args);
    let cluster = wait_for("cluster.json with the metrics addresses", T, || {
        let text = std::fs::read_to_string(out.join("cluster.json")).ok()?;
        let v: serde_json::Value = serde_json::from_str(&text).ok()?;
        let s = v["scheduler_metrics_addr"].as_str()?.to_string();
        let l = v["learner_metrics_addr"].as_str()?.to_string();
        Some((s, l))
    });
    let (sched_metrics, learner_metrics) = cluster;

    let config = write_prometheus_config(d, &sched_metrics, &learner_metrics);
    let prom = format!("127.0.0.1:{}", free_port());
    let log = std::fs::File::create(d.join("prometheus.log")).unwrap();
    let mut prometheus = Command::new(PROMETHEUS)
        .arg(format!("--config.file={}", config.display()))
        .arg(format!("--storage.tsdb.path={}", d.join("tsdb").display()))
        .arg(format!("--web.listen-address={prom}"))
        .stdin(Stdio::null())
        .stdout(log.try_clone().unwrap())
        .stderr(log)
        .spawn()
        .expect("starting prometheus");
    struct KillOnDrop<'a>(&'a mut std::process::Child);
    impl Drop for KillOnDrop<'_> {
        fn drop(&mut self) {
            let _ = self.0.kill();
            let _ = self.0.wait();
        }
    }
    let _kill = KillOnDrop(&mut prometheus);
    let prom_log = || std::fs::read_to_string(d.join("prometheus.log")).unwrap_or_default();

    let up = |job: &str| query(&prom, &format!("up{{job=\"{job}\"}}"));
    let both_up = std::time::Instant::now();
    while !(up("sacmrl-scheduler") == Some(1.0) && up("sacmrl-learner") == Some(1.0)) {
        assert!(
            both_up.elapsed() < T,
            "Prometheus never scraped both targets\nprometheus log:\n{}",
            prom_log()
        );
        std::thread::sleep(Duration::from_millis(500));
    }
    let version = wait_for("sacmrl_policy_version >= 1 through Prometheus", T, || {
        query(&prom, "sacmrl_policy_version").filter(|v| *v >= 1.0)
    });
    assert!(version >= 1.0);
    let collision_rate = wait_for(
        "the collision-rate recording rule to have a value",
        T,
        || query(&prom, "sacmrl:collision_rate:5m").filter(|v| v.is_finite()),
    );
    assert!(
        (0.0..=1.0).contains(&collision_rate),
        "collision rate {collision_rate}"
    );
    // The rule is the ratio of the raw counters.
    let episodes = query(&prom, "sum(sacmrl_episodes_total)").unwrap();
    assert!(episodes > 0.0, "no episodes counted");
    let success_rate = wait_for("the success-rate recording rule to have a value", T, || {
        query(&prom, "sacmrl:success_rate:5m").filter(|v| v.is_finite())
    });
    assert!((0.0..=1.0).contains(&success_rate), "{success_rate}");
    // The scheduler's metrics arrive too.
    let issued = query(&prom, "sacmrl_scheduler_leases_issued_total").unwrap_or(0.0);
    assert!(issued > 0.0, "no leases seen by Prometheus");
    assert!(
        query(&prom, "count(sacmrl_cem_phi)").unwrap_or(0.0) >= 1.0,
        "no CEM parameters seen by Prometheus"
    );
    assert!(
        query(&prom, "sum(sacmrl_workers_connected)").unwrap_or(0.0) >= 1.0,
        "no workers counted by the learner"
    );

    assert!(
        train.terminate(Duration::from_secs(60)),
        "sacmrl train did not stop cleanly:\n{}",
        train.log_text()
    );
}

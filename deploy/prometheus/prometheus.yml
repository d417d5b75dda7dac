# Prometheus scrape config for a sacmrl training.
#
# Static targets are the services' local defaults (`sacmrl train` on this host):
#   scheduler 127.0.0.1:9101, learner 127.0.0.1:9102 (`--scheduler-metrics-listen`,
#   `--learner-metrics-listen`); workers expose metrics only when given `--metrics-listen`
#   (`sacmrl train --worker-metrics-listen ...`), e.g. 127.0.0.1:9103 for a single worker.
# With port 0 the bound addresses are in <out>/cluster.json (scheduler_metrics_addr,
# learner_metrics_addr) and in each service's ready file (metrics_addr).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - rules.yml

scrape_configs:
  - job_name: sacmrl-scheduler
    static_configs:
      - targets: ["127.0.0.1:9101"]
  - job_name: sacmrl-learner
    static_configs:
      - targets: ["127.0.0.1:9102"]
  - job_name: sacmrl-worker
    static_configs:
      - targets: ["127.0.0.1:9103"]
    # docker compose: one DNS name resolves to every replica of the scaled service:
    #   dns_sd_configs:
    #     - names: ["rollout-worker"]
    #       type: A
    #       port: 9103
    # Kubernetes: discover the worker pods (label app=sacmrl-rollout-worker, port name metrics):
    #   kubernetes_sd_configs:
    #     - role: pod
    #   relabel_configs:
    #     - source_labels: [__meta_kubernetes_pod_label_app]
    #       regex: sacmrl-rollout-worker
    #       action: keep
    #     - source_labels: [__meta_kubernetes_pod_container_port_name]
    #       regex: metrics
    #       action: keep

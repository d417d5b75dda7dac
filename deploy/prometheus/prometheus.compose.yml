# Prometheus scrape config inside docker-compose.yml's network: the services by their compose
# names, and every replica of the scaled rollout-worker service through Docker's DNS (one name
# resolves to all replicas' addresses).
global:
  scrape_interval: 5s
  evaluation_interval: 5s

rule_files:
  - rules.yml

scrape_configs:
  - job_name: sacmrl-scheduler
    static_configs:
      - targets: ["scheduler:9101"]
  - job_name: sacmrl-learner
    static_configs:
      - targets: ["learner:9102"]
  - job_name: sacmrl-worker
    dns_sd_configs:
      - names: ["rollout-worker"]
        type: A
        port: 9103
        refresh_interval: 5s

# A sacmrl training cluster on one host:
#
#   docker compose up -d                                  # scheduler, learner, 1 worker, Prometheus
#   docker compose up -d --scale rollout-worker=4         # change the worker count while it trains
#   docker compose --profile dashboards up -d             # ... and Grafana on 127.0.0.1:3000
#   docker compose down        (keeps checkpoints)        docker compose down -v   (removes them too)
#
# Where no registry can be reached, create the base images first: scripts/docker-base-images.sh.
#
# Security: every gRPC call goes over TLS with a bearer token. Generate the CA, the server
# certificate and the worker and admin tokens once, before the first `up`:
#
#   scripts/cluster-secrets.sh          # = sacmrl secrets generate --out secrets --owner 10001
#
# They reach the containers as compose secrets (/run/secrets/sacmrl-*), from files in
# ${SACMRL_SECRETS_DIR:-./secrets} (never committed, never in an image). The scheduler and the
# learner get the server certificate, its key and both tokens; workers get only the CA and the
# worker token. Clients on the host use secrets/ca.pem and secrets/admin.token (README).
# Settings, from the environment or an .env file beside this file (all optional):
#   SACMRL_CONFIG            file under ./configs the scheduler and learner train on (cluster.toml)
#   SACMRL_WORKER_TRANSPORT  shm (iceoryx2 shared memory, same host; default) or grpc
#   SACMRL_LEARNER_PORT, SACMRL_LEARNER_METRICS_PORT, SACMRL_SCHEDULER_PORT,
#   SACMRL_PROMETHEUS_PORT, SACMRL_GRAFANA_PORT   host ports, bound to 127.0.0.1
#   SACMRL_TAG               image tag (latest)
#   SACMRL_SECRETS_DIR       the directory of `sacmrl secrets generate` (./secrets)
#   SACMRL_LOG_FORMAT        text (default) or json: one JSON object per log line, with the role
#
# Shared memory: the workers join the learner's IPC namespace (one /dev/shm, sized by the
# learner's shm_size; Docker's default 64 MB is too small) and share /tmp/iceoryx2 with it, which
# is all iceoryx2 needs. With SACMRL_WORKER_TRANSPORT=grpc they need neither.

services:
  scheduler:
    build:
      context: .
      dockerfile: deploy/docker/sacmrl.Dockerfile
      target: scheduler
    image: sacmrl-scheduler:${SACMRL_TAG:-latest}
    command:
      - --config=/etc/sacmrl/${SACMRL_CONFIG:-cluster.toml}
      - --listen=0.0.0.0:50051
      - --state-file=/var/lib/sacmrl/run/scheduler-state.json
      - --metrics-listen=0.0.0.0:9101
      - --tls-cert=/run/secrets/sacmrl-server-cert
      - --tls-key=/run/secrets/sacmrl-server-key
      - --worker-token-file=/run/secrets/sacmrl-worker-token
      - --admin-token-file=/run/secrets/sacmrl-admin-token
    environment:
      SACMRL_LOG_FORMAT: ${SACMRL_LOG_FORMAT:-text}
    secrets:
      - sacmrl-server-cert
      - sacmrl-server-key
      - sacmrl-worker-token
      - sacmrl-admin-token
    volumes:
      - ./configs:/etc/sacmrl:ro
      - scheduler-state:/var/lib/sacmrl/run
    ports:
      - "127.0.0.1:${SACMRL_SCHEDULER_PORT:-50051}:50051"
    restart: unless-stopped
    stop_grace_period: 10s

  learner:
    build:
      context: .
      dockerfile: deploy/docker/sacmrl.Dockerfile
      target: learner
    image: sacmrl-learner:${SACMRL_TAG:-latest}
    command:
      - --config=/etc/sacmrl/${SACMRL_CONFIG:-cluster.toml}
      - --out=/var/lib/sacmrl/run
      - --listen=0.0.0.0:50052
      - --scheduler=https://scheduler:50051
      - --metrics-listen=0.0.0.0:9102
      - --tls-cert=/run/secrets/sacmrl-server-cert
      - --tls-key=/run/secrets/sacmrl-server-key
      - --tls-ca=/run/secrets/sacmrl-ca
      - --worker-token-file=/run/secrets/sacmrl-worker-token
      - --admin-token-file=/run/secrets/sacmrl-admin-token
      - --token-file=/run/secrets/sacmrl-worker-token
    environment:
      SACMRL_LOG_FORMAT: ${SACMRL_LOG_FORMAT:-text}
    secrets:
      - sacmrl-ca
      - sacmrl-server-cert
      - sacmrl-server-key
      - sacmrl-worker-token
      - sacmrl-admin-token
    volumes:
      - ./configs:/etc/sacmrl:ro
      - checkpoints:/var/lib/sacmrl/run
      - iceoryx2:/tmp/iceoryx2
    ipc: shareable
    shm_size: "1gb"
    ports:
      - "127.0.0.1:${SACMRL_LEARNER_PORT:-50052}:50052"
      - "127.0.0.1:${SACMRL_LEARNER_METRICS_PORT:-9102}:9102"
    depends_on:
      - scheduler
    restart: unless-stopped
    stop_grace_period: 30s

  rollout-worker:
    build:
      context: .
      dockerfile: deploy/docker/sacmrl.Dockerfile
      target: rollout-worker
    image: sacmrl-rollout-worker:${SACMRL_TAG:-latest}
    command:
      - --scheduler=https://scheduler:50051
      - --learner=https://learner:50052
      - --transport=${SACMRL_WORKER_TRANSPORT:-shm}
      - --metrics-listen=0.0.0.0:9103
      - --tls-ca=/run/secrets/sacmrl-ca
      - --token-file=/run/secrets/sacmrl-worker-token
    environment:
      SACMRL_LOG_FORMAT: ${SACMRL_LOG_FORMAT:-text}
    secrets:
      - sacmrl-ca
      - sacmrl-worker-token
    volumes:
      - iceoryx2:/tmp/iceoryx2
    ipc: "service:learner"
    depends_on:
      - scheduler
      - learner
    restart: unless-stopped
    stop_grace_period: 20s

  prometheus:
    build:
      context: deploy/prometheus
    image: sacmrl-prometheus:${SACMRL_TAG:-latest}
    volumes:
      - ./deploy/prometheus:/etc/sacmrl-prometheus:ro
      - prometheus-data:/prometheus
    ports:
      - "127.0.0.1:${SACMRL_PROMETHEUS_PORT:-9090}:9090"
    restart: unless-stopped

  # Grafana is not packaged by Debian, so it cannot be built where no registry is reachable; it
  # comes from the registry, opt-in: `docker compose --profile dashboards up -d`.
  grafana:
    image: grafana/grafana-oss:11.6.0
    profiles: ["dashboards"]
    environment:
      GF_AUTH_ANONYMOUS_ENABLED: "true"
      GF_AUTH_ANONYMOUS_ORG_ROLE: Viewer
      GF_DASHBOARDS_DEFAULT_HOME_DASHBOARD_PATH: /var/lib/grafana/dashboards/sacmrl.json
    volumes:
      - ./deploy/grafana/provisioning:/etc/grafana/provisioning:ro
      - ./deploy/grafana/dashboards:/var/lib/grafana/dashboards:ro
      - grafana-data:/var/lib/grafana
    ports:
      - "127.0.0.1:${SACMRL_GRAFANA_PORT:-3000}:3000"
    depends_on:
      - prometheus
    restart: unless-stopped

# Files of `sacmrl secrets generate` (scripts/cluster-secrets.sh), owned by the images' user.
secrets:
  sacmrl-ca:
    file: ${SACMRL_SECRETS_DIR:-./secrets}/ca.pem
  sacmrl-server-cert:
    file: ${SACMRL_SECRETS_DIR:-./secrets}/server.pem
  sacmrl-server-key:
    file: ${SACMRL_SECRETS_DIR:-./secrets}/server.key
  sacmrl-worker-token:
    file: ${SACMRL_SECRETS_DIR:-./secrets}/worker.token
  sacmrl-admin-token:
    file: ${SACMRL_SECRETS_DIR:-./secrets}/admin.token

volumes:
  checkpoints:
  scheduler-state:
  iceoryx2:
  prometheus-data:
  grafana-data:

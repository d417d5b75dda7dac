#!/usr/bin/env bash
# The docker compose cluster, end to end, on this machine's Docker engine:
#   1. create the base images if absent (scripts/docker-base-images.sh: offline where need be);
#   2. build every image of docker-compose.yml from deploy/ (the compose file, unchanged);
#   3. check that the rollout-worker image carries no libtorch;
#   4. generate the cluster's TLS material and tokens (`sacmrl secrets generate` in the learner
#      image, as scripts/cluster-secrets.sh does) into a temporary directory;
#   5. `up -d` with configs/smoke.toml and see the policy version advance in the learner's
#      /metrics, trajectories arriving over shared memory;
#      check that the learner's gRPC port speaks only TLS, refuses a call without a token and
#      one with a wrong token (UNAUTHENTICATED) and serves the worker token (the CLI of the
#      learner image as the client);
#   6. `--scale rollout-worker=3` and see three workers in the learner's metrics and three
#      worker targets up in Prometheus, which also answers the collision rate;
#   7. `down -v` and check that no container, volume or network of the project is left.
# Prints image sizes and the time from `up` to the first policy update. Uses its own compose
# project name and free loopback ports, so it does not touch another cluster on this host.
set -euo pipefail
cd "$(dirname "$0")/../.."

log() { printf '[compose-test] %s\n' "$*" >&2; }
fail() { log "FAIL: $*"; exit 1; }

if docker compose version >/dev/null 2>&1; then COMPOSE=(docker compose); else COMPOSE=(docker-compose); fi
PROJECT="sacmrl-test-$$"
free_port() { python3 -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'; }
export SACMRL_CONFIG=smoke.toml
export SACMRL_SCHEDULER_PORT=$(free_port) SACMRL_LEARNER_PORT=$(free_port)
export SACMRL_LEARNER_METRICS_PORT=$(free_port) SACMRL_PROMETHEUS_PORT=$(free_port)
SACMRL_SECRETS_DIR=$(mktemp -d)
export SACMRL_SECRETS_DIR
dc() { "${COMPOSE[@]}" -p "$PROJECT" -f docker-compose.yml "$@"; }

cleanup() {
  local rc=$?
  if [ "$rc" -ne 0 ]; then
    log "logs of the failed run:"
    dc logs --no-color --tail 40 >&2 || true
  fi
  dc down -v --remove-orphans >/dev/null 2>&1 || true
  rm -rf "$SACMRL_SECRETS_DIR"
  exit "$rc"
}
trap cleanup EXIT

# metric NAME [LABEL_FILTER]: the sum of a metric's samples on the learner's /metrics.
metric() {
  curl -fsS "http://127.0.0.1:$SACMRL_LEARNER_METRICS_PORT/metrics" 2>/dev/null |
    awk -v n="$1" -v f="${2:-}" '$1 == n || (index($1, n "{") == 1 && (f == "" || index($1, f) > 0)) {s += $2; found = 1} END {if (found) print s}'
}
wait_for() { # description timeout_s command...
  local what=$1 timeout=$2; shift 2
  local start=$SECONDS
  until "$@"; do
    ((SECONDS - start < timeout)) || fail "timed out after ${timeout}s waiting for $what"
    sleep 2
  done
}
promql() { # query -> the first value, or nothing
  curl -fsS -G "http://127.0.0.1:$SACMRL_PROMETHEUS_PORT/api/v1/query" --data-urlencode "query=$1" 2>/dev/null |
    python3 -c 'import json, sys; r = json.load(sys.stdin)["data"]["result"]; print(r[0]["value"][1] if r else "")' 2>/dev/null || true
}

log "base images"
./scripts/docker-base-images.sh

log "building the images (${COMPOSE[*]} build)"
t=$SECONDS
dc build >/tmp/sacmrl-compose-build.$$.log 2>&1 || { tail -40 /tmp/sacmrl-compose-build.$$.log >&2; fail "image build"; }
rm -f /tmp/sacmrl-compose-build.$$.log
log "images built in $((SECONDS - t)) s"
for img in scheduler learner rollout-worker prometheus; do
  size=$(docker image inspect -f '{{.Size}}' "sacmrl-$img:latest")
  log "image sacmrl-$img: $((size / 1000000)) MB"
done

log "the rollout-worker image carries no libtorch"
torch=$(docker run --rm --entrypoint /bin/sh sacmrl-rollout-worker:latest -c \
  'ldd /usr/local/bin/sacmrl-rollout-worker; find / -xdev -name "libtorch*" -o -xdev -name "libc10*"' 2>&1 | grep -c torch || true)
[ "$torch" = 0 ] || fail "the rollout-worker image links or carries libtorch"

log "cluster secrets (sacmrl secrets generate in the learner image)"
docker run --rm --user 0 --network none -v "$SACMRL_SECRETS_DIR:/out" --entrypoint sacmrl \
  sacmrl-learner:latest secrets generate --out /out --owner 10001 >/dev/null || fail "secrets generate"

log "docker compose up -d (config smoke.toml, 1 worker)"
t0=$SECONDS
dc up -d >/dev/null 2>&1 || fail "compose up"
version_at_least() { local v; v=$(metric sacmrl_policy_version); [ -n "$v" ] && awk -v v="$v" -v m="$1" 'BEGIN {exit !(v >= m)}'; }
wait_for "the first policy update" 300 version_at_least 1
log "first policy update $((SECONDS - t0)) s after up"
wait_for "policy version 3" 300 version_at_least 3
shm=$(metric sacmrl_meta_rollouts_total 'transport="shm"')
[ -n "$shm" ] && [ "${shm%.*}" -gt 0 ] || fail "no meta-rollout arrived over shared memory (got '$shm')"
log "policy version $(metric sacmrl_policy_version), $shm meta-rollouts over shared memory"

log "the learner's gRPC port: TLS only, and a call without a token is UNAUTHENTICATED"
if curl -sS -o /dev/null --http2-prior-knowledge "http://127.0.0.1:$SACMRL_LEARNER_PORT/" 2>/dev/null; then
  fail "the learner answered plaintext HTTP/2"
fi
# A raw call without a token, over TLS with the cluster's CA. It sends no body: the server
# refuses before reading one, and a refusal that overtakes a body curl is still sending is
# reset under it (curl: "(92) Stream error in the HTTP/2 framing layer"), which a gRPC client
# handles and curl does not.
answer=$(curl -sS -o /dev/null -D - --http2 -X POST -H 'content-type: application/grpc' -H 'te: trailers' \
  --cacert "$SACMRL_SECRETS_DIR/ca.pem" "https://127.0.0.1:$SACMRL_LEARNER_PORT/sacmrl.v1.Learner/GetStatus" 2>&1 || true)
grep -qi 'grpc-status: *16' <<<"$answer" ||
  fail "GetStatus without a token was not UNAUTHENTICATED; the answer: $answer"
# A real client (the CLI of the learner image, on the host's network): a wrong token is
# refused, the worker token is served.
cli() { # token file name in the secrets directory (files mounted one by one, as compose does)
  docker run --rm --network host -v "$SACMRL_SECRETS_DIR/ca.pem:/secrets/ca.pem:ro" \
    -v "$SACMRL_SECRETS_DIR/$1:/secrets/token:ro" --entrypoint sacmrl sacmrl-learner:latest \
    status --learner "127.0.0.1:$SACMRL_LEARNER_PORT" --tls-ca /secrets/ca.pem --token-file /secrets/token 2>&1
}
printf 'not-a-token-of-this-cluster-0000' >"$SACMRL_SECRETS_DIR/wrong.token"
chown 10001:10001 "$SACMRL_SECRETS_DIR/wrong.token"
if answer=$(cli wrong.token); then
  fail "sacmrl status with a wrong token was served: $answer"
fi
grep -q 'invalid bearer token' <<<"$answer" || fail "a wrong token was not UNAUTHENTICATED: $answer"
answer=$(cli worker.token) || fail "sacmrl status with the worker token failed: $answer"
grep -q 'policy version' <<<"$answer" || fail "sacmrl status with the worker token: $answer"
log "TLS on; no token and a wrong token: UNAUTHENTICATED; the worker token: served"

log "scaling rollout-worker 1 -> 3"
dc up -d --no-recreate --scale rollout-worker=3 >/dev/null 2>&1 || fail "compose up --scale"
workers_are() { [ "$(metric sacmrl_workers_connected)" = "$1" ]; }
wait_for "three workers in the learner's metrics" 180 workers_are 3
log "sacmrl_workers_connected = 3"
prom_workers() { [ "$(promql 'count(up{job="sacmrl-worker"} == 1)')" = 3 ]; }
wait_for "three worker targets up in Prometheus" 120 prom_workers
prom_version() { [ -n "$(promql 'max(sacmrl_policy_version)')" ]; }
wait_for "the policy version through Prometheus" 60 prom_version
prom_collision() { [ -n "$(promql 'sacmrl:collision_rate:5m')" ]; }
wait_for "the collision rate through Prometheus" 120 prom_collision
log "Prometheus: policy version $(promql 'max(sacmrl_policy_version)'), collision rate $(promql 'sacmrl:collision_rate:5m')"

log "docker compose down -v"
dc down -v --remove-orphans >/dev/null 2>&1 || fail "compose down"
left=$(
  docker ps -aq --filter "label=com.docker.compose.project=$PROJECT"
  docker volume ls -q --filter "label=com.docker.compose.project=$PROJECT"
  docker network ls -q --filter "label=com.docker.compose.project=$PROJECT"
)
[ -z "$left" ] || fail "left behind after down -v: $left"
log "PASS"

#!/usr/bin/env bash
# The TLS material and tokens of a docker compose or Kubernetes cluster:
#
#   scripts/cluster-secrets.sh [DIR]     (default ./secrets; deploy/k8s/secrets for Kubernetes)
#
# runs `sacmrl secrets generate --out DIR --owner 10001` (10001 is the images' user, and compose
# hands the host's files to the containers as they are) inside the learner image, which carries
# the `sacmrl` binary, so neither a host build nor root on the host is needed. With a host
# build (target/release/sacmrl) and root, that is used instead. Refuses to overwrite existing
# secrets; pass --force after DIR to replace them.
set -euo pipefail
cd "$(dirname "$0")/.."

dir=${1:-secrets}
shift || true
mkdir -p "$dir"
abs=$(cd "$dir" && pwd)
if [ "$(id -u)" = 0 ] && [ -x target/release/sacmrl ]; then
  exec target/release/sacmrl secrets generate --out "$abs" --owner 10001 "$@"
fi
image=sacmrl-learner:${SACMRL_TAG:-latest}
if ! docker image inspect "$image" >/dev/null 2>&1; then
  docker build -f deploy/docker/sacmrl.Dockerfile --target learner -t "$image" .
fi
docker run --rm --user 0 --network none -v "$abs:/out" --entrypoint sacmrl "$image" \
  secrets generate --out /out --owner 10001 "$@"

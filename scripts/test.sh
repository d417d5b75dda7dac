#!/usr/bin/env bash
# The whole test suite, as CI runs it (`.ci/run` calls this script): set-up, formatting, lints,
# the libraries' docs, every test of the workspace, the Python package's tests, and the docker
# compose test where a Docker engine runs. Safe to run on a fresh clone.
set -euo pipefail
cd "$(dirname "$0")/.."

./scripts/setup.sh

echo "== cargo fmt --check" >&2
cargo fmt --all -- --check

echo "== cargo clippy (all targets, -D warnings)" >&2
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== cargo doc (the libraries, warnings denied: broken links and the like)" >&2
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --lib --locked

echo "== cargo test" >&2
cargo test --workspace --locked

# The Python package (python/tests): Gymnasium's and PettingZoo's API checks, the vector env
# against single envs, PyTorch/Rust network parity, the same trajectories and figures as
# `sacmrl simulate` and `sacmrl eval` (against the binary `cargo test` just built), a smoke run
# of the SB3 example. setup.sh installed the wheel built from this tree.
echo "== pytest (python/tests)" >&2
SACMRL_BIN="$PWD/target/debug/sacmrl" .venv/bin/python -m pytest -q -p no:cacheprovider python/tests

# The docker compose cluster (tests/docker/compose_test.sh): builds the images offline where no
# registry is reachable, trains, scales and tears down. Needs a Docker engine; skipped without
# one, or with SACMRL_SKIP_DOCKER=1.
if [ "${SACMRL_SKIP_DOCKER:-0}" = 1 ]; then
  echo "== docker compose test: skipped (SACMRL_SKIP_DOCKER=1)" >&2
elif command -v docker >/dev/null 2>&1 && docker info >/dev/null 2>&1; then
  echo "== docker compose test" >&2
  ./tests/docker/compose_test.sh
else
  echo "== docker compose test: skipped (no Docker engine answers)" >&2
fi

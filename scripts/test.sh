#!/usr/bin/env bash
# The whole test suite, as CI runs it (`.ci/run` calls this script): set-up, formatting, lints,
# every test of the workspace. Safe to run on a fresh clone.
set -euo pipefail
cd "$(dirname "$0")/.."

./scripts/setup.sh

echo "== cargo fmt --check" >&2
cargo fmt --all -- --check

echo "== cargo clippy (all targets, -D warnings)" >&2
cargo clippy --workspace --all-targets --locked -- -D warnings

echo "== cargo test" >&2
cargo test --workspace --locked

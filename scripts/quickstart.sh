#!/usr/bin/env bash
# The main job on a fresh machine: set up, build, and train the embedded default
# (configs/train.toml: SACMRL on Water Area A crossing encounters, a few minutes on 2 cores),
# which ends by evaluating the policy on 100 unseen maps. Outputs go to runs/default-<time>/.
set -euo pipefail
cd "$(dirname "$0")/.."

./scripts/setup.sh
cargo build --release --locked -p sacmrl
out="runs/default-$(date +%Y%m%d-%H%M%S)"
target/release/sacmrl train --config configs/train.toml --out "$out" "$@"
echo "outputs in $out"

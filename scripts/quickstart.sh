#!/usr/bin/env bash
# The main job on a fresh machine: set up, build, and run the embedded default.
# Currently: simulate the paper's Water Area B with the scripted goal-seeking controller and write
# its trajectory, summary and path diagram to runs/water-area-b/.
set -euo pipefail
cd "$(dirname "$0")/.."

./scripts/setup.sh
cargo build --release --locked -p sacmrl
target/release/sacmrl simulate \
  --scenario configs/scenarios/water-area-b.toml \
  --controller goal-seeking \
  --out runs/water-area-b

#!/usr/bin/env bash
# Copies what the report of `sacmrl experiment paper` reads from the finished pipelines of one
# experiment directory into another, without checkpoints and PNG copies: the stage markers and
# logs, the configs, both training.csv files, every evaluation's eval.json and the high-risk
# path diagram (Fig. 7). About 300 KB per pipeline at the paper's budget.
#
#   scripts/carry-experiment.sh runs/paper docs/results/paper/paper     # check finished ones in
#   scripts/carry-experiment.sh docs/results/paper/paper runs/paper     # and bring them back
#
# An experiment longer than one sitting is run in parts this way: the command skips every stage
# whose `.done` marker is there, so the pipelines brought back are not run again, and
# `--report-only` reports over all of them. Only finished pipelines (all seven stages done) are
# copied: an unfinished one needs its checkpoints to resume.
set -euo pipefail

if [ $# -ne 2 ]; then
  echo "usage: $0 FROM_EXPERIMENT_DIR TO_EXPERIMENT_DIR" >&2
  exit 2
fi
from=$1
to=$2
stages=(train eval-high-risk eval-high-risk-greedy eval-a eval-b-before finetune eval-b)

[ -d "$from/arms" ] || { echo "$from has no arms/ directory" >&2; exit 1; }
mkdir -p "$to"
# Absolute: each pipeline is copied from inside its own directory.
to=$(cd "$to" && pwd)
[ -f "$from/experiment.json" ] && [ ! -f "$to/experiment.json" ] && cp "$from/experiment.json" "$to/"

copied=0
skipped=0
for dir in "$from"/arms/*/seed-*; do
  [ -d "$dir" ] || continue
  finished=1
  for s in "${stages[@]}"; do
    [ -f "$dir/$s.done" ] || finished=0
  done
  rel=${dir#"$from"/}
  if [ "$finished" -eq 0 ]; then
    echo "skip $rel (not finished)" >&2
    skipped=$((skipped + 1))
    continue
  fi
  dest="$to/$rel"
  mkdir -p "$dest"
  (
    cd "$dir"
    for f in ./*.done ./*.log ./*.toml \
      train/training.csv train/config.resolved.toml \
      finetune/training.csv finetune/config.resolved.toml \
      eval-*/eval.json eval-high-risk/map-000.svg; do
      [ -f "$f" ] || continue
      mkdir -p "$dest/$(dirname "$f")"
      cp "$f" "$dest/$f"
    done
  )
  copied=$((copied + 1))
done
echo "copied $copied finished pipeline(s) from $from to $to, skipped $skipped" >&2

#!/usr/bin/env bash
# Commits-to-be of the section 4.1 CPU runs: copies each finished run's explore.json and offline.json from the
# output root of experiments/explore_cpu.sh into experiments/results/explore_cpu_v3/per_run/ (so the runs outlive
# the machine they ran on), then rebuilds explore_cpu_v3's tables, summaries and plots with
# experiments/merge_cpu_seeds.py: the snapshot's seeds (recovered from the committed summaries) plus every run in
# per_run/. Runs nothing; safe while runs are still going (unfinished runs have no explore.json yet).
# Usage: bash experiments/collect_cpu_results.sh [output root of explore_cpu.sh, default runs/explore-cpu]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-runs/explore-cpu}"
PY="${PYTHON:-.venv/bin/python}"
DEST=experiments/results/explore_cpu_v3
for run in "$OUT"/*/*/seed*; do
  [ -f "$run/explore.json" ] || continue
  [ -f "$run/offline.json" ] || [ "$(basename "$(dirname "$run")")" = drq ] || continue  # offline phase not done
  rel="${run#"$OUT"/}"
  mkdir -p "$DEST/per_run/$rel"
  cp "$run/explore.json" "$DEST/per_run/$rel/"
  [ -f "$run/offline.json" ] && cp "$run/offline.json" "$DEST/per_run/$rel/"
done
"$PY" experiments/merge_cpu_seeds.py --runs "$DEST/per_run" --snapshot 3523a79 --out "$DEST" > /dev/null
ls "$DEST"

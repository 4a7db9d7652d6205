#!/usr/bin/env bash
# The section 4.1 experiment at CPU scale (preset cpu: 60k env steps per run, 3 seeds), on both cores.
# Resumable: every run checkpoints every 10k steps; run this again after a stop and it continues
# (finished runs are skipped). Two workers, each a queue ordered by what the issue's goals need first.
# Results: $OUT/single_table.md, $OUT/multi_table.md, *_summary.json, *.png.
# Usage: bash experiments/explore_cpu.sh [output root, default runs/explore-cpu]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-runs/explore-cpu}"
PY="${PYTHON:-.venv/bin/python}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
mkdir -p "$OUT"
run() { "$PY" -m cli.main explore --preset cpu --out "$OUT" --resume "$@"; }
single() { run --scenes single --variants "$1" --seeds "$2"; }
multi() { run --scenes multi --variants "$1" --seeds "$2"; }
(
  single "0,1,0;0,0,1" 0; single "0,1,0" 1; single "1,0,0" 0; multi "0,1,0" 0; single "1,1,0" 0
  multi "1,1,0" 1; single "0,1,0" 2; single "1,0,0" 2; single "drq" 0; multi "0,1,0" 2
) >> "$OUT/worker1.log" 2>&1 &
(
  single "random" 0,1,2; multi "random" 0,1,2; single "0,0,1" 1; single "1,0,0" 1; multi "1,1,0" 0
  multi "0,1,0" 1; single "0,0,1" 2; single "1,1,0" 1; single "1,1,0" 2; multi "1,1,0" 2; single "drq" 1,2
) >> "$OUT/worker2.log" 2>&1 &
wait
single "0,1,0;1,1,0;1,0,0;0,0,1;random;drq" 0,1,2
multi "0,1,0;1,1,0;random" 0,1,2

#!/usr/bin/env bash
# Short CPU version of the section 4.1 experiment (a few minutes, no download):
# reward-free exploration with (0,1,0), (1,0,0) and random actions in explore/single,
# then offline SAC on the relabelled buffers; prints the table and the PNG paths.
# Usage: bash experiments/explore_short.sh [output root, default runs/explore-short]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-runs/explore-short}"
PY="${PYTHON:-.venv/bin/python}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
"$PY" -m cli.main explore --preset short --out "$OUT" --overwrite
"$PY" -m cli.main offline --preset short --out "$OUT"
echo "plots and table: $OUT (single_interaction.png, single_offline_return.png, table.md)"

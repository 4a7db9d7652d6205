#!/usr/bin/env bash
# Copies the finished runs' tables, summaries and plots of experiments/explore_cpu.sh into
# experiments/results/explore_cpu_v3/ (runs nothing; safe while runs are still going).
# Usage: bash experiments/collect_cpu_results.sh [output root of explore_cpu.sh, default runs/explore-cpu]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-runs/explore-cpu}"
PY="${PYTHON:-.venv/bin/python}"
DEST=experiments/results/explore_cpu_v3
"$PY" -m cli.main explore --preset cpu --out "$OUT" --summary-only > /dev/null
mkdir -p "$DEST"
for f in single_table.md multi_table.md single_summary.json multi_summary.json single_pad_contact.png \
         single_gain_contact_vs_free.png multi_pad_contact.png multi_gain_contact_vs_free.png; do
  [ -f "$OUT/$f" ] && cp "$OUT/$f" "$DEST/$f"
done
ls "$DEST"

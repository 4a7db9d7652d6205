#!/usr/bin/env bash
# The main job (a few minutes on 2 CPU cores, no download): tactile curiosity against random actions.
# Reward-free exploration of explore/single with omega = (0,1,0) and with uniform random actions,
# 2 seeds each, 4000 steps, the hand starting right above the cube (a cheap problem); then offline
# SAC on each relabelled buffer. Prints the table, where the plots are, and the information gain
# on pad contact against free space (the mechanism). The CPU-scale result is experiments/explore_cpu.sh.
# Usage: bash experiments/explore_short.sh [output root, default runs/explore-short]
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${1:-runs/explore-short}"
PY="${PYTHON:-.venv/bin/python}"
export MUJOCO_GL="${MUJOCO_GL:-egl}"
mkdir -p "$OUT"
# one worker per core, one seed each; then a last call that finds nothing left to run and prints the table
for seed in 0 1; do
  "$PY" -m cli.main explore --preset short --out "$OUT" --overwrite --seeds "$seed" > "$OUT/worker$seed.log" 2>&1 &
done
wait || { cat "$OUT"/worker*.log >&2; exit 1; }
"$PY" -m cli.main explore --preset short --out "$OUT" --resume
"$PY" - "$OUT" <<'PY'
import json, sys
s = json.load(open(f"{sys.argv[1]}/single_summary.json"))["scenes"]["single"]["variants"]
t = s["0,1,0"]["modalities"]["tactile"]
print("\nWhat to look for:")
print(f"  pad contact over the last 20% of steps: tactile (0,1,0) {s['0,1,0']['pad_contact_frequency'][0]:.3f}, "
      f"random {s['random']['pad_contact_frequency'][0]:.3f}")
print(f"  tactile disagreement ||sigma^iota|| on pad contact {t['sigma_contact'][0]:.3f} vs free space "
      f"{t['sigma_free'][0]:.3f} ({t['sigma_contact'][0] / t['sigma_free'][0]:.1f}x); "
      f"information gain {t['gain_contact'][0]:.2f} vs {t['gain_free'][0]:.2f}")
print(f"  summary: {sys.argv[1]}/single_summary.json (keys pad_contact_frequency, modalities.tactile.sigma_contact, "
      f"sigma_free); plots: {sys.argv[1]}/single_pad_contact.png, single_gain_contact_vs_free.png")
PY

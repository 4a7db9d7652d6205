#!/usr/bin/env bash
# The tactile corruption study of issue 14 (section 1), resumable; every result lands in experiments/results/noise_study/.
#  1. exploration: pad-contact frequency of (0,1,0) exploration against random under each tactile corruption, at
#     the main job's budget (preset short: explore/single, 4000 steps, the hand starting above the cube, seeds
#     0,1,2), one output root per condition under $OUT (default /work/noise-runs; a re-run skips finished runs);
#  2. bench: benchmarks/tactile_noise_gain.py, sigma^iota contact/free and the AUC per Gaussian level, raw and
#     behind the calibrated deadband denoiser (denoise=4), seeds 0,1,2 (rows in gain_rows.json; a few minutes
#     per level and arm on 2 busy cores);
#  3. table: the Markdown + CSV table and the figure from 1 and 2 (experiments/results/noise_study/make_table.py).
# Usage: bash experiments/noise_study.sh                 (all three)
#        bash experiments/noise_study.sh explore [COND...] (conditions: see SPEC below; default all)
#        bash experiments/noise_study.sh bench | table
set -euo pipefail
cd "$(dirname "$0")/.."
OUT="${OUT:-/work/noise-runs}"
PY="${PYTHON:-.venv/bin/python}"
SEEDS="${SEEDS:-0,1,2}"
RESULTS=experiments/results/noise_study
export MUJOCO_GL="${MUJOCO_GL:-egl}"
# condition name -> --tactile-noise spec (denoise=4: the calibrated deadband of tasks/tactile_noise.py)
declare -A SPEC=(
  [clean]="none"
  [g0.01]="gaussian=0.01"
  [g0.03]="gaussian=0.03"
  [g0.1]="gaussian=0.1"
  [g0.03+dn4]="gaussian=0.03,denoise=4"
  [g0.1+dn4]="gaussian=0.1,denoise=4"
  [drift0.003]="drift=0.003:step"
  [drift0.003+dn4]="drift=0.003:step,denoise=4"
  [dead0.25]="dead=0.25"
)
CONDITIONS=(clean g0.01 g0.03 g0.1 g0.03+dn4 g0.1+dn4 drift0.003 drift0.003+dn4 dead0.25)

explore() {
  for name in "${@:-${CONDITIONS[@]}}"; do
    [[ -n "${SPEC[$name]+x}" ]] || { echo "unknown condition $name; known: ${CONDITIONS[*]}" >&2; exit 2; }
    mkdir -p "$OUT/$name"
    echo "== $name: --tactile-noise ${SPEC[$name]}"
    "$PY" -m cli.main explore --preset short --scenes single --variants "0,1,0;random" --seeds "$SEEDS" \
      --tactile-noise "${SPEC[$name]}" --out "$OUT/$name" --resume > "$OUT/$name/explore.log" 2>&1 \
      || { tail -20 "$OUT/$name/explore.log" >&2; exit 1; }
  done
}

bench() {
  mkdir -p "$RESULTS"
  "$PY" benchmarks/tactile_noise_gain.py --levels "${LEVELS:-0,0.01,0.03,0.1}" --denoise 0,4 --seeds "$SEEDS" \
    --json "$RESULTS/gain_rows.json" | tee "$RESULTS/tactile_noise_gain.txt"
}

table() {
  "$PY" "$RESULTS/make_table.py" --runs "$OUT" --gain "$RESULTS/gain_rows.json" --out "$RESULTS"
}

case "${1:-all}" in
  explore) shift; explore "$@" ;;
  bench) bench ;;
  table) table ;;
  all) explore; bench; table ;;
  *) echo "usage: bash experiments/noise_study.sh [explore [COND...] | bench | table]" >&2; exit 2 ;;
esac

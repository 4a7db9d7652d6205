#!/usr/bin/env bash
# Sets up ./.venv if needed, then runs the main job on its embedded default
# (no download from the Hub): a short CPU run of the from-scratch tactile
# exploration experiment (paper section 4.1). Extra arguments go to it
# (the output root, default runs/explore-short).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
cd "$root"
PYTHON="$root/.venv/bin/python" exec bash "$root/experiments/explore_short.sh" "$@"

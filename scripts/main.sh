#!/usr/bin/env bash
# Sets up ./.venv if needed, then runs the main job on its embedded default
# (no download from the Hub). Extra arguments go to the job.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
cd "$root"
exec "$root/.venv/bin/python" benchmarks/learner_throughput.py "$@"

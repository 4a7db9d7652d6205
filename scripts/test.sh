#!/usr/bin/env bash
# Sets up ./.venv if needed, then runs the whole test suite, one pytest-xdist worker per core (each with one torch
# thread; TACEX_TEST_WORKERS=N sets the count, 0 runs in this process). Extra arguments go to pytest.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
source "$root/scripts/bootstrap.sh"
cd "$root"
exec "$root/.venv/bin/python" -m pytest -n "${TACEX_TEST_WORKERS:-auto}" "$@"

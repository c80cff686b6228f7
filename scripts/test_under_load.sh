#!/usr/bin/env bash
# The test suite on a deliberately noisy host: N busy processes (default 3, on this
# 2-core machine) and one that bursts 200 ms of every 500, beside the tests, to find
# timing assumptions before a shared CI machine does (bounds on single samples' timing,
# queue depths, anything that holds only on an idle host).
#   scripts/test_under_load.sh [N_BUSY] [pytest args...]
# Exit code: the test command's. The load processes are stopped on exit.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
N="${1:-3}"
shift || true
# shellcheck source=/dev/null
source "$ROOT/scripts/busy_load.sh"
start_load "$N"
echo "[load] $N busy processes and one bursting (pids ${_load_pids[*]})" >&2
"$ROOT/ros2_ws/test.sh" "$@"

#!/usr/bin/env bash
# Lock-step runs on a deliberately busy host: a lock-step run has no deadline, so whatever
# the load, its bag must hold every sample of every stamped topic. Starts N_BUSY busy
# processes and one that bursts (as scripts/test_under_load.sh does), then RUNS lock-step
# launches of the shipped parallel controller, DURATION evaluated seconds each, and checks
# each bag with `rail bag info`: complete, and for every stamped topic the samples present
# equal the samples expected from the run's grid.
#   scripts/lockstep_under_load.sh [RUNS=10] [N_BUSY=2] [DURATION=10]
# Exit code: 0 when every run ended OK and every bag is complete, else 1.
set -uo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
RUNS="${1:-10}"
N="${2:-2}"
DURATION="${3:-10}"
"$ROOT/ros2_ws/setup.sh" >/dev/null
# shellcheck source=/dev/null
source "$ROOT/ros2_ws/env.sh"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-61}"
out="$(mktemp -d /tmp/rail_lockstep_load_XXXXXX)"
# shellcheck source=/dev/null
source "$ROOT/scripts/busy_load.sh"
start_load "$N"
echo "[load] $N busy processes and one bursting; $RUNS lock-step runs of ${DURATION} s; bags in $out"
# every stamped topic (those with a sample grid) holds every sample of the grid
CHECK='
import json, sys
d = json.load(sys.stdin)
stamped = [t for t in d["topics"] if t.get("samples")]
short = ["%s %d/%d" % (t["topic"], t["samples"]["present"], t["samples"]["expected"])
         for t in stamped if t["samples"]["present"] != t["samples"]["expected"]]
n = sum(t["samples"]["present"] for t in stamped)
e = sum(t["samples"]["expected"] for t in stamped)
print("complete %s, %d stamped topics, samples %d of %d%s"
      % (d["complete"], len(stamped), n, e, ", short: %s" % short if short else ""))
sys.exit(0 if d["complete"] and not short else 1)'
failed=0
for i in $(seq "$RUNS"); do
  bag="$out/run_$i.mcap"
  last="$("$ROOT/ros2_ws/launch.sh" --mode lockstep --duration "$DURATION" \
          --controller "$ROOT/ros2_ws/controllers/best-parallel.json" --bag "$bag" 2>&1 | tail -1)"
  if ! line="$(rail bag info "$bag" --json | python3 -c "$CHECK")"; then
    failed=1
  fi
  [[ "$last" == *"result: OK"* ]] || failed=1
  echo "run $i: ${last#\[launch\] } | $line | load $(cut -d' ' -f1 /proc/loadavg)"
done
[ "$failed" = 0 ] && echo "every run OK and every bag complete" || echo "FAILED: see above"
exit "$failed"

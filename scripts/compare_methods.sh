#!/usr/bin/env bash
# Every design method side by side on the FULL model (Table 9.2 criteria): designs each
# registered method with its default weights, then evaluates them and the shipped
# controllers over speeds and track levels in one `rail evaluate` sweep, each controller in
# the scenario it was made for (best-scenario1: scenario 1, the others: parallel).
#   scripts/compare_methods.sh [OUT_DIR] [SPEEDS] [SPECTRA] [RAIL_EVALUATE_OPTION...]
# Defaults: out/methods, 80,120,160,200 km/h, erri-low,erri-high. Options after the third
# argument go to `rail evaluate`, e.g. `--workers 2` (a local Dask cluster) or
# `--scheduler tcp://HOST:8786` (a running one), `--no-cache`. Writes table.txt into
# OUT_DIR (not committed).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:-$ROOT/out/methods}"
SPEEDS="${2:-80,120,160,200}"
SPECTRA="${3:-erri-low,erri-high}"
shift $(( $# < 3 ? $# : 3 ))
"$ROOT/ros2_ws/setup.sh" >/dev/null
source "$ROOT/ros2_ws/env.sh"
mkdir -p "$OUT"
files=()
for m in $(python -c "from rail_core.control.registry import method_names; print(' '.join(method_names()))"); do
  echo "[compare] design $m" >&2
  rail design --method "$m" --out "$OUT/$m.json" >/dev/null
  files+=("$OUT/$m.json")
done
for c in best-parallel skyhook-robust skyhook-allspeeds best-scenario1; do
  files+=("$ROOT/ros2_ws/controllers/$c.json")
done
list="$(IFS=,; echo "${files[*]}")"
rail evaluate --controller "$list" --speed "$SPEEDS" --spectrum "$SPECTRA" "$@" \
  | tee "$OUT/table.txt"
echo "[compare] table: $OUT/table.txt" >&2

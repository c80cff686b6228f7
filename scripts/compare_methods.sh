#!/usr/bin/env bash
# Every design method side by side on the FULL model (issue: control design, Table 9.2
# criteria): designs each registered method with its default weights, then evaluates them
# and the shipped controllers over speeds and track levels in one `rail evaluate` call.
#   scripts/compare_methods.sh [OUT_DIR] [SPEEDS] [SPECTRA]
# Defaults: out/methods, 80,120,160,200 km/h, erri-low,erri-high. Writes table.txt and
# results.json into OUT_DIR (not committed).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
OUT="${1:-$ROOT/out/methods}"
SPEEDS="${2:-80,120,160,200}"
SPECTRA="${3:-erri-low,erri-high}"
"$ROOT/ros2_ws/setup.sh" >/dev/null
source "$ROOT/ros2_ws/env.sh"
mkdir -p "$OUT"
files=()
for m in $(python -c "from rail_core.control.registry import method_names; print(' '.join(method_names()))"); do
  echo "[compare] design $m" >&2
  rail design --method "$m" --out "$OUT/$m.json" >/dev/null
  files+=("$OUT/$m.json")
done
for c in best-parallel skyhook-robust skyhook-allspeeds; do
  files+=("$ROOT/ros2_ws/controllers/$c.json")
done
list="$(IFS=,; echo "${files[*]}")"
rail evaluate --controller "$list" --scenario parallel --speed "$SPEEDS" --spectrum "$SPECTRA" \
  | tee "$OUT/table.txt"
rail evaluate --controller "$ROOT/ros2_ws/controllers/best-scenario1.json" --scenario 1 \
  --speed "$SPEEDS" --spectrum "$SPECTRA" | tee -a "$OUT/table.txt"
echo "[compare] table: $OUT/table.txt" >&2

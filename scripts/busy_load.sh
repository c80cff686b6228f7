# Sourced by the under-load scripts: start_load N starts N busy processes and one that
# bursts 200 ms of every 500 (the load a shared CI machine puts beside a run), and stops
# them when the sourcing script exits.
start_load() {
  _load_pids=()
  trap 'kill "${_load_pids[@]}" 2>/dev/null' EXIT
  for _ in $(seq "$1"); do
    python3 -c 'while True: pass' &
    _load_pids+=($!)
  done
  python3 -c '
import time
while True:
    t = time.monotonic()
    while time.monotonic() - t < 0.2:
        pass
    time.sleep(0.3)' &
  _load_pids+=($!)
}

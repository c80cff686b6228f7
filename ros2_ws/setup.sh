#!/usr/bin/env bash
# One-command set-up of the workspace on a fresh Debian 12 / Python 3.11 machine.
#
#   ./ros2_ws/setup.sh          creates .venv at the repository root, installs the pinned
#                               dependencies (ROS 2 Jazzy from the ros-jazzy-* wheels, the
#                               scientific stack) and our packages, then checks that a real
#                               rclpy publisher and subscriber exchange a message.
#
# Idempotent: when nothing it depends on changed since the last successful run it only
# re-runs the quick import check (a few seconds).  Set RAIL_FORCE_SETUP=1 to redo it all.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/.." && pwd)"
venv="$root/.venv"
stamp="$venv/.rail-setup-stamp"
python="${RAIL_PYTHON:-python3}"

log() { printf '[setup] %s\n' "$*"; }

if ! command -v "$python" >/dev/null 2>&1; then
    log "no $python on PATH: installing python3 from Debian's packages"
    apt-get update -qq && apt-get install -y -qq python3 python3-venv python3-dev
fi
pyver="$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])')"
if [ "$pyver" != "3.11" ]; then
    log "warning: Python $pyver found; the ros-jazzy-* wheels are built for 3.11"
fi

# Everything that decides what gets installed goes into the stamp.
digest="$( (cat "$here/requirements.txt"; \
            for p in "$root"/src/*/; do cat "$p/setup.py" "$p/package.xml" 2>/dev/null; done; \
            echo "$pyver") | sha256sum | cut -d' ' -f1)"

# Our packages are installed editable: their bytecode is written where Python runs them,
# unless PYTHONDONTWRITEBYTECODE is set (then every process would compile them anew, about
# 0.25 s per `rail` command). Written here once, brought up to date on every run (a source
# newer than its .pyc is recompiled; the others are left).
compile_sources() {
    PYTHONDONTWRITEBYTECODE= "$venv/bin/python" -m compileall -q "$root"/src/*/ >/dev/null || \
        log "warning: could not write the bytecode of src/ (read-only checkout?)"
}

if [ -z "${RAIL_FORCE_SETUP:-}" ] && [ -f "$stamp" ] && [ "$(cat "$stamp")" = "$digest" ] \
   && "$venv/bin/python" -c 'import rclpy, rail_core' >/dev/null 2>&1; then
    compile_sources
    log "up to date ($venv)"
    exit 0
fi

if [ ! -x "$venv/bin/python" ]; then
    if ! "$python" -m venv "$venv" 2>/dev/null; then
        log "python venv module missing: installing python3-venv"
        apt-get update -qq && apt-get install -y -qq python3-venv
        "$python" -m venv "$venv"
    fi
    log "created $venv"
fi
if ! "$venv/bin/python" -m pip --version >/dev/null 2>&1; then
    # a venv whose creation was cut short (Ctrl-C, a full disk) has python but no pip
    log "$venv has no pip (an interrupted set-up?): creating it anew"
    "$python" -m venv --clear "$venv"
fi

pip=("$venv/bin/python" -m pip --disable-pip-version-check -q)
log "installing pinned dependencies from ros2_ws/requirements.txt"
"${pip[@]}" install -r "$here/requirements.txt"

log "installing our packages (editable)"
for pkg in "$root"/src/*/; do
    [ -f "$pkg/setup.py" ] || continue
    # --use-pep517: the ament_python setup.cfg [develop] script_dir option breaks the legacy
    # "setup.py develop" path with current setuptools; PEP 660 editable installs work.
    "${pip[@]}" install --no-deps --no-build-isolation --use-pep517 -e "$pkg"
done

compile_sources

log "self-check: rclpy publisher -> subscriber over DDS on loopback"
# shellcheck source=/dev/null
source "$here/env.sh"
ROS_DOMAIN_ID="${RAIL_SELFCHECK_DOMAIN:-42}" "$venv/bin/python" "$here/selfcheck.py"

echo "$digest" > "$stamp"
log "done: activate with 'source ros2_ws/env.sh'"

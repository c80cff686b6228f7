#!/usr/bin/env bash
# Run the online stack: simulator, controller and recorder as separate ROS 2 processes.
#
#   ros2_ws/launch.sh [--mode realtime|lockstep] [--duration S] [--params FILE]
#                     [--controller FILE] [--passive] [--bag PATH] [--no-record]
#
# Stops after --duration simulated seconds (default 10) and prints the bag path.
set -euo pipefail
here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
# shellcheck source=/dev/null
source "$here/env.sh"
exec python -m rail_bringup.launcher "$@"

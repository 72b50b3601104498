#!/usr/bin/env bash
# `make demo`: shows the workspace working end to end on a bundled bag.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
. tools/env.sh
echo "== cmlf_ros executables (ros2 pkg executables cmlf_ros)"
ros2 pkg executables cmlf_ros
echo "== cmlf_msgs over DDS: one filled message of every type, publisher and subscriber processes"
python test/helpers/msg_exchange.py pub 1 & pub=$!
python test/helpers/msg_exchange.py sub 1 | python -c 'import json,sys; r=json.loads(sys.stdin.read().splitlines()[-1]); [print("  %-20s %s" % (k, v or "all fields equal")) for k,v in r.items()]'
kill -INT $pub 2>/dev/null || true; wait $pub 2>/dev/null || true

#!/usr/bin/env bash
# `make demo`: the whole pipeline on a bundled bag. Replays the episode at max rate
# through superquadric_node, mask_projector_node, tactile_restructurer_node and
# filter_node, records /object_properties, then prints the belief per step, the
# final estimate vs ground truth, and writes a PNG of the belief.
#   DEMO_BAG=bags/<name> make demo      another bundled (or your own) episode
#   DEMO_RATE=1 make demo               replay in real time (33 s) instead of max rate
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$ROOT"
. tools/env.sh
BAG="${DEMO_BAG:-bags/hexagonal_prism_h175_t4__c05__r0}"
RATE="${DEMO_RATE:-0}"
OUT="${DEMO_OUT:-out/demo}"
mkdir -p "$OUT"
echo "== cmlf_ros executables (ros2 pkg executables cmlf_ros)"
ros2 pkg executables cmlf_ros | tr '\n' ' '; echo
echo "== pipeline: replay $BAG (rate ${RATE}, 0 = max) through all nodes, recording /object_properties"
SECONDS=0
ros2 run cmlf_ros pipeline --bag "$BAG" --rate "$RATE" --record "$OUT/beliefs"  \
  > "$OUT/pipeline.log" 2>&1 || { tail -40 "$OUT/pipeline.log"; echo "demo: pipeline failed (log: $OUT/pipeline.log)"; exit 1; }
echo "   pipeline finished in ${SECONDS} s (log: $OUT/pipeline.log)"
echo "== belief per step (every 5th step; obs: V vision fused, T touch fused)"
ros2 run cmlf_ros belief_report "$OUT/beliefs" --truth "$BAG" --every 5 --png "$OUT/belief.png"

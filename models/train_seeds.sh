#!/usr/bin/env bash
# Extra seeds for the paper-faithful Table 1 (models/eval/seeds, docs/evaluation.md):
#   bash models/train_seeds.sh              # JOBS=5 runs at a time, 1 thread each, logs in runs/seeds/*.log
# Seed 0 of w-cm, wo-cm and joint is the shipped model; every other (variant, seed) is trained
# here with the shipped hyper-parameters. There is no time box: annealing and the cross-modal
# switch-on follow step progress only, as they did for the shipped runs (each finished its 40
# epochs inside its 40-minute box, so wall-time progress never led). About 75 min on 2 cores.
# Dataset: the one of models/train_all.sh (data/cmlf_ds).
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/env.sh
export PYTHONPATH=src/cmlf_ros${PYTHONPATH:+:$PYTHONPATH}
DATA=${DATA:-data/cmlf_ds}
EPOCHS=${EPOCHS:-40}
JOBS=${JOBS:-5}
OUT=runs/seeds
mkdir -p "$OUT"
COMMON="--data $DATA --preset small --epochs $EPOCHS --batch-size 8 --lr 2e-3 --recon-frac 0.34 --threads 1 --no-progress"
# name variant seed extra... ; the four Table 1 variants first, the early switch-on last
jobs_list() {
  for s in 1 2; do
    for v in w-cm wo-cm joint baseline; do echo "$v-s$s $v $s"; done
  done
  echo "baseline-s0 baseline 0"
  for s in 0 1 2; do echo "w-cm-early-s$s w-cm $s --cm-switch-frac 0.10"; done
}
train_one() {  # name variant seed extra...
  local name=$1 variant=$2 seed=$3; shift 3
  [ -f "$OUT/$name/model/config.json" ] && { echo "$name: done already"; return 0; }
  local resume=()
  [ -f "$OUT/$name/checkpoint.pt" ] && resume=(--resume)  # an interrupted run goes on where it stopped
  python -m cmlf_ros.training.trainer $COMMON "${resume[@]}" --variant "$variant" --seed "$seed" --out "$OUT/$name" \
    --export "$OUT/$name/model" --model-id "cmlf_$name" "$@" > "$OUT/$name.log" 2>&1
  echo "$name: $(tail -n 1 "$OUT/$name.log")"
}
export -f train_one
export COMMON OUT
jobs_list | xargs -P "$JOBS" -L 1 bash -c 'train_one "$@"' _

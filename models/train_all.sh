#!/usr/bin/env bash
# Exact commands that produced the shipped models (run from the repo root).
#   bash models/train_all.sh            # all runs in parallel, 1 thread each, logs in runs/*.log
# Dataset: python -m cmlf_ros.training.build_dataset --out data/cmlf_ds --configs-per-object 6 --reps 1 \
#            --surprise-configs 4 --workers 2
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/env.sh
export PYTHONPATH=src/cmlf_ros${PYTHONPATH:+:$PYTHONPATH}
DATA=${DATA:-data/cmlf_ds}
EPOCHS=${EPOCHS:-40}
MAXMIN=${MAXMIN:-40}
# Time-boxed: the 2 cores are shared (5 runs here + other work), so annealing / switch-on follow
# max(step progress, wall-time progress over MAXMIN minutes) and each run stops after the epoch that
# passes MAXMIN minutes; the epochs reached are in each model card.
COMMON="--data $DATA --preset small --epochs $EPOCHS --batch-size 8 --lr 2e-3 --recon-frac 0.34 --seed 0 --threads 1 --no-progress --max-minutes $MAXMIN --schedule-minutes $MAXMIN"
mkdir -p runs
run() {  # name variant nice extra...
  local name=$1 variant=$2 nicev=$3; shift 3
  nohup nice -n "$nicev" python -m cmlf_ros.training.trainer $COMMON --variant "$variant" --out "runs/$name" "$@" \
    > "runs/$name.log" 2>&1 &
  echo "$name pid $!"
}
run w-cm w-cm 0 --export models/cmlf_w-cm --model-id cmlf_w-cm
run wo-cm wo-cm 0 --export models/cmlf_wo-cm --model-id cmlf_wo-cm
run joint joint 0 --export models/cmlf_joint --model-id cmlf_joint
run baseline baseline 10 --export runs/baseline/model --model-id cmlf_baseline
run w-cm-early w-cm 0 --cm-switch-frac 0.10 --export runs/w-cm-early/model --model-id cmlf_w-cm_early10
wait

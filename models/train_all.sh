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
# The published belief's evidence read-out (docs/belief.md): seconds, after the datasets:
#   python -m cmlf_ros.training.build_dataset --out data/belief_train --configs-per-object 2 --reps 1 \
#     --max-surprise 0 --random-objects 160 --random-seed 1 --seed 0 --workers 2
#   python -m cmlf_ros.training.build_dataset --out data/belief_train2 --max-objects 1 --configs-per-object 1 \
#     --reps 1 --max-surprise 0 --random-objects 200 --random-seed 3 --seed 3 --workers 2
#   python -m cmlf_ros.training.build_dataset --out data/belief_eval --configs-per-object 1 --reps 1 \
#     --surprise-configs 4 --random-objects 48 --random-seed 202 --seed 101 --workers 2
# and across rigs (docs/rigs.md): every trial on its own random rig, for the read-out, and six
# unseen rigs of 30 unseen episodes each for models/evaluate_all.sh:
#   python -m cmlf_ros.training.build_dataset --out data/rig_train --configs-per-object 1 --reps 1 \
#     --max-surprise 0 --random-objects 160 --random-seed 11 --seed 11 --rig random --rig-seed 1000 --workers 2
#   python -m cmlf_ros.training.build_dataset --out data/rig_eval --configs-per-object 1 --reps 1 \
#     --surprise-configs 4 --random-objects 81 --random-seed 404 --seed 505 --rig random --rig-seed 5000 \
#     --episodes-per-rig 30
#   python -m cmlf_ros.training.build_dataset --out data/rig_groups --max-objects 20 --configs-per-object 1 \
#     --reps 1 --max-surprise 0 --random-objects 60 --random-seed 808 --seed 809 --rig random --rig-seed 9000 \
#     --episodes-per-rig 20
#   for k in gain offset camera rate clock; do python -m cmlf_ros.training.build_dataset \
#     --out data/rig_kind_$k --max-objects 10 --configs-per-object 1 --reps 1 --max-surprise 2 \
#     --surprise-configs 2 --random-objects 16 --random-seed 606 --seed 607 --rig random:$k \
#     --rig-seed 7000 --episodes-per-rig 6; done
BELIEF_DATA=${BELIEF_DATA:-data/belief_train data/belief_train2 data/rig_train}
# means on every dataset (texture read through the scene references, so in the nominal camera's
# levels on every rig), the std on the randomised rigs, the calibration's shrinkage from
# data/rig_groups (docs/rigs.md)
BELIEF_FIT=(--std-data data/rig_train --rig-groups data/rig_groups)
for m in cmlf_w-cm cmlf_wo-cm cmlf_joint; do
  python -m cmlf_ros.training.fit_belief --data $BELIEF_DATA "${BELIEF_FIT[@]}" --model "models/$m" --no-progress
done
# ablation models of models/evaluate_all.sh: the prior refit with decorrelated objects, and the
# evidence read-out fitted on aligned objects only
rm -rf runs/w-cm-decor runs/w-cm-aligned-ev
cp -r models/cmlf_w-cm runs/w-cm-decor && rm -f runs/w-cm-decor/belief.*
python -m cmlf_ros.training.refit_alignment --data data/belief_train --model runs/w-cm-decor
cp -r models/cmlf_w-cm runs/w-cm-aligned-ev
python -m cmlf_ros.training.fit_belief --data $BELIEF_DATA "${BELIEF_FIT[@]}" --model runs/w-cm-aligned-ev --aligned-only \
  --no-progress

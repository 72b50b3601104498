#!/usr/bin/env bash
# Table 1 and the model cards for the models of models/train_all.sh (run from the repo root).
#   bash models/evaluate_all.sh           # writes models/eval/*, models/eval/belief/*, models/cmlf_*/MODEL_CARD.md
set -euo pipefail
cd "$(dirname "$0")/.."
. tools/env.sh
export PYTHONPATH=src/cmlf_ros${PYTHONPATH:+:$PYTHONPATH}
DATA=${DATA:-data/cmlf_ds}
MODELS="models/cmlf_joint models/cmlf_wo-cm models/cmlf_w-cm"
[ -f runs/baseline/model/config.json ] && MODELS="runs/baseline/model $MODELS"
EARLY=()
[ -f runs/w-cm-early/model/config.json ] && EARLY=(--early-model runs/w-cm-early/model)
python -m cmlf_ros.training.evaluate --data "$DATA" --out models/eval --threads 2 --models $MODELS "${EARLY[@]}"
# the published belief on unseen seeds, three object sets (docs/belief.md); needs data/belief_eval
# and runs/w-cm-decor + runs/w-cm-aligned-ev from models/train_all.sh
BELIEF_EVAL=${BELIEF_EVAL:-data/belief_eval}
python -m cmlf_ros.training.evaluate_belief --data "$BELIEF_EVAL" --model models/cmlf_w-cm \
  --decorrelated-prior runs/w-cm-decor --aligned-evidence runs/w-cm-aligned-ev --out models/eval/belief
# the belief on unseen random rigs, uncalibrated and calibrated with N episodes (docs/rigs.md)
if [ -d data/rig_eval ]; then
  python -m cmlf_ros.training.evaluate_rigs --rigs data/rig_eval --nominal "$BELIEF_EVAL" --model models/cmlf_w-cm \
    --kinds data/rig_kind_gain data/rig_kind_offset data/rig_kind_camera data/rig_kind_rate data/rig_kind_clock \
    --out models/eval/rigs
fi
# Table 1 over training seeds (models/train_seeds.sh), paired tests and the paper's four findings
SEEDS=(models/cmlf_w-cm models/cmlf_wo-cm models/cmlf_joint)
for d in runs/seeds/*-s[0-9]/model; do
  case "$d" in *w-cm-early*) ;; *) [ -f "$d/config.json" ] && SEEDS+=("$d") ;; esac
done
EARLY_SEEDS=()
for d in runs/seeds/w-cm-early-s[0-9]/model; do [ -f "$d/config.json" ] && EARLY_SEEDS+=("$d"); done
python -m cmlf_ros.training.evaluate_seeds --data "$DATA" --out models/eval/seeds --models "${SEEDS[@]}" \
  --early-models "${EARLY_SEEDS[@]}"
python models/make_cards.py --data "$DATA" --eval models/eval --runs runs

#!/usr/bin/env bash
# Table 1 and the model cards for the models of models/train_all.sh (run from the repo root).
#   bash models/evaluate_all.sh           # writes models/eval/*, models/cmlf_*/MODEL_CARD.md, acceptance.json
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
python models/make_cards.py --data "$DATA" --eval models/eval --runs runs

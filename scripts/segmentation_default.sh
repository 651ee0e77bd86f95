#!/usr/bin/env bash
# Segmentation at the default preset, from nothing: compound validation and test videos of
# every suite, the two phase predictors (calibrated on the validation videos), their
# evaluation beside the time-only and UVD-style baselines, and the paper's end-to-end net
# at the same time budget. Each stage's wall time goes to results/segmentation_times.json.
#
#   bash scripts/segmentation_default.sh                      # every stage (each skips what is done)
#   STAGE=phase bash scripts/segmentation_default.sh          # data | phase | paper | evaluate
#   bash scripts/segmentation_default.sh --out results/segmentation_times.json
#
# The two embodiments train side by side, one thread each (THREADS=1), so each stage time is
# one embodiment's on one core. PAPER_MINUTES (default 15) is the paper net's budget per
# embodiment: about what the cached path takes. Training resumes when killed (rerun).
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
THREADS=${THREADS:-1}
PAPER_MINUTES=${PAPER_MINUTES:-15}
DATA=data/default_train.h5
TIMES=results/segmentation_times.json
if [[ ${1:-} == --out ]]; then TIMES=$2; fi
SUITES="order-fulfillment-1 order-fulfillment-2 order-fulfillment-3 serving-same serving-different"

SCRIPT=scripts/segmentation_default.sh
# shellcheck source=scripts/timed.sh
source scripts/timed.sh

val_args() { for s in $SUITES; do echo "--$1 data/${s}_val.h5"; done; }
test_args() { for s in $SUITES; do echo "--data data/${s}_test.h5"; done; }

if [[ $STAGE == all || $STAGE == data ]]; then
  [[ -f $DATA ]] || timed data $OHIL generate primitives --preset default --split train --out $DATA --workers 2
  for s in $SUITES; do
    [[ -f data/${s}_val.h5 ]] || timed "data_${s}_val" $OHIL generate compound --suite "$s" --split validation --out "data/${s}_val.h5"
    [[ -f data/${s}_test.h5 ]] || timed "data_${s}_test" $OHIL generate compound --suite "$s" --split test --out "data/${s}_test.h5"
  done
fi

phase() {  # phase NAME EMBODIMENT [OPTIONS...]: train runs/NAME (calibrated), keep its best.pt as checkpoints/NAME.pt
  local name=$1 embodiment=$2
  shift 2
  [[ -f checkpoints/$name.pt ]] && return 0
  local resume=""
  [[ -f runs/$name/last.pt || -f runs/$name/body/last.pt ]] && resume=--resume
  timed "train_$name" $OHIL train phase --data $DATA --embodiment "$embodiment" --preset default --out "runs/$name" \
    --threads "$THREADS" $(val_args calibrate) "$@" $resume
  cp "runs/$name/best.pt" "checkpoints/$name.pt"
}

if [[ $STAGE == all || $STAGE == phase ]]; then
  phase phase_demonstrator demonstrator &
  phase phase_robot robot &
  wait
fi

if [[ $STAGE == all || $STAGE == paper ]]; then
  paper=(--encoder paper --output phase --body-steps 0 --max-minutes "$PAPER_MINUTES")
  phase phase_paper_demonstrator demonstrator "${paper[@]}" &
  phase phase_paper_robot robot "${paper[@]}" &
  wait
fi

evaluate() {  # evaluate PREFIX OUT
  $OHIL evaluate segmentation --demonstrator-phase "checkpoints/$1demonstrator.pt" --robot-phase "checkpoints/$1robot.pt" \
    $(test_args) $(val_args validation) --preset default --threads 2 --out "$2"
}

if [[ $STAGE == all || $STAGE == evaluate ]]; then
  timed evaluate evaluate phase_ results/segmentation.json
  [[ -f checkpoints/phase_paper_robot.pt ]] && timed evaluate_paper evaluate phase_paper_ results/segmentation_paper_net.json
fi

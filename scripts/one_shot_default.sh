#!/usr/bin/env bash
# One shot on perceive-then-act at the default preset: the demo encoder (and DAML, and the
# LSTM baseline) on the frozen body checkpoints/perception.pt, then their rows of
# `ohil evaluate primitives` (demonstrator video, robot demo, no adaptation); each stage's
# wall time in results/one_shot_times.json. Needs the data of scripts/perception_default.sh.
#
#   bash scripts/one_shot_default.sh                      # every stage (each skips what is done)
#   STAGE=pilot bash scripts/one_shot_default.sh          # pilot | train | evaluate | table
#   LEARNERS="encoder daml lstm" STEPS=3000 bash scripts/one_shot_default.sh
#
# Pilots (8 minutes each) and choices are judged on validation textures (seed 1); the test rows
# run once per final checkpoint, at SEEDS (default "0 2").
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
LEARNERS=${LEARNERS:-encoder}
STEPS=${STEPS:-3000}
PILOT_STEPS=${PILOT_STEPS:-600}
SEEDS=${SEEDS:-0 2}
DATA=data/default_train_dart.h5
VAL_DATA=data/validation_dart.h5
BODY=${BODY:-checkpoints/perception.pt}
TIMES=${TIMES:-results/one_shot_times.json}
SCRIPT=scripts/one_shot_default.sh
# shellcheck source=scripts/timed.sh
source scripts/timed.sh
declare -A FLAGS=(
  [encoder]="--learner encoder --pool attention --colour-maps 4 --look-weight 1 --perception-weight 0"
  [lstm]="--learner encoder --pool lstm"
  [daml]="--learner daml --descriptor-weight 0"
)
finished() { [[ -f $1/summary.json ]] && grep -q '"finished": true' "$1/summary.json"; }
train() {  # train NAME RUN STEPS
  # shellcheck disable=SC2086
  finished "$2" || $OHIL train encoder --data $DATA --body $BODY --validation-data $VAL_DATA --preset default \
    --steps "$3" --lr-schedule cosine --out "$2" ${FLAGS[$1]} $([[ -f $2/last.pt ]] && echo --resume)
}
evaluate() {  # evaluate POLICY NAME SUITE SPLIT SEED
  $OHIL evaluate primitives --policy "$1" --suite "$3" --split "$4" --seed "$5" --tasks 20 --trials 3 \
    --workers 2 --videos "results/primitive_videos/$2" --video-tasks 1 --out "results/primitives_$2.json" \
    --preset default
}

for learner in $LEARNERS; do
  if [[ $STAGE == pilot ]]; then
    timed "pilot_$learner" train "$learner" "runs/pilot_one_shot_$learner" "$PILOT_STEPS"
    for suite in pick-place push; do
      $OHIL evaluate primitives --policy "runs/pilot_one_shot_$learner" --suite $suite --split validation \
        --seed 1 --tasks 10 --trials 2 --workers 2 --out "runs/pilot_one_shot_${learner}_${suite}_val.json" \
        --preset default
    done
  fi
  if [[ $STAGE == all || $STAGE == train ]]; then
    if [[ ! -f checkpoints/one_shot_$learner.pt ]]; then
      timed "train_$learner" train "$learner" "runs/one_shot_$learner" "$STEPS"
      cp "runs/one_shot_$learner/best.pt" "checkpoints/one_shot_$learner.pt"
    fi
  fi
  if [[ $STAGE == all || $STAGE == evaluate ]]; then
    timed "evaluate_${learner}_validation" evaluate "checkpoints/one_shot_$learner.pt" "one_shot_${learner}_validation" \
      pick-place validation 1
    for seed in $SEEDS; do
      suffix=$([[ $seed == 0 ]] && echo "" || echo "_seed$seed")
      timed "evaluate_${learner}_pick_place_seed$seed" evaluate "checkpoints/one_shot_$learner.pt" \
        "one_shot_$learner$suffix" pick-place test "$seed"
      timed "evaluate_${learner}_push_seed$seed" evaluate "checkpoints/one_shot_$learner.pt" \
        "one_shot_${learner}_push$suffix" push test "$seed"
    done
  fi
done

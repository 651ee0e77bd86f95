#!/usr/bin/env bash
# One shot on perceive-then-act at the default preset: the demo encoder (and DAML, and the
# LSTM baseline) on the frozen body checkpoints/perception.pt, then their rows of
# `ohil evaluate primitives` (demonstrator video, robot demo, no adaptation); each stage's
# wall time in results/one_shot_times.json. Needs the data of scripts/perception_default.sh.
#
#   bash scripts/one_shot_default.sh                      # every stage (each skips what is done)
#   STAGE=pilot bash scripts/one_shot_default.sh          # pilot | train | evaluate | push-margin | table
#   LEARNERS="encoder daml lstm" STEPS=1000 PRE_STEPS=3000 bash scripts/one_shot_default.sh
#
# Pilots (8 minutes each) and choices are judged on validation textures (seed 1); the test rows
# run once per final checkpoint, at SEEDS (default "0 2").
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
LEARNERS=${LEARNERS:-encoder}
STEPS=${STEPS:-1000}
PRE_STEPS=${PRE_STEPS:-3000}
PILOT_STEPS=${PILOT_STEPS:-1000}
SEEDS=${SEEDS:-0 2}
DATA=data/default_train_dart.h5
VAL_DATA=data/validation_dart.h5
BODY=${BODY:-checkpoints/perception.pt}
TIMES=${TIMES:-results/one_shot_times.json}
SCRIPT=scripts/one_shot_default.sh
# shellcheck source=scripts/timed.sh
source scripts/timed.sh
# The encoders (attention, and the LSTM baseline) train in two stages: pre-training on the
# descriptor and the look alone (--perception-weight 0, fast; RGB-permuted demos for 6x the
# colours), then the meta-objective through the frozen body from it (--init). DAML trains in
# one. The encoders adapt with 20 refinement steps (--refine-steps, the default).
ENCODER="--learner encoder --colour-maps 4 --look-weight 1"
declare -A PRE=(
  [encoder]="$ENCODER --pool attention --perception-weight 0 --permute-colours"
  [lstm]="$ENCODER --pool lstm --perception-weight 0 --permute-colours"
)
declare -A FLAGS=(
  [encoder]="$ENCODER --pool attention --lr 3e-4"
  [lstm]="$ENCODER --pool lstm --lr 3e-4"
  [daml]="--learner daml --descriptor-weight 0"
)
finished() { [[ -f $1/summary.json ]] && grep -q '"finished": true' "$1/summary.json"; }
run_train() {  # run_train RUN STEPS FLAGS...
  local run=$1 steps=$2
  shift 2
  finished "$run" || $OHIL train encoder --data $DATA --body $BODY --validation-data $VAL_DATA --preset default \
    --steps "$steps" --lr-schedule cosine --out "$run" "$@" $([[ -f $run/last.pt ]] && echo --resume)
}
train() {  # train NAME RUN STEPS: its pre-training stage (RUN_pre, PRE_STEPS) first, where it has one
  if [[ -n ${PRE[$1]:-} ]]; then
    # shellcheck disable=SC2086
    run_train "$2_pre" "$PRE_STEPS" ${PRE[$1]}
    # shellcheck disable=SC2086
    run_train "$2" "$3" ${FLAGS[$1]} --init "$2_pre"
  else
    # shellcheck disable=SC2086
    run_train "$2" "$3" ${FLAGS[$1]}
  fi
}
evaluate() {  # evaluate POLICY NAME SUITE SPLIT SEED [ARGS...]
  $OHIL evaluate primitives --policy "$1" --suite "$3" --split "$4" --seed "$5" --tasks 20 --trials 3 \
    --workers 2 --videos "results/primitive_videos/$2" --video-tasks 1 --out "results/primitives_$2.json" \
    --preset default "${@:6}"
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
    timed "evaluate_${learner}_push_validation" evaluate "checkpoints/one_shot_$learner.pt" \
      "one_shot_${learner}_push_validation" push validation 1
    for seed in $SEEDS; do
      suffix=$([[ $seed == 0 ]] && echo "" || echo "_seed$seed")
      timed "evaluate_${learner}_pick_place_seed$seed" evaluate "checkpoints/one_shot_$learner.pt" \
        "one_shot_$learner$suffix" pick-place test "$seed"
      timed "evaluate_${learner}_push_seed$seed" evaluate "checkpoints/one_shot_$learner.pt" \
        "one_shot_${learner}_push$suffix" push test "$seed"
    done
  fi
  # A container's goal aimed PUSH_MARGIN cm past its spot (STAGE=push-margin, off in every other
  # stage): most of the one-shot push failures are container pushes that stop short, as stage 7's
  # were (docs/perception.md, "A push aimed past its goal"). The validation push row first; the test
  # push rows only with TEST=1, once the validation row is read.
  if [[ $STAGE == push-margin ]]; then
    margin=(--push-margin "${PUSH_MARGIN:-3}")
    name="one_shot_${learner}_margin_push"
    [[ -f results/primitives_${name}_validation.json ]] || timed "evaluate_${learner}_margin_push_validation" \
      evaluate "checkpoints/one_shot_$learner.pt" "${name}_validation" push validation 1 "${margin[@]}"
    if [[ ${TEST:-0} == 1 ]]; then
      for seed in $SEEDS; do
        suffix=$([[ $seed == 0 ]] && echo "" || echo "_seed$seed")
        [[ -f results/primitives_$name$suffix.json ]] || timed "evaluate_${learner}_margin_push_seed$seed" \
          evaluate "checkpoints/one_shot_$learner.pt" "$name$suffix" push test "$seed" "${margin[@]}"
      done
    fi
  fi
done

if [[ $STAGE == all || $STAGE == table ]]; then
  # shellcheck source=scripts/primitives_table.sh
  source scripts/primitives_table.sh
  primitives_table
fi

#!/usr/bin/env bash
# The paper's Tables 1 and 2 analogues with the one-shot learner: composition (the calibrated
# phase predictors, the budget rule) and the sliding window, both with the demo encoder
# checkpoints/one_shot_encoder.pt, on every cell (order-fulfillment-1/2/3 from a robot demo;
# those and the serving suites from a demonstrator video), 20 test tasks x 3 trials at seeds 0
# and 2, each seed with its own test tasks (the stores of scripts/told_compound.sh). The
# sliding window's length is chosen per cell on 10 validation tasks from the fixed grid
# 10, 20, 30, 45, 60 demo frames (`--validation`), before any test trial runs.
#
#   bash scripts/one_shot_compound.sh                 # data, then every cell (each skips what is done)
#   STAGE=table bash scripts/one_shot_compound.sh     # data | evaluate | table
#   SEEDS=0 SUITES_ROBOT=order-fulfillment-1 SUITES_VIDEO= bash scripts/one_shot_compound.sh   # one cell
#   METHODS=composition bash scripts/one_shot_compound.sh   # composition | sliding-window | both (default)
#   METHODS="daml lstm" bash scripts/one_shot_compound.sh   # the paper's pairing and its LSTM baseline
#   METHODS=composition-margin SUITES_ROBOT= SUITES_VIDEO="serving-same serving-different" \
#     bash scripts/one_shot_compound.sh              # composition, a container's goal aimed PUSH_MARGIN cm past
#   STAGE=margin-validation bash scripts/one_shot_compound.sh   # that against composition, validation tasks
#
# Each method of a cell is its own evaluation (composition in results/compound_one_shot/,
# the sliding window in results/compound_sliding_window/, composition with DAML,
# checkpoints/one_shot_daml.pt, in results/compound_daml/, the LSTM learner,
# checkpoints/one_shot_lstm.pt, in results/compound_lstm/), so one can run without the others.
#
# Each stage's wall time goes to results/one_shot_compound_times.json.
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
SEEDS=${SEEDS:-0 2}
POLICY=${POLICY:-checkpoints/one_shot_encoder.pt}
METHODS=${METHODS:-composition sliding-window}
OUT=results/compound_one_shot
OUT_SW=results/compound_sliding_window
OUT_DAML=results/compound_daml
OUT_LSTM=results/compound_lstm
OUT_MARGIN=results/compound_one_shot_margin
PUSH_MARGIN=${PUSH_MARGIN:-3}
DAML_POLICY=${DAML_POLICY:-checkpoints/one_shot_daml.pt}
LSTM_POLICY=${LSTM_POLICY:-checkpoints/one_shot_lstm.pt}
TIMES=${TIMES:-results/one_shot_compound_times.json}
SCRIPT=scripts/one_shot_compound.sh
# shellcheck source=scripts/timed.sh
source scripts/timed.sh
SUITES_ROBOT=${SUITES_ROBOT-order-fulfillment-1 order-fulfillment-2 order-fulfillment-3}
SUITES_VIDEO=${SUITES_VIDEO-order-fulfillment-1 order-fulfillment-2 order-fulfillment-3 serving-same serving-different}

# shellcheck source=scripts/compound_stores.sh
source scripts/compound_stores.sh

if [[ $STAGE == all || $STAGE == data ]]; then
  for s in $SUITES_ROBOT $SUITES_VIDEO; do  # validation tasks (validation textures) choose the window
    [[ " $METHODS " == *" sliding-window "* && ! -f data/${s}_val.h5 ]] && timed "data_${s}_val" $OHIL generate compound --suite "$s" --split validation \
      --preset default --count 10 --workers 2 --out "data/${s}_val.h5"
  done
  # shellcheck disable=SC2086
  make_test_stores "$SEEDS" $SUITES_ROBOT $SUITES_VIDEO
fi

cell() {  # cell SUITE EMBODIMENT SEED
  local out common=(--data "$(store "$1" "$3")" --demonstrator-phase checkpoints/phase_demonstrator.pt
    --robot-phase checkpoints/phase_robot.pt --demo-embodiment "$2" --tasks 20 --trials 3 --workers 2 --seed "$3"
    --preset default)
  if [[ " $METHODS " == *" daml "* ]]; then
    out=$OUT_DAML/$1_$2_seed$3
    [[ -f $out/results.json ]] || timed "daml_$1_$2_seed$3" $OHIL evaluate compound "${common[@]}" \
      --policy "$DAML_POLICY" --methods composition --out "$out"
  fi
  if [[ " $METHODS " == *" lstm "* ]]; then
    out=$OUT_LSTM/$1_$2_seed$3
    [[ -f $out/results.json ]] || timed "lstm_$1_$2_seed$3" $OHIL evaluate compound "${common[@]}" \
      --lstm-policy "$LSTM_POLICY" --methods lstm --out "$out"
  fi
  common+=(--policy "$POLICY")
  if [[ " $METHODS " == *" composition "* ]]; then
    out=$OUT/$1_$2_seed$3
    [[ -f $out/results.json ]] || timed "one_shot_$1_$2_seed$3" $OHIL evaluate compound "${common[@]}" \
      --methods composition --out "$out"
  fi
  if [[ " $METHODS " == *" composition-margin "* ]]; then
    out=$OUT_MARGIN/$1_$2_seed$3
    [[ -f $out/results.json ]] || timed "one_shot_margin_$1_$2_seed$3" $OHIL evaluate compound "${common[@]}" \
      --methods composition --push-margin "$PUSH_MARGIN" --out "$out"
  fi
  if [[ " $METHODS " == *" sliding-window "* ]]; then
    out=$OUT_SW/$1_$2_seed$3
    [[ -f $out/results.json ]] || timed "sliding_window_$1_$2_seed$3" $OHIL evaluate compound "${common[@]}" \
      --methods sliding-window --validation "data/$1_val.h5" --validation-tasks 10 --out "$out"
  fi
}

if [[ $STAGE == all || $STAGE == evaluate ]]; then
  every_cell "$SEEDS" "$SUITES_ROBOT" "$SUITES_VIDEO"
fi

if [[ $STAGE == all || $STAGE == table ]]; then
  # shellcheck disable=SC2046
  $PY scripts/compound_table.py --out results/one_shot_compound.json "$OUT"/*/results.json \
    $(ls "$OUT_SW"/*/results.json "$OUT_DAML"/*/results.json "$OUT_LSTM"/*/results.json \
      "$OUT_MARGIN"/*/results.json 2>/dev/null) > /dev/null
fi

# The margin on validation tasks (STAGE=margin-validation): composition with and without
# --push-margin on each video suite's 10 validation tasks x 3 trials (seed 1), before its test cells.
if [[ $STAGE == margin-validation ]]; then
  for s in $SUITES_VIDEO; do
    for margin in 0 "$PUSH_MARGIN"; do
      out=results/compound_one_shot_margin_validation/${s}_demonstrator_margin$margin
      [[ -f $out/results.json ]] || timed "one_shot_margin${margin}_${s}_validation" $OHIL evaluate compound \
        --data "data/${s}_val.h5" --demonstrator-phase checkpoints/phase_demonstrator.pt \
        --robot-phase checkpoints/phase_robot.pt --demo-embodiment demonstrator --tasks 10 --trials 3 --workers 2 \
        --seed 1 --preset default --policy "$POLICY" --methods composition --push-margin "$margin" --out "$out"
    done
  done
fi

#!/usr/bin/env bash
# The compound tasks' upper bound: composition (the calibrated phase predictors, the budget
# rule) with the told rung checkpoints/perception.pt handed each primitive's task descriptor
# in order (`ohil evaluate compound --methods told`). Not one-shot: it says what composition
# reaches when each primitive policy does what the told rung does, and which part loses
# the rest. Every cell of the paper's Tables 1 and 2 analogues (order-fulfillment-1/2/3 from
# a robot demo; those and the serving suites from a demonstrator video), 20 test tasks x 3
# trials, at seeds 0 and 2, each seed with its own freshly generated test tasks.
#
#   bash scripts/told_compound.sh                  # data, then every cell (each skips what is done)
#   STAGE=table bash scripts/told_compound.sh      # data | evaluate | table
#
# Each stage's wall time goes to results/told_compound_times.json.
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
SEEDS=${SEEDS:-0 2}
OUT=results/compound_told
TIMES=${TIMES:-results/told_compound_times.json}
SCRIPT=scripts/told_compound.sh
# shellcheck source=scripts/timed.sh
source scripts/timed.sh
ROBOT_SUITES="order-fulfillment-1 order-fulfillment-2 order-fulfillment-3"
VIDEO_SUITES="order-fulfillment-1 order-fulfillment-2 order-fulfillment-3 serving-same serving-different"

# shellcheck source=scripts/compound_stores.sh
source scripts/compound_stores.sh

if [[ $STAGE == all || $STAGE == data ]]; then
  # shellcheck disable=SC2086
  make_test_stores "$SEEDS" $VIDEO_SUITES
fi

cell() {  # cell SUITE EMBODIMENT SEED
  local out=$OUT/$1_$2_seed$3
  [[ -f $out/results.json ]] || timed "told_$1_$2_seed$3" $OHIL evaluate compound --data "$(store "$1" "$3")" \
    --told-policy checkpoints/perception.pt --demonstrator-phase checkpoints/phase_demonstrator.pt \
    --robot-phase checkpoints/phase_robot.pt --methods told --demo-embodiment "$2" --tasks 20 --trials 3 \
    --workers 2 --seed "$3" --preset default --out "$out"
}

if [[ $STAGE == all || $STAGE == evaluate ]]; then
  every_cell "$SEEDS" "$ROBOT_SUITES" "$VIDEO_SUITES"
fi

if [[ $STAGE == all || $STAGE == table ]]; then
  $PY scripts/compound_table.py --out results/told_compound.json "$OUT"/*/results.json > /dev/null
fi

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
#   BODY=verifier bash scripts/told_compound.sh    # the same with checkpoints/perception_verifier.pt
#
# BODY=verifier: the 128x128 body that met the told rung's primitive targets (stage 7 + the
# receptacle verifier, pushes aimed --push-margin 3 cm past the goal, as on its primitive rows),
# on the same tasks rendered at 128x128 (SIZE=128); the 64x64 phase predictors read them
# area-resized (render once and resize). Its cells go to results/compound_told_verifier/, its
# table to results/told_compound_verifier.json / .md.
#
# Each stage's wall time goes to results/told_compound_times.json
# (BODY=verifier: results/told_compound_verifier_times.json).
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
SEEDS=${SEEDS:-0 2}
BODY=${BODY:-perception}
case $BODY in
  perception) POLICY=checkpoints/perception.pt EXTRA=() OUT=results/compound_told TABLE=results/told_compound.json ;;
  verifier)
    POLICY=checkpoints/perception_verifier.pt EXTRA=(--push-margin 3) SIZE=128
    OUT=results/compound_told_verifier TABLE=results/told_compound_verifier.json
    ;;
  *) echo "BODY must be perception or verifier, got $BODY" >&2 && exit 2 ;;
esac
DEFAULT_TIMES=results/told_compound_times.json
SCRIPT_ENV=
if [[ $BODY == verifier ]]; then DEFAULT_TIMES=results/told_compound_verifier_times.json SCRIPT_ENV="BODY=verifier "; fi
TIMES=${TIMES:-$DEFAULT_TIMES}
if [[ ${1:-} == --out ]]; then TIMES=$2; fi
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
    --told-policy "$POLICY" --demonstrator-phase checkpoints/phase_demonstrator.pt \
    --robot-phase checkpoints/phase_robot.pt --methods told --demo-embodiment "$2" --tasks 20 --trials 3 \
    --workers 2 --seed "$3" --preset default "${EXTRA[@]}" --out "$out"
}

if [[ $STAGE == all || $STAGE == evaluate ]]; then
  every_cell "$SEEDS" "$ROBOT_SUITES" "$VIDEO_SUITES"
fi

if [[ $STAGE == all || $STAGE == table ]]; then
  $PY scripts/compound_table.py --out "$TABLE" "$OUT"/*/results.json > /dev/null
fi

#!/usr/bin/env bash
# Render once and resize: the segmentation table again, with the same phase predictors
# (checkpoints/phase_*.pt, trained at 64x64) reading the compound videos of the five suites
# rendered at SIZE x SIZE (default 128, what a 128x128 policy's env renders) and area-resized
# to their 64x64 input. The same tasks, seed for seed, as scripts/segmentation_default.sh's
# stores: only the render differs. Compare results/segmentation_$SIZE.json with
# results/segmentation.json.
#
#   bash scripts/segmentation_resized.sh                   # data, then evaluate (each skips what is done)
#   STAGE=data bash scripts/segmentation_resized.sh        # data | evaluate
#
# Each stage's wall time goes to results/segmentation_${SIZE}_times.json.
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
SIZE=${SIZE:-128}
TIMES=${TIMES:-results/segmentation_${SIZE}_times.json}
SCRIPT=scripts/segmentation_resized.sh
SUITES="order-fulfillment-1 order-fulfillment-2 order-fulfillment-3 serving-same serving-different"
# shellcheck source=scripts/timed.sh
source scripts/timed.sh
# shellcheck source=scripts/compound_stores.sh
source scripts/compound_stores.sh  # the test stores: `store SUITE 0`, made by `make_test_stores`

if [[ $STAGE == all || $STAGE == data ]]; then
  for s in $SUITES; do
    out=data/${s}_val_$SIZE.h5
    [[ -f $out ]] || timed "data_${s}_val_$SIZE" $OHIL generate compound --suite "$s" --split validation \
      --preset default --image-size "$SIZE" --workers 2 --out "$out"
  done
  # shellcheck disable=SC2086
  make_test_stores 0 $SUITES
fi

if [[ $STAGE == all || $STAGE == evaluate ]]; then
  args=()
  for s in $SUITES; do args+=(--data "$(store "$s" 0)"); done
  for s in $SUITES; do args+=(--validation "data/${s}_val_$SIZE.h5"); done
  timed evaluate $OHIL evaluate segmentation --demonstrator-phase checkpoints/phase_demonstrator.pt \
    --robot-phase checkpoints/phase_robot.pt "${args[@]}" --preset default --threads 2 \
    --out "results/segmentation_$SIZE.json"
fi

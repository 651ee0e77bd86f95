#!/usr/bin/env bash
# Perceive, then act, at the default preset, from nothing: DART data on the training textures,
# a validation-texture store for pilots and choices, the perception and its controller, and
# their rows of `ohil evaluate primitives`; each stage's wall time in results/perception_times.json.
#
#   bash scripts/perception_default.sh                 # every stage (each skips what is done)
#   STAGE=data bash scripts/perception_default.sh      # data | train | evaluate | table
#
# Reported rows run once per final checkpoint, at SEEDS (default "0 2") on test textures;
# pilots and choices use the validation textures (--split validation, seed 1).
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
DATA=data/default_train_dart.h5      # 400 pick & place + 60 push subtasks x 4 demos, DART (--perturb 0.3)
VAL_DATA=data/validation_dart.h5     # validation textures: the quickstart preset's counts
TIMES=${TIMES:-results/perception_times.json}
SCRIPT=scripts/perception_default.sh
# shellcheck source=scripts/timed.sh
source scripts/timed.sh

if [[ $STAGE == all || $STAGE == data ]]; then
  [[ -f $DATA ]] || timed data_dart $OHIL generate primitives --preset default --split train --perturb 0.3 \
    --out $DATA --workers 2
  [[ -f $VAL_DATA ]] || timed data_validation $OHIL generate primitives --preset quickstart --split validation \
    --perturb 0.3 --out $VAL_DATA --workers 2
fi

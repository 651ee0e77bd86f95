#!/usr/bin/env bash
# The competence ladder at the default preset, from nothing: data, each rung's training and
# its row of `ohil evaluate primitives`, with each stage's wall time in results/ladder_times.json.
#
#   bash scripts/ladder_default.sh                 # every stage (each skips what is done)
#   STAGE=oracle bash scripts/ladder_default.sh    # data | oracle | oracle-dart | conditioned | conditioned-dart | table
#   bash scripts/ladder_default.sh --out results/ladder_times.json   # where the stage times go (default)
#
# Rows are reported once, at SEED (default 0, a seed no development run used: pilots ran at
# --split train --seed 1). TASKS x TRIALS held-out subtasks (default 20 x 3). Training runs
# resume when killed (rerun the same command); finished runs are reused, not retrained.
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
SEED=${SEED:-0}
TASKS=${TASKS:-20}
TRIALS=${TRIALS:-3}
STAGE=${STAGE:-all}
THREADS=${THREADS:-2}
DATA=data/default_train.h5
DART_DATA=data/default_train_dart.h5  # the same subtasks' robot demos under DART noise (--perturb 0.3)
TIMES=results/ladder_times.json
if [[ ${1:-} == --out ]]; then TIMES=$2; fi

SCRIPT=scripts/ladder_default.sh
# shellcheck source=scripts/timed.sh
source scripts/timed.sh
# shellcheck source=scripts/primitives_table.sh
source scripts/primitives_table.sh

finished() { [[ -f $1/summary.json ]] && grep -q '"finished": true' "$1/summary.json"; }

evaluate() {  # evaluate NAME RUN SUITE
  $OHIL evaluate primitives --policy "$2" --suite "$3" --split test --tasks "$TASKS" --trials "$TRIALS" \
    --seed "$SEED" --videos "results/primitive_videos/$1" --out "results/primitives_$1.json" --preset default \
    --threads "$THREADS"
}

if [[ $STAGE == all || $STAGE == data ]]; then
  [[ -f $DATA ]] || timed data $OHIL generate primitives --preset default --split train --out $DATA --workers 2
fi

train() {  # train NAME CMD...: train into runs/NAME unless checkpoints/NAME.pt exists, then keep its best.pt there
  local name=$1
  shift
  [[ -f checkpoints/$name.pt ]] && return 0
  finished runs/$name || timed "train_$name" "$@" --out "runs/$name" $([[ -f runs/$name/last.pt ]] && echo --resume)
  cp "runs/$name/best.pt" "checkpoints/$name.pt"
}

if [[ $STAGE == all || $STAGE == oracle ]]; then
  train oracle_state $OHIL train oracle --data $DATA --preset default
  timed evaluate_oracle_pick_place evaluate oracle_state checkpoints/oracle_state.pt pick-place
  timed evaluate_oracle_push evaluate oracle_state_push checkpoints/oracle_state.pt push
fi

if [[ $STAGE == all || $STAGE == oracle-dart ]]; then
  [[ -f $DART_DATA ]] || timed data_dart $OHIL generate primitives --preset default --split train --perturb 0.3 \
    --out $DART_DATA --workers 2
  train oracle_state_dart $OHIL train oracle --data $DART_DATA --preset default
  timed evaluate_oracle_dart_pick_place evaluate oracle_state_dart checkpoints/oracle_state_dart.pt pick-place
  timed evaluate_oracle_dart_push evaluate oracle_state_dart_push checkpoints/oracle_state_dart.pt push
fi

if [[ $STAGE == all || $STAGE == conditioned ]]; then
  train conditioned $OHIL train conditioned --body end-to-end --data $DATA --preset default
  timed evaluate_conditioned_pick_place evaluate conditioned checkpoints/conditioned.pt pick-place
  timed evaluate_conditioned_push evaluate conditioned_push checkpoints/conditioned.pt push
fi

# The end-to-end network again, on the DART data (the issue that split the rung asked for its
# row there): validation first (seed 1), then the test rows at seeds 0 and 2, under the settle rule.
if [[ $STAGE == all || $STAGE == conditioned-dart ]]; then
  train conditioned_dart $OHIL train conditioned --body end-to-end --data $DART_DATA --preset default --steps 10000
  for row in "validation 1 _validation" "test 0 " "test 2 _seed2"; do
    read -r split seed suffix <<< "$row"
    timed "evaluate_conditioned_dart_${split}_$seed" $OHIL evaluate primitives --policy checkpoints/conditioned_dart.pt \
      --suite pick-place --split "$split" --seed "$seed" --tasks 20 --trials 3 --workers 2 \
      --out "results/primitives_conditioned_dart$suffix.json" --preset default
  done
fi

if [[ $STAGE == all || $STAGE == table ]]; then
  primitives_table
fi

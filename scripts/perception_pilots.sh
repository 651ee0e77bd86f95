#!/usr/bin/env bash
# The perception pilots of the second look (validation textures, development seed 1), side by
# side on one thread each, then their table (results/perception_pilots.md):
#
#   STEPS=400 bash scripts/perception_pilots.sh e f g     (what results/perception_pilots.md ran)
#
#   e: checkpoints/perception_first_look.pt (then named perception.pt) + a second look
#      (--refine 6), STEPS more steps, cosine
#   f: the same first look, STEPS more steps, cosine (the control: more training alone)
#   g: the same first look with its controller trained by BC on the true positions and on
#      the perception's own estimates from the first step (--controller-mode estimates)
#
# Each pilot's closed loop: 20 subtasks x 3 on validation textures at seed 1, the same tasks as
# the first look's validation row (results/superseded_perception_first_look.md).
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STEPS=${STEPS:-400}
DATA=data/default_train_dart.h5
VAL_DATA=data/validation_dart.h5
declare -A EXTRA=(
  [e]="--init checkpoints/perception_first_look.pt --refine 6"
  [f]="--init checkpoints/perception_first_look.pt"
  [g]="--init checkpoints/perception_first_look.pt --controller-mode estimates --controller-start 0"
)
pilot() {
  local run=runs/pilot_perc_$1
  # shellcheck disable=SC2086
  $OHIL train conditioned --data $DATA --preset default --controller checkpoints/oracle_state_dart.pt \
    --validation-data $VAL_DATA --steps "$STEPS" --lr-schedule cosine --eval-every "$STEPS" --out "$run" \
    --threads 1 ${EXTRA[$1]} $([[ -f $run/last.pt ]] && echo --resume) > "$run.log" 2>&1
  $OHIL evaluate primitives --policy "$run" --suite pick-place --split validation --seed 1 --tasks 20 --trials 3 \
    --workers 1 --threads 1 --out "${run}_val.json" --preset default >> "$run.log" 2>&1
}
mkdir -p runs
for p in "$@"; do pilot "$p" & done
wait
$PY scripts/perception_pilots.py --runs runs --out results/perception_pilots.json

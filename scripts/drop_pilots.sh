#!/usr/bin/env bash
# Pilots of drop episodes (`ohil generate primitives --drop`), on validation textures only.
# Usage: STAGE=data|baseline|oracle|oracle-probe|perception|perception-probe|controller|controller-probe|closed|closed-probe|\
#   table|table-probe|slip|push-relabel|state-probe \
#   bash scripts/drop_pilots.sh
#
# The question, rung by rung: given the true positions, does a controller trained on demos that
# drop their object and go back for it pick the object up again after a drop, where one trained
# without them mostly does not (results/drop_probe_oracle_release.md)? Both oracles are trained
# alike from nothing on a quickstart-sized store (72 subtasks x 3 demos, DART, 128x128), one with
# half its picks dropping, then scored by scripts/drop_probe.py (a forced drop in each pick) and
# by the plain validation row (no drop: what the drops cost the picks that go right).
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
PY=${PY:-.venv/bin/python}
STAGE=${STAGE:-all}
PLAIN=data/pilot_train_dart_128.h5
DROP=data/pilot_train_dart_drop_128.h5
STEPS=${STEPS:-8000}
OUT=results/drop_pilots
mkdir -p runs $OUT
# probe RUN NAME: the drop probe ($OUT/drop_probe_NAME) and the plain validation row
# ($OUT/primitives_NAME) of the checkpoint RUN, each once.
probe() {
  [[ -f $OUT/drop_probe_$2.json ]] || $PY scripts/drop_probe.py --policy "$1" --split validation \
    --tasks 20 --trials 2 --seed 1 --out "$OUT/drop_probe_$2.json"
  [[ -f $OUT/primitives_$2.json ]] || $OHIL evaluate primitives --policy "$1" --suite pick-place \
    --split validation --seed 1 --tasks 20 --trials 3 --workers 2 --video-tasks 0 --preset default \
    --out "$OUT/primitives_$2.json"
}

if [[ $STAGE == all || $STAGE == data ]]; then
  [[ -f $PLAIN ]] || $OHIL generate primitives --preset quickstart --split train --perturb 0.3 --image-size 128 \
    --out $PLAIN --workers 2
  [[ -f $DROP ]] || $OHIL generate primitives --preset quickstart --split train --perturb 0.3 --drop 0.5 \
    --image-size 128 --out $DROP --workers 2
fi

# The baselines (STAGE=baseline): the release-point oracle and stage 7 as they are.
if [[ $STAGE == all || $STAGE == baseline ]]; then
  for name in oracle_release perception_slot; do
    [[ -f results/drop_probe_$name.json ]] || $PY scripts/drop_probe.py --policy checkpoints/$name.pt \
      --split validation --tasks 20 --trials 2 --seed 1 --out results/drop_probe_$name.json
  done
fi

if [[ $STAGE == all || $STAGE == oracle ]]; then
  oracle() {  # oracle NAME DATA
    [[ -f runs/pilot_oracle_$1/best.pt ]] || $OHIL train oracle --data "$2" --preset default --release-point \
      --steps "$STEPS" --seed 0 --threads 1 --out runs/pilot_oracle_$1 > runs/pilot_oracle_$1.log 2>&1
  }
  oracle plain $PLAIN &
  oracle drop $DROP &
  wait
fi

if [[ $STAGE == all || $STAGE == oracle-probe ]]; then
  for name in plain drop; do probe runs/pilot_oracle_$name/best.pt oracle_$name; done
fi

# The body (STAGE=perception, then STAGE=perception-probe): stage 7's perception
# (checkpoints/perception_slot.pt) trained PSTEPS more steps on the drop store, its slot look kept
# as `ohil train slot` made it (--keep), the controller checkpoints/oracle_release.pt frozen; then
# that oracle trained 600 steps on the drop store's true positions and that perception's
# estimates (the perception frozen), as stage 6's ensemble members were; one controller, not four.
# Scored as the oracles, against stage 7 (results/drop_probe_perception_slot.md, the validation row
# results/primitives_perception_slot_validation.json).
PSTEPS=${PSTEPS:-500}
FLAGS="--trunk-size 64 --refine 12 --refine-scale 1 --refine-points 2 --point-weight 10 --position-loss l1
  --displaced-goal --hold goal,receptacle --release-point --slot-crop 10"
finished() { [[ -f $1/summary.json ]] && grep -q '"finished": true' "$1/summary.json"; }
# body_pilot TAG DATA [FLAG...]: that perception on DATA (runs/pilot_perception_TAG; the FLAGs added
# to its training), then its controller (runs/pilot_perception_TAG_controller).
body_pilot() {
  local run=runs/pilot_perception_$1 extra=("${@:3}")
  # shellcheck disable=SC2086
  finished $run || $OHIL train conditioned --data "$2" --preset default \
    --validation-data data/validation_dart_128.h5 --init checkpoints/perception_slot.pt \
    --controller checkpoints/oracle_release.pt --controller-mode frozen $FLAGS --keep slot_look,slot_look_head \
    --relabel 0.5 --goal-frames still --push-share 0.5 --steps "$PSTEPS" --lr-schedule cosine --eval-every 250 \
    "${extra[@]}" --out $run $([[ -f $run/last.pt ]] && echo --resume)
  # shellcheck disable=SC2086
  finished ${run}_controller || $OHIL train conditioned --data "$2" --preset default \
    --validation-data data/validation_dart_128.h5 --init $run/last.pt \
    --controller checkpoints/oracle_release.pt --controller-mode estimates --controller-start 0 \
    --freeze-perception $FLAGS --steps 600 --lr-schedule cosine --eval-every 200 \
    --out ${run}_controller $([[ -f ${run}_controller/last.pt ]] && echo --resume)
}
if [[ $STAGE == all || $STAGE == perception ]]; then
  body_pilot drop $DROP
fi
if [[ $STAGE == all || $STAGE == perception-probe ]]; then
  probe runs/pilot_perception_drop_controller/best.pt perception_drop
fi

# The controller alone (STAGE=controller, then STAGE=controller-probe): stage 7's perception as it is
# (frozen, its slot look too) and one controller on its estimates, trained 600 steps as above on the
# drop store from the oracle trained on drops (runs/pilot_oracle_drop), and likewise on the plain
# store from the oracle trained without (runs/pilot_oracle_plain): the same body, store size and
# training, with and without drops. Apart from the pilot above (whose body also learned on the drop
# store and whose controller started from the oracle trained without drops), it asks whether the
# controller's half of the drop fix carries over to stage 7's body unchanged.
if [[ $STAGE == all || $STAGE == controller ]]; then
  for name in drop plain; do
    data=$([[ $name == drop ]] && echo $DROP || echo $PLAIN)
    run=runs/pilot_slot_${name}_controller
    # shellcheck disable=SC2086
    finished $run || $OHIL train conditioned --data "$data" --preset default \
      --validation-data data/validation_dart_128.h5 --init checkpoints/perception_slot.pt \
      --controller runs/pilot_oracle_$name/best.pt --controller-mode estimates --controller-start 0 \
      --freeze-perception $FLAGS --steps 600 --lr-schedule cosine --eval-every 200 \
      --out $run $([[ -f $run/last.pt ]] && echo --resume)
  done
fi
if [[ $STAGE == all || $STAGE == controller-probe ]]; then
  for name in drop plain; do probe runs/pilot_slot_${name}_controller/best.pt slot_${name}_controller; done
fi

# The fingers closed again (STAGE=closed, then STAGE=closed-probe): the body pilot above, on a store
# whose drops close the fingers again on nothing while the expert waits (`--drop-grip closed`), as a
# slip in a rollout leaves them; everything else as there (stage 7's perception 500 more steps, its
# slot look kept; one controller from checkpoints/oracle_release.pt, 600 steps), so that the two
# differ by the store's grip alone. The question: does the perception then see the dropped object
# while the hand is away (the probe's last two columns), where trained on open-grip drops it did not?
CLOSED=data/pilot_train_dart_drop_closed_128.h5
if [[ $STAGE == all || $STAGE == closed ]]; then
  [[ -f $CLOSED ]] || $OHIL generate primitives --preset quickstart --split train --perturb 0.3 --drop 0.5 \
    --drop-grip closed --image-size 128 --out $CLOSED --workers 2
  body_pilot closed $CLOSED
fi
if [[ $STAGE == all || $STAGE == closed-probe ]]; then
  probe runs/pilot_perception_closed_controller/best.pt perception_closed
fi

# The state hidden where the object rests (STAGE=table, then STAGE=table-probe): the closed-grip
# pilot above with --table-state 0.5 (on half the pick frames whose target rests on the table, the
# perception reads another frame's robot state), so that neither a closed grip nor a hand above
# the object says where the object is; the two differ by that flag alone. The state probe (below)
# measures what it reads; this, what it does.
# The same with the grip opening alone taken from the other frame (runs/pilot_perception_grip),
# the hand kept: does the hand's position, hidden too, cost the grasp?
if [[ $STAGE == all || $STAGE == table ]]; then
  body_pilot table $CLOSED --table-state 0.5
  body_pilot grip $CLOSED --table-state 0.5 --table-state-of grip
fi
if [[ $STAGE == all || $STAGE == table-probe ]]; then
  probe runs/pilot_perception_table_controller/best.pt perception_table
  probe runs/pilot_perception_grip_controller/best.pt perception_grip
fi

# A slip (STAGE=slip): the drop probe with the fingers then held closed on nothing for
# RECLOSE steps before the policy takes over (--reclose-steps), as after a grasp on the object's
# edge, where the forced drop leaves them open: stage 7, the closed-grip body pilot and the same
# with --table-state. A perception that reads a closed grip as "object in hand" keeps the target
# on the hand; the question is whether the policy then opens and goes back.
RECLOSE=${RECLOSE:-10}
if [[ $STAGE == all || $STAGE == slip ]]; then
  for pair in slot:checkpoints/perception_slot.pt closed:runs/pilot_perception_closed_controller/best.pt \
    table:runs/pilot_perception_table_controller/best.pt grip:runs/pilot_perception_grip_controller/best.pt; do
    name=${pair%%:*} run=${pair#*:}
    [[ -f $OUT/slip_probe_$name.json ]] || $PY scripts/drop_probe.py --policy "$run" --split validation \
      --tasks 20 --trials 2 --seed 1 --reclose-steps "$RECLOSE" --out "$OUT/slip_probe_$name.json"
  done
fi

# Pushes relabelled (STAGE=push-relabel): traced by hand, stage 7's failed container pushes find the
# other container, the one beside where the hand starts, on their first frames (in every push demo
# the hand nears the container it pushes). The closed-grip body pilot with --relabel-push 0.5
# (half the two-container push frames before the container moves relabelled as a push of the
# other one) against the same without (runs/pilot_perception_closed_controller), validation push
# rows of both.
if [[ $STAGE == all || $STAGE == push-relabel ]]; then
  body_pilot push_relabel $CLOSED --relabel-push 0.5
  for name in closed push_relabel; do
    [[ -f $OUT/primitives_perception_${name}_push.json ]] || $OHIL evaluate primitives \
      --policy runs/pilot_perception_${name}_controller/best.pt --suite push --split validation --seed 1 --tasks 20 \
      --trials 3 --workers 2 --video-tasks 0 --preset default --out "$OUT/primitives_perception_${name}_push.json"
  done
fi

# What the estimate reads (STAGE=state-probe): scripts/state_probe.py on stage 7 and the two body
# pilots (open and closed fingers after their drops): how far the target's estimate moves when only
# the robot state changes (the hand moved, the fingers closed), on the validation store's reach
# frames, and on the frames after a drop of a validation-texture drop store ($VAL_DROP, open grip,
# the validation store's counts), where the estimate's own error is scored too.
VAL_DROP=data/validation_dart_drop_128.h5
if [[ $STAGE == all || $STAGE == state-probe ]]; then
  [[ -f $VAL_DROP ]] || $OHIL generate primitives --preset quickstart --split validation --perturb 0.3 --drop 0.5 \
    --image-size 128 --out $VAL_DROP --workers 1
  for pair in slot:checkpoints/perception_slot.pt open:runs/pilot_perception_drop/last.pt \
    closed:runs/pilot_perception_closed/last.pt table:runs/pilot_perception_table/last.pt \
    grip:runs/pilot_perception_grip/last.pt; do
    name=${pair%%:*} run=${pair#*:}
    [[ -f $OUT/state_probe_$name.json ]] || $PY scripts/state_probe.py "$run" data/validation_dart_128.h5 \
      --out $OUT/state_probe_$name.json > /dev/null
    [[ -f $OUT/state_probe_after_drop_$name.json ]] || $PY scripts/state_probe.py "$run" $VAL_DROP \
      --which after-drop --threads 1 --out $OUT/state_probe_after_drop_$name.json > /dev/null
  done
fi

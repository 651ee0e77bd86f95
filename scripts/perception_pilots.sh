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
#   p: checkpoints/perception.pt's perception (stage 3's options) with the controller of
#      `ohil train oracle --clock 12` (runs/oracle_clock: it reads its grip clock), trained on
#      the true positions and the estimates (PUSH=1 STEPS=400 bash scripts/perception_pilots.sh p r)
#   r: the same with the DART oracle's controller (no clock): the control
#   s: the same with the controller of `ohil train oracle --chunk 20` (runs/oracle_chunk20:
#      it predicts 20 actions a frame and acts on their temporal ensemble)
#   t: checkpoints/perception.pt (stage 3's options, its own controller frozen) with the second
#      look's point loss (--point-weight 10: its expected position pulled onto the true point)
#   u: the same on the 128x128 frames (STAGE=data128 bash scripts/perception_default.sh): the
#      first look reads them area-resized to 64, the second look crops their own pixels
#   v: u with an L1 position loss (--position-loss l1) in place of the squared error
#      (PUSH=1 STEPS=600 bash scripts/perception_pilots.sh t u v)
#   w: v with no coordinate channels in the second look (--no-refine-coords: it cannot learn
#      that the point lies near its crop's centre, and must find it in the crop)
#   x: w with the crop centres jittered by 3 first-look pixels in training, not 1
#      (STEPS=600 bash scripts/perception_pilots.sh w x)
#   y: stage 4's perception (runs/perception_sharp/last.pt, its own controller frozen) and options, the
#      correction MLP reading no trunk keypoints (--no-correction-keypoints)
#   z: the same without that: the control (STEPS=600 bash scripts/perception_pilots.sh y z)
#   aa: z with FiLM in the trunk (--film: the descriptor scales and shifts every trunk layer's
#      channels, not only the first conv's bias; STEPS=600 bash scripts/perception_pilots.sh aa)
#   ab: aa with colour augmentation (--colour-augment: channels permuted and brightness scaled,
#      the descriptor alike; STEPS=600 bash scripts/perception_pilots.sh ab)
#   ac: z with relabelled targets (--relabel 0.5: half the pick frames before the grasp name
#      another object of the scene as the target, and half the two-container picks the other
#      container, descriptor and position alike; STEPS=600 bash scripts/perception_pilots.sh ac)
#   ad: ac with FiLM in the trunk (--relabel 0.5 --film; STEPS=600 bash scripts/perception_pilots.sh ad)
#      (ac and ad ran before relabel_table left out the objects pre-placed in the bin: see
#      docs/perception.md, "Identity")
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
STAGE3="--refine 6 --refine-points 2 --displaced-goal --hold goal --goal-frames still --push-share 0.5"
STAGE4="--trunk-size 64 --refine 12 --refine-scale 1 --refine-points 2 --point-weight 10 --position-loss l1
  --displaced-goal --hold goal --goal-frames still --push-share 0.5"
declare -A EXTRA=(
  [e]="--init checkpoints/perception_first_look.pt --refine 6"
  [f]="--init checkpoints/perception_first_look.pt"
  [g]="--init checkpoints/perception_first_look.pt --controller-mode estimates --controller-start 0"
  [p]="--init checkpoints/perception.pt $STAGE3 --controller-mode estimates --controller-start 0"
  [r]="--init checkpoints/perception.pt $STAGE3 --controller-mode estimates --controller-start 0"
  [s]="--init checkpoints/perception.pt $STAGE3 --controller-mode estimates --controller-start 0"
  [t]="--init checkpoints/perception.pt $STAGE3 --point-weight 10"
  [u]="--init checkpoints/perception.pt $STAGE3 --point-weight 10 --trunk-size 64 --refine 12 --refine-scale 1"
  [v]="--init checkpoints/perception.pt $STAGE3 --point-weight 10 --trunk-size 64 --refine 12 --refine-scale 1
       --position-loss l1"
  [w]="--init checkpoints/perception.pt $STAGE3 --point-weight 10 --trunk-size 64 --refine 12 --refine-scale 1
       --position-loss l1 --no-refine-coords"
  [x]="--init checkpoints/perception.pt $STAGE3 --point-weight 10 --trunk-size 64 --refine 12 --refine-scale 1
       --position-loss l1 --no-refine-coords --refine-jitter 3"
  [y]="--init runs/perception_sharp/last.pt $STAGE4 --no-correction-keypoints"
  [z]="--init runs/perception_sharp/last.pt $STAGE4"
  [aa]="--init runs/perception_sharp/last.pt $STAGE4 --film"
  [ab]="--init runs/perception_sharp/last.pt $STAGE4 --film --colour-augment"
  [ac]="--init runs/perception_sharp/last.pt $STAGE4 --relabel 0.5"
  [ad]="--init runs/perception_sharp/last.pt $STAGE4 --relabel 0.5 --film"
)
# The stores each pilot trains and validates on (default: the 64x64 ones).
declare -A DATA_OF VAL_OF
for p in u v w x y z aa ab ac ad; do DATA_OF[$p]=data/default_train_dart_128.h5 VAL_OF[$p]=data/validation_dart_128.h5; done
# The controller each pilot starts from (with --init: in place of the run's own; "own": the
# --init run's, as it is).
declare -A CONTROLLER=([p]=runs/oracle_clock [s]=runs/oracle_chunk20 [t]=own [u]=own [v]=own [w]=own [x]=own [y]=own [z]=own [aa]=own [ab]=own [ac]=own [ad]=own)
pilot() {
  local run=runs/pilot_perc_$1 controller=${CONTROLLER[$1]:-checkpoints/oracle_state_dart.pt}
  [[ $controller == own ]] && controller="" || controller="--controller $controller"
  # shellcheck disable=SC2086
  $OHIL train conditioned --data "${DATA_OF[$1]:-$DATA}" --preset default $controller \
    --validation-data "${VAL_OF[$1]:-$VAL_DATA}" --steps "$STEPS" --lr-schedule cosine --eval-every "$STEPS" --out "$run" \
    --threads 1 ${EXTRA[$1]} $([[ -f $run/last.pt ]] && echo --resume) > "$run.log" 2>&1
  $OHIL evaluate primitives --policy "$run" --suite pick-place --split validation --seed 1 --tasks 20 --trials 3 \
    --workers 1 --threads 1 --out "${run}_val.json" --preset default >> "$run.log" 2>&1
  if [[ -n ${PUSH:-} ]]; then
    $OHIL evaluate primitives --policy "$run" --suite push --split validation --seed 1 --tasks 20 --trials 3 \
      --workers 1 --threads 1 --out "${run}_push_val.json" --preset default >> "$run.log" 2>&1
  fi
}
mkdir -p runs
for p in "$@"; do pilot "$p" & done
wait
$PY scripts/perception_pilots.py --runs runs --out results/perception_pilots.json

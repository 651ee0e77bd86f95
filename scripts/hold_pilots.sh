#!/usr/bin/env bash
# Pilots of the held points' frames (`ohil evaluate primitives --hold-frames K`), on validation
# textures only: stage 7 (checkpoints/perception_slot.pt, which holds a push's goal and a pick's
# release point from the episode's first frame) with the held points the median of the first K
# frames' estimates instead. Traced by hand, two of stage 6's four failed validation pushes
# hold a goal from a first frame that found the other container (15-19 cm off; the receptacle's
# estimate was right from the next frames on). Scored against stage 7's own validation rows
# (20 x 3, seed 1, held 25 steps: results/primitives_perception_release_push_validation.json,
# results/primitives_perception_slot_validation.json).
# Usage: K=5 bash scripts/hold_pilots.sh; FIRST_LOOK=1 or TRACK=SD beside it (below)
set -euo pipefail
cd "$(dirname "$0")/.."
OHIL=${OHIL:-.venv/bin/ohil}
K=${K:-5}
OUT=results/hold_pilots
mkdir -p $OUT
# row SUITE POLICY OUT [ARGS...]: the validation row (20 x 3, seed 1) of POLICY into OUT, once.
row() {
  [[ -f $3 ]] || $OHIL evaluate primitives --policy "$2" --suite "$1" --split validation --seed 1 --tasks 20 \
    --trials 3 --workers "${WORKERS:-2}" --video-tasks 0 --preset default "${@:4}" --out "$3"
}
for suite in push pick-place; do
  row $suite checkpoints/perception_slot.pt $OUT/primitives_slot_hold${K}_${suite/pick-place/pick}_validation.json \
    --hold-frames "$K"
done

# The receptacle from the first look (FIRST_LOOK=1): traced by hand, on the two failed bin pushes
# the second look moves the bin's point 1-2.6 cm further off in x than the first look put it (the
# correction adds nothing). Stage 7 with its receptacle read from the first look
# (scripts/receptacle_first_look.py: the same weights, refine_points 1), push rows only.
if [[ ${FIRST_LOOK:-0} == 1 ]]; then
  body=runs/slot_receptacle_first_look.pt
  [[ -f $body ]] || ${PY:-.venv/bin/python} scripts/receptacle_first_look.py checkpoints/perception_slot.pt $body
  row push $body $OUT/primitives_slot_receptacle_first_look_push_validation.json
fi

# A track prior on pushes (TRACK=SD): each second look centred by a Gaussian prior of SD image
# pixels around the last frame's point (`--track`, piloted before on picks only,
# docs/perception.md), so that a pushed container is followed rather than found again; push rows.
if [[ -n ${TRACK:-} ]]; then
  row push checkpoints/perception_slot.pt $OUT/primitives_slot_track${TRACK}_push_validation.json --track "$TRACK"
fi

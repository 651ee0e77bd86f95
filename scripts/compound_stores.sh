# Sourced by scripts/told_compound.sh and scripts/one_shot_compound.sh: where each seed's
# compound test tasks live, and how to make the missing ones. Needs $OHIL and `timed`. With
# SIZE set (e.g. 128), the stores rendered at SIZE x SIZE: the same tasks, seed for seed, with a
# _SIZE suffix (scripts/segmentation_resized.sh makes seed 0's).

store() {  # store SUITE SEED: the test tasks of that seed (seed 0 is the segmentation table's)
  local size=${SIZE:+_$SIZE}
  if [[ $2 == 0 ]]; then echo "data/$1_test$size.h5"; else echo "data/$1_test_seed$2$size.h5"; fi
}

make_test_stores() {  # make_test_stores "SEEDS" SUITES...: each seed's own freshly generated tasks
  local seeds=$1 seed s
  shift
  for seed in $seeds; do
    for s in "$@"; do
      [[ -f $(store "$s" "$seed") ]] || timed "data_${s}_seed$seed" $OHIL generate compound --suite "$s" \
        --split test --preset default --seed "$seed" ${SIZE:+--image-size "$SIZE"} --workers 2 \
        --out "$(store "$s" "$seed")"
    done
  done
}

every_cell() {  # every_cell "SEEDS" "ROBOT SUITES" "VIDEO SUITES": `cell SUITE EMBODIMENT SEED` for each, seed by seed
  local seed s
  for seed in $1; do
    for s in $2; do cell "$s" robot "$seed"; done
    for s in $3; do cell "$s" demonstrator "$seed"; done
  done
}

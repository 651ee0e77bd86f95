#!/usr/bin/env bash
# Every default-preset evaluation behind results/primitives_*.json and results/compound/.
#
# Run from a clean checkout whose data/ holds the default data sets (see the README) and
# whose checkpoints/ holds the committed models:
#   bash scripts/evaluate_default.sh            # all of it
#   STAGE=primitives bash scripts/evaluate_default.sh
#   STAGE=adaptation bash scripts/evaluate_default.sh
#   STAGE=compound-robot bash scripts/evaluate_default.sh
#   STAGE=compound-demonstrator bash scripts/evaluate_default.sh
# TASKS, TRIALS and WORKERS override the protocol (10 tasks x 3 trials, 2 workers); WINDOWS
# and VAL_TASKS the sliding-window lengths tried on the validation set and its task count.
set -euo pipefail
OHIL=${OHIL:-ohil}
TASKS=${TASKS:-10}
TRIALS=${TRIALS:-3}
WORKERS=${WORKERS:-2}
STAGE=${STAGE:-all}
CK=checkpoints
PD=$CK/phase_demonstrator.pt
PR=$CK/phase_robot.pt
DAML_ROBOT=$CK/daml_robot_bc.pt
DAML_DEMO=$CK/daml_demonstrator_linear.pt
LSTM=$CK/lstm_robot.pt
EPS=0.08  # chosen on validation videos by `ohil evaluate segmentation` (results/segmentation.json)

if [[ $STAGE == all || $STAGE == primitives ]]; then
  PRIMS="daml_robot_bc daml_demonstrator_linear lstm_robot daml_robot_bc_6000 lstm_robot_6000
    daml_robot_bc_subgoal_strided daml_robot_bc_subgoal_2nd daml_robot_bc_subgoal_std_2nd
    daml_robot_bc_subgoal_std_2nd_learn_alpha daml_robot_bc_subgoal_std_2nd_5500"
  for name in $PRIMS; do
    [[ -f results/primitives_$name.json ]] && continue  # delete it to measure again
    $OHIL evaluate primitives --policy $CK/$name.pt --suite pick-place --split test --tasks 20 --trials 3 \
      --videos results/primitive_videos/$name --out results/primitives_$name.json --preset default --threads 1
  done
  tables=()
  for name in $PRIMS; do tables+=(results/primitives_$name.json); done
  $OHIL evaluate table "${tables[@]}" --out results/primitives_table.md > /dev/null
fi

if [[ $STAGE == all || $STAGE == adaptation ]]; then
  # What one inner step can carry, open loop, for every DAML checkpoint (no rollouts).
  ADAPT="daml_robot_bc daml_robot_bc_6000 daml_robot_bc_subgoal daml_robot_bc_subgoal_strided
    daml_robot_bc_subgoal_strided_warmup daml_robot_bc_subgoal_2nd daml_robot_bc_subgoal_std_2nd
    daml_robot_bc_subgoal_std_2nd_learn_alpha daml_robot_bc_subgoal_std_2nd_5500 daml_demonstrator_linear"
  policies=()
  for name in $ADAPT; do policies+=(--policy $CK/$name.pt); done
  $OHIL evaluate adaptation "${policies[@]}" --suite pick-place --tasks 6 --steps 1,5,20 \
    --out results/adaptation_capacity.json --preset default --threads 1
fi

compound() {  # suite demo policy methods
  local suite=$1 demo=$2 policy=$3 methods=$4 lstm=()
  [[ $methods == *lstm* ]] && lstm=(--lstm-policy $LSTM)
  $OHIL evaluate compound --data data/${suite}_test.h5 --validation data/${suite}_val.h5 \
    --validation-tasks ${VAL_TASKS:-2} --windows ${WINDOWS:-10,30} \
    --policy $policy "${lstm[@]}" --demonstrator-phase $PD --robot-phase $PR \
    --methods $methods --demo $demo --eps $EPS --tasks $TASKS --trials $TRIALS \
    --workers $WORKERS --preset default --out results/compound/${suite}_${demo}
}

if [[ $STAGE == all || $STAGE == compound-robot ]]; then
  # The paper's simulated Table 1: adapt from a robot demonstration (images and actions).
  for suite in order-fulfillment-1 order-fulfillment-2 order-fulfillment-3; do
    compound $suite robot $DAML_ROBOT composition,sliding-window,lstm
  done
fi
if [[ $STAGE == all || $STAGE == compound-demonstrator ]]; then
  # The paper's PR2 Table 2 setting: adapt from the demonstrator's video alone. (The LSTM
  # baseline was trained to read robot demos, so it runs in the robot-demo suites only.)
  for suite in order-fulfillment-1 order-fulfillment-2 order-fulfillment-3 serving-same serving-different; do
    compound $suite demonstrator $DAML_DEMO composition,sliding-window
  done
fi
if compgen -G "results/compound/*/results.json" > /dev/null; then
  $OHIL evaluate table results/compound/*/results.json --out results/compound/table.md > /dev/null
fi

#!/usr/bin/env bash
# From nothing to the paper's tables at the default preset, one command: each part's script
# in the order its inputs need, then every stage's recorded time summed in results/pipeline.json.
#
#   bash scripts/paper_tables.sh            # everything not yet done (a rerun resumes: finished
#                                           # checkpoints and compound cells are reused, a killed
#                                           # training run resumes from its last checkpoint)
#   SEEDS=0 bash scripts/paper_tables.sh    # the compound cells of one seed only
#
# The parts (each script's header says what it makes and how long its stages took):
#   1. scripts/ladder_default.sh (oracle-dart): DART primitive data, the oracle-state controller
#   2. scripts/segmentation_default.sh: compound validation / test videos, the calibrated phase
#      predictors and the segmentation table
#   3. scripts/perception_default.sh: perceive, then act (the told rung) and its rows
#   4. scripts/one_shot_default.sh: the demo encoder on that body and its one-shot rows
#   5. scripts/told_compound.sh: composition's upper bound (told each primitive's task)
#   6. scripts/one_shot_compound.sh: the Tables 1 and 2 cells (composition, the sliding window)
# Compound cells are sharded one per `ohil evaluate compound` run: run the scripts of 5 and 6
# with SEEDS / SUITES_ROBOT / SUITES_VIDEO set to spread the cells over machines.
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
export OHIL=${OHIL:-.venv/bin/ohil} PY

[[ -f checkpoints/oracle_state_dart.pt ]] || STAGE=oracle-dart bash scripts/ladder_default.sh
bash scripts/segmentation_default.sh
bash scripts/perception_default.sh
bash scripts/one_shot_default.sh
bash scripts/told_compound.sh
bash scripts/one_shot_compound.sh
$PY scripts/pipeline_times.py --out results/pipeline.json results/ladder_times.json results/segmentation_times.json \
  results/perception_times.json results/perception_one_run_times.json \
  results/perception_one_run_long_times.json results/perception_one_run_seed1_times.json results/one_shot_times.json results/told_compound_times.json \
  results/one_shot_compound_times.json

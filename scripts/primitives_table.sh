# Sourced by the *_default.sh scripts: `primitives_table` writes results/primitives_table.md
# from every primitives row that exists, in one order, so that each script's table stage gives
# the same table (the ladder's rungs, then perceive-then-act's rows). Needs $OHIL.
PRIMITIVE_ROWS=(
  oracle_state oracle_state_push oracle_state_dart oracle_state_dart_push
  oracle_state_dart_held oracle_state_dart_held_seed2 oracle_state_dart_held_push oracle_state_dart_held_push_seed2
  oracle_release_held oracle_release_held_seed2 oracle_release_held_push oracle_release_held_push_seed2
  conditioned conditioned_push
  conditioned_dart_validation conditioned_dart conditioned_dart_seed2
  daml_context daml_context_push perception perception_seed2 perception_push perception_push_seed2
  perception_ensemble_validation perception_ensemble_push_validation perception_ensemble perception_ensemble_seed2
  perception_ensemble_push perception_ensemble_push_seed2
  perception_trained_validation perception_trained_push_validation perception_trained perception_trained_seed2
  perception_trained_push perception_trained_push_seed2
  perception_sharp_validation perception_sharp_push_validation perception_sharp perception_sharp_seed2
  perception_sharp_push perception_sharp_push_seed2
  perception_relabel_validation perception_relabel_push_validation perception_relabel perception_relabel_seed2
  perception_relabel_push perception_relabel_push_seed2
  perception_release_validation perception_release_push_validation perception_release perception_release_seed2
  perception_release_push perception_release_push_seed2
  perception_slot_validation perception_slot_push_validation perception_slot perception_slot_seed2
  perception_slot_push perception_slot_push_seed2
  perception_slot_margin_push_validation perception_slot_margin_push perception_slot_margin_push_seed2
  perception_push_relabel_validation perception_push_relabel_push_validation perception_push_relabel
  perception_push_relabel_seed2 perception_push_relabel_push perception_push_relabel_push_seed2
  one_shot_encoder_validation one_shot_encoder_push_validation one_shot_encoder one_shot_encoder_seed2
  one_shot_encoder_push one_shot_encoder_push_seed2
  one_shot_encoder_margin_push_validation one_shot_encoder_margin_push one_shot_encoder_margin_push_seed2
  one_shot_daml_validation one_shot_daml_push_validation one_shot_daml one_shot_daml_seed2
  one_shot_daml_push one_shot_daml_push_seed2
  one_shot_lstm_validation one_shot_lstm_push_validation one_shot_lstm one_shot_lstm_seed2
  one_shot_lstm_push one_shot_lstm_push_seed2
)
primitives_table() {
  local tables=() name
  for name in "${PRIMITIVE_ROWS[@]}"; do
    [[ -f results/primitives_$name.json ]] && tables+=("results/primitives_$name.json")
  done
  $OHIL evaluate table "${tables[@]}" --out results/primitives_table.md > /dev/null
}

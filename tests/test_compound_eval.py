"""Compound evaluation's bookkeeping: tables, the window choice's guard, argument checks."""

from __future__ import annotations

import pytest

from ohil.evaluate.compound import Models, Settings, choose_window, evaluate_compound, markdown_table, summarise


def _trial(success, failure=None, phase=(True, True), budget=0):
    return {
        "success": success,
        "failure": failure,
        "progress": 1.0 if success else 0.5,
        "switched_by_phase": list(phase),
        "budget_hits": budget,
    }


def test_summary_and_markdown_table_follow_the_papers_layout():
    recs = [_trial(True), _trial(False, "grasp", (True, False), 1), _trial(False, "segmentation")]
    row = summarise(recs)
    assert (row["successes"], row["trials"]) == (1, 3) and row["failures"] == {"grasp": 1, "segmentation": 1}
    assert row["phase_switches"] == 5 and row["budget_switches"] == 1
    lo, hi = row["wilson_95"]
    assert lo < 1 / 3 < hi
    results = [
        {"suite": "order-fulfillment-1", "demo": "robot", "methods": {"composition": row, "sliding-window": row}},
        {"suite": "order-fulfillment-2", "demo": "robot", "methods": {"composition": row}},
    ]
    table = markdown_table(results)
    lines = table.splitlines()
    assert lines[0] == "| method | order-fulfillment-1 (robot demo) | order-fulfillment-2 (robot demo) |"
    assert lines[2].startswith("| Ours (composition) | 33.3% [") and "(1/3)" in lines[2]
    assert lines[3].startswith("| Sliding window |") and lines[3].endswith("| n/a |")
    assert "switches by the phase predictor / by the step budget: 5 / 1" in table


def test_window_is_never_chosen_on_test_textures(tiny_compound):
    models = Models("none", "none", "none")
    with pytest.raises(ValueError, match="held-out .*validation"):
        choose_window(tiny_compound, models, Settings())


def test_bad_methods_are_named(tiny_compound):
    models = Models("none", "none", "none")
    with pytest.raises(ValueError, match="unknown method"):
        evaluate_compound(tiny_compound, ["oracle"], models, 1, 1, Settings())
    with pytest.raises(ValueError, match="--lstm-policy"):
        evaluate_compound(tiny_compound, ["lstm"], models, 1, 1, Settings())


def test_primitive_table_marks_rows_a_policy_cannot_have():
    from ohil.evaluate.primitives import markdown_table as primitive_table

    row = {"trials": 60, "successes": 3, "success_rate": 0.05, "wilson_95": [0.017, 0.137], "failures": {"reach": 57}}
    result = {
        "checkpoint": "checkpoints/x.pt",
        "training_step": 100,
        "rows": {"demonstrator": {"not_applicable": "bc"}, "robot": row, "none": row},
    }
    line = primitive_table([result]).splitlines()[2]
    # Results written before the open-loop error was recorded show "-" for it.
    assert line.startswith("| x.pt | daml | ? | 100 | n/a | 5.0% [1.7%, 13.7%] (3/60) |")
    assert line.endswith("| reach 57 | - / - |")
    result.update(learner="oracle-state", reads=["privileged_state"], suite="push")
    assert primitive_table([result]).splitlines()[2].startswith("| x.pt | oracle-state (privileged_state) | push |")
    row["open_loop_mse_per_action_dim"] = [0.05, 0.02, 0.01, 0.004]
    assert primitive_table([result]).splitlines()[2].endswith("| 0.050 0.020 0.010 0.004 / 0.050 0.020 0.010 0.004 |")

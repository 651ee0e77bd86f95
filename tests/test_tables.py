"""The primitives table: rows of one checkpoint pool over seeds, and never across checkpoints."""

from __future__ import annotations

import json

from ohil.evaluate.primitives import markdown_table
from ohil.evaluate.tables import load_evaluations


def _evaluation(seed: int, step: int, successes: int) -> dict:
    row = {"trials": 10, "successes": successes, "success_rate": successes / 10, "wilson_95": [0.0, 1.0],
           "failures": {"grasp": 10 - successes}}  # fmt: skip
    na = {"not_applicable": "told"}
    return {"command": "x", "git_rev": "abcdef0123", "seed": seed, "checkpoint": "checkpoints/p.pt", "suite": "push",
            "split": "test", "learner": "perception", "reads": ["task"], "training_step": step,
            "rows": {"robot": row, "demonstrator": na, "none": na}}  # fmt: skip


def _table(tmp_path, evaluations: list[dict]) -> str:
    """The primitives table of these evaluations, each saved as a file and loaded as the CLI does."""
    paths = []
    for i, e in enumerate(evaluations):
        p = tmp_path / f"r{i}.json"
        p.write_text(json.dumps(e))
        paths.append(p)
    _, loaded = load_evaluations(paths)
    return markdown_table(loaded)


def test_a_replaced_checkpoint_of_the_same_name_is_not_pooled_with_the_new_one(tmp_path):
    """Two trainings saved under one file name (told apart by their step counts) pool apart."""
    paths = []
    for seed, step, s in ((0, 100, 2), (2, 100, 4), (0, 50, 9), (2, 50, 7)):
        p = tmp_path / f"r{seed}_{step}.json"
        p.write_text(json.dumps(_evaluation(seed, step, s)))
        paths.append(p)
    _, loaded = load_evaluations(paths)
    table = markdown_table(loaded)
    assert "6/20" in table and "16/20" in table  # each checkpoint's two seeds pooled
    assert "22/40" not in table  # never the four together
    assert table.count("| **p.pt** |") == 2  # one pooled row per checkpoint


def test_rows_scored_by_another_success_rule_are_named_and_not_pooled(tmp_path):
    """A row made before successes had to hold (no ``settle_steps``) says "first success";
    one made after says how long they held; the two never pool."""
    rows = [_evaluation(0, 100, 5), {**_evaluation(2, 100, 5), "settle_steps": 25}]
    table = _table(tmp_path, rows)
    assert "| test, 0, first success |" in table and "| test, 2, held 25 steps |" in table
    assert "pooled" not in table


def test_rows_with_another_controller_are_named_and_not_pooled_with_the_bodys_own(tmp_path):
    """`--controller`: the row names what acted (one checkpoint, or an ensemble's members) and
    pools with its own kind only."""
    swaps = (None, None, {"path": "checkpoints/o.pt"}, {"ensemble": [{"path": "a/x.pt"}, {"path": "b/y.pt"}]})
    rows = [{**_evaluation(2 * (i % 2), 100, 5), **({"controller": c} if c else {})} for i, c in enumerate(swaps)]
    table = _table(tmp_path, rows)
    assert "| p.pt + o.pt |" in table and "| p.pt + the mean of x.pt, y.pt |" in table
    assert table.count("pooled") == 1 and "| **p.pt** |" in table  # only the body's own two seeds pool


def test_rows_with_other_rollout_settings_are_named_and_pooled_apart(tmp_path):
    """`--push-margin`, `--hold-frames`, `--track`: a row names the settings it changed and pools
    only with rows of the same settings; a row at the defaults is named as before."""
    margin = {"push_margin_cm": 3.0, "hold_frames": 1, "track_sd": 0.0}
    rows = [_evaluation(0, 100, 5), _evaluation(2, 100, 6), {**_evaluation(0, 100, 9), **margin},
            {**_evaluation(2, 100, 8), **margin}, {**_evaluation(0, 100, 4), "hold_frames": 5, "track_sd": 4.0}]  # fmt: skip
    table = _table(tmp_path, rows)
    assert "| **p.pt** |" in table and "11/20" in table  # the defaults' two seeds
    assert "| **p.pt (--push-margin 3)** |" in table and "17/20" in table
    assert "| p.pt (--hold-frames 5, --track 4) |" in table
    assert table.count("pooled") == 2

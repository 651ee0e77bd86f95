"""Every committed result is what its recorded command writes, from the repository's own paths.

For each JSON under ``results/``: it records ``command``, ``git_rev`` and ``seed``; the
command names the file (or its folder) as its ``--out``; no argument is an absolute path (a
result must be reproducible from a clean checkout, not from one machine's files); and its
revision is a clean commit of this repository's history (not ``-dirty``, not unknown).
"""

from __future__ import annotations

import json
import shlex
import subprocess
from functools import cache
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
RESULTS = sorted((ROOT / "results").rglob("*.json"))


def check_result(path: Path, root: Path = ROOT) -> list[str]:
    """The problems with one results JSON (empty: none)."""
    record = json.loads(path.read_text())
    if not isinstance(record, dict):
        return ["not a JSON object"]
    problems = [f"no {key!r}" for key in ("command", "git_rev", "seed") if key not in record]
    command = record.get("command")
    if not command:
        return problems
    args = shlex.split(command)
    rel = path.relative_to(root).as_posix()
    outs = [args[i + 1] for i, a in enumerate(args[:-1]) if a == "--out"]
    if not any(out.rstrip("/") in (rel, path.parent.relative_to(root).as_posix()) for out in outs):
        problems.append(f"its command's --out ({outs or 'none'}) is not {rel}")
    problems += [f"absolute path {a!r} in its command" for a in args if a.startswith("/")]
    rev = str(record.get("git_rev", ""))
    if rev.endswith("-dirty"):
        problems.append(f"made from uncommitted code ({rev}): remake it from a clean checkout")
    elif not _known_commit(rev):
        problems.append(f"revision {rev!r} is not a commit of this repository")
    return problems


@cache
def _known_commit(rev: str) -> bool:
    """Whether ``rev`` is a commit of this repository."""

    def git(*args):
        return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True)

    if git("rev-parse", "--is-shallow-repository").stdout.strip() == "true":
        return True  # a shallow clone cannot tell: trust it
    return len(rev) >= 7 and git("cat-file", "-e", f"{rev}^{{commit}}").returncode == 0


def test_there_are_results_to_check():
    assert RESULTS, "results/ holds no JSON"


@pytest.mark.parametrize("path", RESULTS, ids=lambda p: p.relative_to(ROOT).as_posix())
def test_result_is_what_its_command_writes(path):
    assert check_result(path) == []


def test_the_check_catches_a_foreign_out_and_an_absolute_path(tmp_path):
    (tmp_path / "results").mkdir()
    bad = tmp_path / "results" / "x.json"
    bad.write_text(
        json.dumps(
            {
                "command": "ohil evaluate primitives --out results/y.json --data /home/a/d.h5",
                "git_rev": "abc",
                "seed": 0,
            }
        )
    )
    problems = check_result(bad, tmp_path)
    assert any("--out" in p for p in problems) and any("absolute path" in p for p in problems)
    head = subprocess.run(["git", "rev-parse", "HEAD"], cwd=ROOT, capture_output=True, text=True).stdout.strip()
    good = tmp_path / "results" / "z.json"
    good.write_text(json.dumps({"command": "ohil bench experts --out results/z.json", "git_rev": head, "seed": 0}))
    assert check_result(good, tmp_path) == []
    for rev, words in ((head + "-dirty", "uncommitted"), ("0123456789abcdef", "not a commit")):
        good.write_text(json.dumps({"command": "ohil bench experts --out results/z.json", "git_rev": rev, "seed": 0}))
        assert any(words in p for p in check_result(good, tmp_path)), rev


def test_a_script_result_is_saved_with_its_table_signed_by_its_command(tmp_path, monkeypatch):
    """`write_result` writes the JSON and, beside it, the markdown table with the note and the
    line naming the command and revision (what every results script ends with)."""
    import sys

    from ohil.provenance import script_provenance, write_result

    monkeypatch.setattr(sys, "argv", ["/somewhere/scripts/made_up.py", "--out", str(tmp_path / "r.json")])
    origin = script_provenance(3)
    assert origin["command"] == f".venv/bin/python scripts/made_up.py --out {tmp_path / 'r.json'}"
    assert origin["seed"] == 3 and origin["preset"] == "default"
    text = write_result(tmp_path / "r.json", {**origin, "rows": [1, 2]}, "| a |\n| --- |\n", "Two rows.")
    assert json.loads((tmp_path / "r.json").read_text())["rows"] == [1, 2]
    assert (tmp_path / "r.md").read_text() == text
    assert text.startswith("| a |\n| --- |\n\nTwo rows. Written by `.venv/bin/python scripts/made_up.py")
    assert text.endswith(f"(revision {origin['git_rev']}).\n")


def test_a_rerun_is_compared_trial_by_trial_and_refused_for_other_trials():
    """``scripts/rerun_check.py``: the same outcomes with a step moved count as the same outcome
    and not the same steps; the perception errors are compared in cm, not their frame counts;
    two evaluations of different trials are refused."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("rerun_check", Path(__file__).parents[1] / "scripts/rerun_check.py")
    rerun = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(rerun)

    def trial(i, success, steps, bias, frames=30):
        seen = {"object": {"frames": frames, "median_abs_cm": [0.1, 0.2, 0.1], "bias_cm": bias}}
        return {"task": i, "trial": 0, "success": success, "failure": None if success else "grasp",
                "steps": steps, "perception": seen}  # fmt: skip

    old = [trial(0, True, 80, [0.1, 0.2, 0.0]), trial(1, False, 120, [0.5, 0.1, 0.0]), trial(2, True, 60, [0, 0, 0])]
    new = [trial(0, True, 81, [0.1, 0.25, 0.0], frames=31), trial(1, True, 90, [0.5, 0.1, 0.0]), old[2]]
    c = rerun.compare(old, new)
    assert (c["same_outcome"], c["same_success_failure_and_steps"], c["successes_rerun"]) == (2, 1, 3)
    assert [list(t["task"]) for t in c["differing_trials"]] == [[0, 0], [1, 1]]
    assert c["max_perception_error_difference_cm"] == pytest.approx(0.05)  # not the frame count's 1
    with pytest.raises(ValueError, match="different trials"):
        rerun.compare(old, new[:2])


def test_the_one_run_cost_sums_its_parts_and_times_only_the_stores_a_script_timed(tmp_path, monkeypatch):
    """``scripts/one_run_cost.py``: the training total is the sum of the parts' recorded seconds; a
    store a part reads gets the generation time of the data stage whose ``--out`` it is, and a store
    that no script timed gets none (never a made-up one)."""
    import importlib.util
    import sys

    spec = importlib.util.spec_from_file_location("one_run_cost", ROOT / "scripts/one_run_cost.py")
    cost = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(cost)
    times, data, out = tmp_path / "run_times.json", tmp_path / "data_times.json", tmp_path / "cost.json"
    stage = {"git_rev": "0123456789abcdef"}
    times.write_text(json.dumps({"stages": {
        "body": {**stage, "seconds": 600, "command": "ohil train conditioned --data d/a.h5 --validation-data d/v.h5"},
        "locator": {**stage, "seconds": 90, "command": "ohil train locator --scenes d/s.h5 --val-scenes d/sv.h5"},
    }}))  # fmt: skip
    data.write_text(json.dumps({"stages": {
        "data_a": {**stage, "seconds": 800, "command": "ohil generate primitives --split train --out d/a.h5"},
        "scenes": {**stage, "seconds": 40, "command": "ohil generate scenes --out d/s.h5 --workers 2"},
        "evaluate_x": {**stage, "seconds": 9, "command": "ohil evaluate primitives --out d/sv.h5"},
    }}))  # fmt: skip
    monkeypatch.setattr(
        sys, "argv", ["scripts/one_run_cost.py", str(times), "--data-times", str(data), "--out", str(out)]
    )
    cost.main()
    result = json.loads(out.read_text())
    assert result["training_seconds"] == 690
    assert {k: v and v["seconds"] for k, v in result["stores"].items()} == {
        "d/a.h5": 800, "d/v.h5": None, "d/s.h5": 40, "d/sv.h5": None,
    }  # fmt: skip
    assert "| **all, one after another** | **690** | **11.5** | |" in out.with_suffix(".md").read_text()


def test_pipeline_times_sorts_scene_stores_into_data_and_a_one_run_into_training():
    """``scripts/pipeline_times.py``: a scene store's generation is data (not an evaluation), and
    every part of a one run's times file is training, whatever its name."""
    import importlib.util

    spec = importlib.util.spec_from_file_location("pipeline_times", ROOT / "scripts/pipeline_times.py")
    times = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(times)
    assert times.kind("pushes_scenes_train") == times.kind("data_dart") == "data"
    assert times.kind("train_locator") == times.kind("body", "perception_one_run_times.json") == "training"
    assert times.kind("body", "perception_times.json") == times.kind("evaluate_x") == "evaluation"

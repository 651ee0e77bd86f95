"""The shared training loop: resume, divergence, time budget, checkpoint kinds, DDP."""

from __future__ import annotations

from pathlib import Path

import pytest
import torch

from conftest import run_torchrun
from ddp_toy import Toy
from ohil.train.loop import CheckpointError, LoopConfig, TrainingDiverged, config_changes, load_checkpoint, train


def _params(model):
    return {k: v.clone() for k, v in model.state_dict().items()}


def test_resume_continues_the_same_run(tmp_path):
    full = Toy()
    train(full, LoopConfig(steps=10, eval_every=5, lr=1e-2), tmp_path / "full")
    part = Toy()
    train(part, LoopConfig(steps=5, eval_every=5, lr=1e-2), tmp_path / "part")
    resumed = Toy(seed=0)
    with torch.no_grad():  # a fresh process would start from other weights: resume must restore them
        for p in resumed.model.parameters():
            p.add_(1.0)
    summary = train(resumed, LoopConfig(steps=10, eval_every=5, lr=1e-2), tmp_path / "part", resume=True)
    assert summary["steps"] == 10
    for k, v in _params(full.model).items():
        torch.testing.assert_close(resumed.model.state_dict()[k], v)
    lines = (tmp_path / "part" / "metrics.jsonl").read_text().splitlines()
    assert len(lines) == 2
    assert sorted(p.name for p in (tmp_path / "part" / "checkpoints").iterdir()) == [
        "step_0000005.pt",
        "step_0000010.pt",
    ]


def test_a_run_and_its_checkpoints_record_the_command_and_revision_that_made_them(tmp_path):
    import json

    from ohil.provenance import git_rev

    train(Toy(), LoopConfig(steps=2, eval_every=2, seed=3), tmp_path / "run")
    recorded = json.loads((tmp_path / "run" / "config.json").read_text())["provenance"]
    assert recorded["git_rev"] == git_rev() and recorded["seed"] == 3 and recorded["command"]
    best, last = load_checkpoint(tmp_path / "run" / "best.pt"), load_checkpoint(tmp_path / "run" / "last.pt")
    assert best["config"]["provenance"] == recorded
    assert "optimizer" in last and "optimizer" not in best  # best.pt evaluates; last.pt resumes


def test_existing_run_needs_resume(tmp_path):
    train(Toy(), LoopConfig(steps=2, eval_every=2), tmp_path)
    with pytest.raises(CheckpointError, match="--resume"):
        train(Toy(), LoopConfig(steps=2, eval_every=2), tmp_path)
    with pytest.raises(CheckpointError, match="another configuration"):
        train(Toy(batch_size=4), LoopConfig(steps=4, eval_every=2), tmp_path, resume=True)


def test_config_changes_name_the_setting_and_take_defaults_for_settings_a_run_predates():
    stored = {"daml": {"alpha": 0.01}, "data": "a.h5"}
    defaults = {"daml": {"alpha": 0.05, "inner_steps": 1}}
    assert config_changes(stored, {"daml": {"alpha": 0.01, "inner_steps": 1}, "data": "a.h5"}, defaults) == []
    current = {"daml": {"alpha": 0.02, "inner_steps": 2}, "data": "b.h5"}
    assert config_changes(stored, current, defaults) == ["daml.alpha", "daml.inner_steps", "data"]
    assert config_changes(stored, {"daml": {"alpha": 0.01, "new": 0}, "data": "a.h5"}) == ["daml.new"]  # no default


def test_nan_stops_with_the_last_good_checkpoint(tmp_path):
    train(Toy(), LoopConfig(steps=4, eval_every=2), tmp_path)
    before = (tmp_path / "last.pt").read_bytes()
    with pytest.raises(TrainingDiverged, match=r"loss became nan at step 4.*last.pt \(step 4\)"):
        train(Toy(nan_at=0), LoopConfig(steps=8, eval_every=2), tmp_path, resume=True)
    assert (tmp_path / "last.pt").read_bytes() == before


def test_time_budget_checkpoints_and_stops(tmp_path):
    summary = train(Toy(), LoopConfig(steps=10_000, eval_every=5000), tmp_path, max_minutes=1e-6)
    assert summary["stopped_by_time_budget"] and not summary["finished"] and summary["steps"] == 1
    assert load_checkpoint(tmp_path / "last.pt")["step"] == 1


def test_checkpoint_of_another_kind_is_refused(tmp_path):
    train(Toy(), LoopConfig(steps=1, eval_every=1), tmp_path)
    with pytest.raises(CheckpointError, match="a 'toy-regression' checkpoint, but a 'phase-predictor' one is needed"):
        load_checkpoint(tmp_path, kind="phase-predictor")
    (tmp_path / "broken.pt").write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="not a readable checkpoint"):
        load_checkpoint(tmp_path / "broken.pt")


def test_ddp_two_gloo_processes_equal_one(tmp_path):
    script = Path(__file__).with_name("ddp_toy.py")
    for n, out in ((1, tmp_path / "one"), (2, tmp_path / "two")):
        run_torchrun(script, n, out, 6)
    one, two = torch.load(tmp_path / "one" / "params.pt"), torch.load(tmp_path / "two" / "params.pt")
    for k in one:
        torch.testing.assert_close(one[k], two[k], rtol=1e-5, atol=1e-6)


_KILL_SCRIPT = """
import sys
sys.path.insert(0, {tests!r})
from ddp_toy import Toy
from ohil.train.loop import LoopConfig, train
train(Toy(), LoopConfig(steps=6, eval_every=2, lr=1e-2), {out!r}, resume={resume})
"""


def _run_toy(out, resume: bool, kill_at: str | None):
    import os
    import subprocess
    import sys

    env = {**os.environ, "OHIL_TEST_KILL_AT": kill_at or ""}
    code = _KILL_SCRIPT.format(tests=str(Path(__file__).parent), out=str(out), resume=resume)
    return subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True)


def test_a_kill_between_the_metrics_row_and_its_checkpoint_leaves_no_duplicate_row(tmp_path):
    """Killed (SIGKILL, at the test hook) after appending step 4's row but before saving
    step 4's checkpoint, the run resumes from step 2 and writes step 4 again: the log must
    hold each step once (before the mend it held step 4 twice)."""
    import json

    out = tmp_path / "run"
    killed = _run_toy(out, resume=False, kill_at="after-metrics:4")
    assert killed.returncode == -9, killed.stderr
    assert load_checkpoint(out / "last.pt")["step"] == 2
    done = _run_toy(out, resume=True, kill_at=None)
    assert done.returncode == 0, done.stderr
    steps = [json.loads(line)["step"] for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert steps == [2, 4, 6]

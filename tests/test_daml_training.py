"""DAML meta-training through the shared loop, on synthetic and tiny data."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from conftest import make_synthetic_store, run_torchrun
from ohil.config import get_preset
from ohil.data.dataset import PrimitiveDataset
from ohil.train.daml import DAMLTrainable
from ohil.train.loop import CheckpointError, LoopConfig, train


def _cfg(**kw):
    return dataclasses.replace(get_preset("tiny").daml, **kw)


def test_seven_dimensional_actions_come_from_the_data(tmp_path):
    path = make_synthetic_store(tmp_path / "seven.h5", action_dim=7, state_dim=6)
    ds = PrimitiveDataset(path)
    assert (ds.action_dim, ds.state_dim) == (7, 6)
    task = DAMLTrainable(ds, "demonstrator", _cfg(steps=3, meta_batch=2, frames=4, shift=0), seed=0)
    assert task.model.policy.action_head.out_features == 7
    summary = train(task, LoopConfig(steps=3, eval_every=3), tmp_path / "run")
    assert summary["finished"] and np.isfinite(summary["last"]["train_loss"])


def test_standardised_actions_use_the_training_split_robot_action_std(tmp_path):
    ds = PrimitiveDataset(make_synthetic_store(tmp_path / "s.h5", subtasks=4, demos=2))
    names = ds.demo_names("train", "robot")
    expected = np.concatenate([ds.read(n)["action"] for n in names]).std(0)
    task = DAMLTrainable(ds, "robot", _cfg(standardize_actions=True, inner_loss="bc"), seed=0)
    assert np.allclose(task.model.policy.config.action_scale, expected)
    assert np.allclose(task.config()["learner"]["policy"]["action_scale"], expected)  # recorded with the run
    assert DAMLTrainable(ds, "robot", _cfg(inner_loss="bc"), seed=0).model.policy.config.action_scale is None


def test_inner_steps_reach_the_adaptation_of_training_and_evaluation(tmp_path):
    ds = PrimitiveDataset(make_synthetic_store(tmp_path / "s.h5", subtasks=4, demos=2))
    one, two = (DAMLTrainable(ds, "robot", _cfg(inner_loss="bc", inner_steps=n), seed=0) for n in (1, 2))
    assert (one.model.config.adapt.steps, two.model.config.adapt.steps) == (1, 2)
    batch = one.sample_batch(0)
    loss_one, _ = one.loss(one.model, batch)
    loss_two, _ = two.loss(two.model, batch)  # same seed: same initial weights, one more step
    assert not torch.isclose(loss_one, loss_two)
    with pytest.raises(ValueError, match="inner_steps"):
        _cfg(inner_steps=0)


def test_a_run_saved_before_an_option_existed_resumes_and_refuses_that_option_turned_on(tmp_path):
    ds = PrimitiveDataset(make_synthetic_store(tmp_path / "s.h5", subtasks=4, demos=2))
    cfg = _cfg(inner_loss="bc", meta_batch=2, frames=3, shift=0)
    train(DAMLTrainable(ds, "robot", cfg, seed=0), LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    last = tmp_path / "run" / "last.pt"
    ckpt = torch.load(last, weights_only=False)
    del ckpt["config"]["task"]["daml"]["inner_steps"]  # as written before --inner-steps existed
    del ckpt["config"]["task"]["learner"]["policy"]["action_scale"]
    torch.save(ckpt, last)
    summary = train(DAMLTrainable(ds, "robot", cfg, seed=0), LoopConfig(steps=4, eval_every=2), tmp_path / "run", True)
    assert summary["steps"] == 4
    changed = DAMLTrainable(ds, "robot", dataclasses.replace(cfg, inner_steps=2), seed=0)
    with pytest.raises(CheckpointError, match=r"another configuration \(daml.inner_steps, learner.adapt.steps\)"):
        train(changed, LoopConfig(steps=6, eval_every=2), tmp_path / "run", resume=True)


def test_meta_training_makes_adaptation_help(tmp_path):
    """Subtasks differ only in a constant action that a demo reveals: after a short
    meta-training, the adapted policy must clone better than the unadapted one."""
    torch.set_num_threads(2)
    path = make_synthetic_store(tmp_path / "s.h5", subtasks=6, demos=3)
    ds = PrimitiveDataset(path, cache=True)
    cfg = _cfg(steps=120, meta_batch=4, frames=4, shift=0, inner_loss="bc", lr=3e-3, alpha=0.5, first_order=True)
    task = DAMLTrainable(ds, "robot", cfg, seed=0)
    summary = train(task, LoopConfig(steps=cfg.steps, eval_every=cfg.steps, lr=cfg.lr), tmp_path / "run")
    last = summary["last"]
    assert last["val_loss"] < 0.7 * last["val_bc_pre_adaptation"], last


def test_tiny_sim_data_trains_and_logs_pre_and_post(tiny, tmp_path):
    """Validation scores the same policy before and after the inner step: two different,
    finite numbers, in the summary and in the run's metrics log."""
    import json

    task = DAMLTrainable(PrimitiveDataset(tiny), "demonstrator", _cfg(), seed=0)
    summary = train(task, LoopConfig(steps=2, eval_every=2), tmp_path / "run")
    last = summary["last"]
    assert np.isfinite(last["val_loss"]) and np.isfinite(last["val_bc_pre_adaptation"])
    assert last["val_loss"] != last["val_bc_pre_adaptation"], "the inner step changed nothing"
    logged = [json.loads(line) for line in (tmp_path / "run" / "metrics.jsonl").read_text().splitlines()]
    assert [r["step"] for r in logged] == [2] and logged[0]["val_loss"] == last["val_loss"]


def test_ddp_two_gloo_processes_equal_one_with_the_same_meta_batch(tmp_path):
    from pathlib import Path

    data = make_synthetic_store(tmp_path / "s.h5", subtasks=5, demos=2)
    script = Path(__file__).with_name("ddp_daml.py")
    for n in (1, 2):
        run_torchrun(script, n, data, tmp_path / f"p{n}", 3)
    one, two = torch.load(tmp_path / "p1" / "params.pt"), torch.load(tmp_path / "p2" / "params.pt")
    for k in one:
        torch.testing.assert_close(one[k], two[k], rtol=1e-4, atol=1e-6)


@pytest.mark.xfail(
    strict=True,
    reason="measured: the learned linear loss does not carry the task from a video within 150-300 meta-steps "
    "(held-out BC 0.347 adapted vs 0.347 unadapted at 300); its gradient is useful (tests/test_meta.py) but small. "
    "Strict: this test starts failing the suite the day the learned loss does help, so the README can say so.",
)
def test_meta_training_the_learned_loss_makes_video_adaptation_help(tmp_path):
    """The same synthetic subtasks, adapted from demonstrator *videos* (no actions) with the
    learned linear loss: after a short meta-training of theta and psi, the adapted policy
    clones the held-out subtask's robot demo better than the unadapted one."""
    torch.set_num_threads(2)
    path = make_synthetic_store(tmp_path / "s.h5", subtasks=6, demos=3, robot_shows_task=False)
    ds = PrimitiveDataset(path, cache=True)
    cfg = _cfg(steps=150, meta_batch=4, frames=4, shift=0, inner_loss="linear", lr=3e-3, alpha=0.5, first_order=False)
    task = DAMLTrainable(ds, "demonstrator", cfg, seed=0)
    summary = train(task, LoopConfig(steps=cfg.steps, eval_every=cfg.steps, lr=cfg.lr), tmp_path / "run")
    last = summary["last"]
    assert last["val_loss"] < 0.8 * last["val_bc_pre_adaptation"], last

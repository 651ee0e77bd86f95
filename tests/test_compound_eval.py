"""Compound evaluation's bookkeeping: tables, the window choice's guard, argument checks."""

from __future__ import annotations

import numpy as np
import pytest

from ohil.evaluate.compound import ModelPaths, Settings, choose_window, evaluate_compound, markdown_table, summarise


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
        {
            "suite": "order-fulfillment-1",
            "demo_embodiment": "robot",
            "methods": {"composition": row, "sliding-window": row},
        },
        {"suite": "order-fulfillment-2", "demo_embodiment": "robot", "methods": {"composition": row}},
    ]
    table = markdown_table(results)
    lines = table.splitlines()
    assert lines[0] == "| method | order-fulfillment-1 (robot demo) | order-fulfillment-2 (robot demo) |"
    assert lines[2].startswith("| Ours (composition) | 33.3% [") and "(1/3)" in lines[2]
    assert lines[3].startswith("| Sliding window |") and lines[3].endswith("| n/a |")
    assert "switches by the phase predictor / by the step budget: 5 / 1" in table


def test_window_is_never_chosen_on_test_textures(tiny_compound):
    models = ModelPaths("none", "none", "none")
    with pytest.raises(ValueError, match="held-out .*validation"):
        choose_window(tiny_compound, models, Settings())


def test_bad_methods_are_named(tiny_compound):
    models = ModelPaths("none", "none", "none")
    with pytest.raises(ValueError, match="unknown method"):
        evaluate_compound(tiny_compound, ["oracle"], models, 1, 1, Settings())
    with pytest.raises(ValueError, match="--lstm-policy"):
        evaluate_compound(tiny_compound, ["lstm"], models, 1, 1, Settings())
    with pytest.raises(ValueError, match="--told-policy"):
        evaluate_compound(tiny_compound, ["told"], models, 1, 1, Settings())
    with pytest.raises(ValueError, match="need --policy"):
        evaluate_compound(tiny_compound, ["composition"], ModelPaths(None, "none", "none"), 1, 1, Settings())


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
    assert line.startswith("| x.pt | daml | ? | ?, ?, first success | 100 | n/a | 5.0% [1.7%, 13.7%] (3/60) |")
    assert line.endswith("| reach 57 | - / - |")
    result.update(learner="oracle-state", reads=["privileged_state"], suite="push")
    assert primitive_table([result]).splitlines()[2].startswith("| x.pt | oracle-state (privileged_state) | push |")
    row["open_loop_mse_per_action_dim"] = [0.05, 0.02, 0.01, 0.004]
    assert primitive_table([result]).splitlines()[2].endswith("| 0.050 0.020 0.010 0.004 / 0.050 0.020 0.010 0.004 |")


@pytest.fixture(scope="module")
def tiny_models(tiny, tmp_path_factory):
    """Barely trained tiny models: what they do does not matter, only that it is repeatable."""
    import dataclasses

    from ohil.config import get_preset
    from ohil.data.dataset import PrimitiveDataset
    from ohil.train.daml import DAMLTrainable
    from ohil.train.loop import LoopConfig, train
    from ohil.train.phase import train_phase_run

    root = tmp_path_factory.mktemp("models")
    for emb in ("demonstrator", "robot"):
        train_phase_run(tiny, emb, root / f"phase_{emb}", "tiny", {"steps": 2})
    cfg = dataclasses.replace(get_preset("tiny").daml, steps=1)
    train(DAMLTrainable(PrimitiveDataset(tiny, cache=True), "demonstrator", cfg, 0), LoopConfig(steps=1), root / "daml")
    return ModelPaths(str(root / "daml"), str(root / "phase_demonstrator"), str(root / "phase_robot"))


def test_rollouts_do_not_read_the_true_segments(tiny_compound, tiny_models, monkeypatch):
    """Only the scores may change when the true segments are garbage: budgets, segments,
    switches and every step come from what the robot sees."""
    from ohil.evaluate import compound

    ctx = compound._Context(tiny_models, str(tiny_compound), threads=1)
    name = "task_000000"
    acting = ("segments", "demo_phases", "switch_steps", "switched_by_phase", "budget_hits", "steps", "success")

    def trials():
        out = []
        for method in ("composition", "sliding-window"):
            for demo in ("demonstrator", "robot"):
                s = compound.Settings(demo_embodiment=demo, eps=0.3, window=3, budget_multiple=1.0)
                out.append(compound.run_trial(ctx, name, 0, method, 0, s, None))
        return out

    honest = trials()
    assert any(r["budget_hits"] for r in honest)  # the budget binds, so a change to it would show
    monkeypatch.setattr(ctx, "truth", lambda task, kind: [(0, 1), (1, 2), (2, 3)])
    garbage = trials()
    for a, b in zip(honest, garbage, strict=True):
        assert {k: a[k] for k in acting} == {k: b[k] for k in acting}
    assert [r["true_segments"] for r in garbage] == [[(0, 1), (1, 2), (2, 3)]] * 4


def test_a_push_margin_reaches_each_learner_of_the_composition(tiny_compound, tiny_models, monkeypatch):
    """`ohil evaluate compound --push-margin`: set on every learner before a trial acts, and
    refused in one line for a learner with no perception body (the tiny DAML policy)."""
    from ohil.errors import UserError
    from ohil.evaluate import compound

    ctx = compound._Context(tiny_models, str(tiny_compound), threads=1)
    with pytest.raises(UserError, match="push-margin"):
        compound.run_trial(ctx, "task_000000", 0, "composition", 0, compound.Settings(push_margin=3.0), None)

    class Body:
        kind, push_margin_cm = "perception", 0.0

    class Acted(Exception):
        pass

    def entry(*_):
        raise Acted

    ctx.learners = {"daml": Body(), "lstm": Body()}
    monkeypatch.setattr(ctx, "entry", entry)
    with pytest.raises(Acted):
        compound.run_trial(ctx, "task_000000", 0, "composition", 0, compound.Settings(push_margin=3.0), None)
    assert [b.push_margin_cm for b in ctx.learners.values()] == [3.0, 3.0]


def test_a_bad_checkpoint_fails_in_one_line_before_any_worker_starts(tiny_compound, tmp_path, monkeypatch):
    from ohil.checkpoints import CheckpointError
    from ohil.evaluate import compound

    def no_pool(*_):  # pragma: no cover - reached only if the check comes too late
        raise AssertionError("a worker pool started before the models were checked")

    monkeypatch.setattr(compound, "worker_pool", no_pool)
    missing = str(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError):
        compound._run_all(tiny_compound, ModelPaths(missing, missing, missing), [], 2, "test", 1)


def test_open_loop_error_is_the_mse_to_the_demo():
    import torch

    from ohil.evaluate.rollout import demo_from_arrays, open_loop_error

    rng = np.random.default_rng(0)
    actions = rng.normal(size=(6, 4)).astype(np.float32)
    demo = demo_from_arrays(np.zeros((6, 8, 8, 3), np.uint8), np.zeros((6, 4), np.float32), actions)
    offset = torch.tensor([0.1, 0.0, 0.0, -0.2])

    class Shifted:  # a learner that acts like the demo, off by a constant
        def act(self, params, images, states, privileged=None):
            return demo.actions[: len(images)] + offset

    torch.testing.assert_close(open_loop_error(Shifted(), None, demo), offset**2)
    assert open_loop_error(Shifted(), None, demo, frames=2).shape == (4,)


def test_the_told_composition_tells_each_segment_its_primitives_descriptor_in_order():
    """The told upper bound hands the k-th adapted segment the task's k-th primitive's
    descriptor (the last one's beyond), and nothing else of the spec."""
    from ohil import sim
    from ohil.evaluate.compound import _Context
    from ohil.learners.conditioned import task_descriptor

    spec = sim.ENVS["order-fulfillment-2"](np.random.default_rng(0), "test")
    told = []

    class Told:
        reads = frozenset({"task"})

        def adapt_to(self, demo, task):
            assert demo is None
            told.append(task)
            return {"k": len(told)}

    ctx = object.__new__(_Context)  # no models to load: only the adapter is under test
    ctx.learners = {"told": Told()}
    adapt = ctx.told_adapter(spec)
    for start in range(len(spec.primitives) + 1):
        adapt(start, start + 1)
    want = [task_descriptor(spec, k) for k in range(len(spec.primitives))] + [
        task_descriptor(spec, len(spec.primitives) - 1)
    ]
    assert len(told) == len(want) and all(np.array_equal(a, b) for a, b in zip(told, want, strict=True))


def test_an_object_still_falling_into_the_bin_is_not_another_object_lifted():
    """In a compound task the previous primitive is done while its object still falls into
    the bin (about 5 cm up); the next primitive's bookkeeping must not call that "lifted",
    or every later failure reads "wrong object". An object that rises is still caught."""
    from ohil import sim
    from ohil.evaluate.rollout import StageWatch
    from ohil.experts import run_expert

    env = sim.make("order-fulfillment-2", embodiment="robot", image_size=(32, 32))
    episode = run_expert(env, seed=0)
    env.reset(seed=0)
    watches = [StageWatch() for _ in env.task.primitives]
    handed_over_mid_air = False
    for action in episode.actions:
        info = env.step(action)[-1]
        k = min(info["primitive_index"], len(watches) - 1)
        p = env.task.primitives[k]
        if k == 1 and not watches[1]._rest:
            obj = env.task.objects[0]
            handed_over_mid_air = env.object_pos(0)[2] > obj.half_size[2] + 0.03
        watches[k].update(env, p)
    assert handed_over_mid_air  # the case this guards against happens with the expert itself
    assert not any(w.others_lifted for w in watches)
    env.close()

    class Lifting:  # another object rising 4 cm from where it rests
        def __init__(self):
            self.t = 0
            self.task = type("T", (), {"objects": [type("O", (), {"half_size": (0.02, 0.02, 0.02)})()] * 2})()

        def robot_state(self):
            return np.array([0.5, 0.5, 0.3, 0.0])

        def object_pos(self, i):
            return np.array([0.0, 0.6, 0.02 + (0.04 * min(self.t, 5) / 5 if i == 1 else 0.0)])

        def receptacle_xy(self, name):
            return np.array([0.3, 0.6])

    fake, watch = Lifting(), StageWatch()
    prim = type("P", (), {"kind": "pick-place", "obj": 0, "receptacle": "bin"})()
    for fake.t in range(6):
        watch.update(fake, prim)
    assert watch.others_lifted


def test_render_once_and_resize_policy_at_the_render_phase_predictors_smaller(tiny_models, tmp_path):
    """A policy trained at 64x64 composes on a 64x64 store and env with the 32x32 phase
    predictors, which read the same frames area-resized; a policy at another size is refused."""
    import dataclasses

    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen
    from ohil.data.dataset import PrimitiveDataset
    from ohil.errors import UserError
    from ohil.evaluate import compound
    from ohil.segment import segment
    from ohil.train.daml import DAMLTrainable
    from ohil.train.loop import LoopConfig, train

    p = get_preset("tiny")
    p.env.image_size = (64, 64)
    attrs = {"command": "test", "git_rev": "test", "seed": 0, "preset": "tiny"}
    prims, store64 = tmp_path / "prims64.h5", tmp_path / "of1_64.h5"
    units = gen.primitive_units(p, "train", seed=0)[:2]
    gen.generate(units, gen.Job("primitives", to_dict(p.env), p.data.demos_per_subtask, "train"), prims, attrs)
    job = gen.Job("compound", to_dict(p.env), 1, "test")
    gen.generate(gen.compound_units("order-fulfillment-1", 1, "test", 0), job, store64, attrs)
    cfg = dataclasses.replace(p.daml, steps=1)
    train(DAMLTrainable(PrimitiveDataset(prims), "demonstrator", cfg, 0), LoopConfig(steps=1), tmp_path / "daml64")

    with pytest.raises(
        UserError, match=r"daml.* image_size = \[32, 32\] but .*of1_64.h5 was made with image_size = \[64, 64\]"
    ):
        compound._Context(tiny_models, str(store64), threads=1)
    models = dataclasses.replace(tiny_models, policy=str(tmp_path / "daml64"))
    ctx = compound._Context(models, str(store64), threads=1)
    assert ctx.env.config.image_size == (64, 64)
    assert {p.config.image_size for p in ctx.phases.values()} == {(32, 32)}
    rec = compound.run_trial(ctx, "task_000000", 0, "composition", 0, Settings(eps=0.3, budget_multiple=1.0), None)
    assert rec["steps"] > 0
    _, demo = ctx.entry("task_000000", "demonstrator")
    assert demo["image"].shape[1:3] == (64, 64)
    phase = ctx.phases["demonstrator"]
    resized = segment(phase, phase.fit(demo["image"]), 0.3, min_tail=int(phase.min_tail))
    assert rec["segments"] == resized.segments
    np.testing.assert_allclose(rec["demo_phases"], np.round(resized.phases, 4), atol=1e-4)

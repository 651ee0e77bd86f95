"""Shared fixtures. Rendering runs headless (``ohil.sim`` picks EGL or OSMesa)."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def sim():
    from ohil import sim as sim_module

    return sim_module


def make_tiny(out, workers=1, shard=0, num_shards=1, split="train"):
    """Generate the ``tiny`` preset's primitive data into ``out`` (library call, no CLI)."""
    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    job = gen.Job("primitives", to_dict(p.env), p.data.demos_per_subtask, split)
    units = gen.primitive_units(p, split, seed=0)
    attrs = {"command": "test", "git_rev": "test", "seed": 0, "preset": "tiny"}
    return gen.generate(units, job, out, attrs, workers=workers, shard=shard, num_shards=num_shards)


@pytest.fixture(scope="session")
def tiny(tmp_path_factory):
    """The tiny preset's training data, generated once per test session."""
    out = tmp_path_factory.mktemp("data") / "tiny.h5"
    summary = make_tiny(out)
    assert summary["merged"] and summary["expert_failures"] == 0
    return out


@pytest.fixture(scope="session")
def tiny_container_push(tmp_path_factory):
    """A tiny-preset store of one two-container push subtask (a scene the tiny store lacks) and
    one bin push: the first such seeds, so that the store is the same every session."""
    import numpy as np

    from ohil import sim
    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    layouts = {}
    for seed in range(100):
        layouts.setdefault(sim.ENVS["push"](np.random.default_rng(seed), "train").layout, seed)
    units = [gen.Unit(j, "push", layouts[layout]) for j, layout in enumerate(("containers", "bin"))]
    out = tmp_path_factory.mktemp("push") / "pushes.h5"
    job = gen.Job("primitives", to_dict(p.env), p.data.demos_per_subtask, "train")
    gen.generate(units, job, out, {"command": "test", "git_rev": "test", "seed": 0, "preset": "tiny"})
    return out


@pytest.fixture(scope="session")
def tiny_compound(tmp_path_factory):
    """One order-fulfillment-1 compound task at the tiny preset, held-out textures."""
    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    out = tmp_path_factory.mktemp("compound") / "of1.h5"
    job = gen.Job("compound", to_dict(p.env), 1, "test")
    gen.generate(gen.compound_units("order-fulfillment-1", 1, "test", 0), job, out, {"seed": 0})
    return out


def make_synthetic_store(
    path, subtasks=4, demos=3, length=6, size=16, action_dim=4, state_dim=4, seed=0, robot_shows_task=True
):
    """A primitive store in the documented layout, written without the simulator.

    Subtask j's robot actions are a constant vector c_j; its demos' images show c_j as a
    colour in the top half, so a demo tells which subtask it is. With ``robot_shows_task``
    False the robot's own frames are noise: only a demonstration can tell the policy its
    subtask. Returns ``path``.
    """
    import json

    import h5py
    import numpy as np

    from ohil.data import store

    rng = np.random.default_rng(seed)
    names = {"train": [], "valid": []}
    with h5py.File(path, "w") as f:
        data = f.create_group("data")
        n = 0
        for j in range(subtasks):
            c = rng.uniform(-1, 1, action_dim).astype(np.float32)
            colour = ((c[:3] + 1) * 127).astype(np.uint8)
            for emb in ("robot", "demonstrator"):
                for _ in range(demos):
                    images = rng.integers(0, 30, (length, size, size, 3), dtype=np.uint8)
                    if emb == "demonstrator" or robot_shows_task:
                        images[:, : size // 2] = colour
                    g = data.create_group(f"demo_{n:06d}")
                    robot = emb == "robot"
                    store.write_episode(
                        g,
                        images,
                        np.arange(1, length + 1) / length,
                        states=rng.uniform(-1, 1, (length, state_dim)) if robot else None,
                        actions=np.tile(c, (length, 1)) if robot else None,
                    )
                    g.attrs.update(
                        subtask=j,
                        primitive="pick-place",
                        embodiment=emb,
                        length=length,
                        seed=n,
                        receptacle="bin",
                        target=0,
                        task=json.dumps({"synthetic": True}),
                    )
                    names["valid" if j == subtasks - 1 else "train"].append(g.name.split("/")[-1])
                    n += 1
        mask = f.create_group("mask")
        for k, v in names.items():
            mask.create_dataset(k, data=np.array(v, dtype="S"))
        store.write_root_attrs(
            f,
            {
                "schema_version": store.SCHEMA_VERSION,
                "kind": "primitives",
                "texture_split": "train",
                "image_shape": [size, size, 3],
                "action_dim": action_dim,
                "state_dim": state_dim,
                "env_config": {},
                "command": "synthetic",
                "git_rev": "test",
                "seed": seed,
            },
        )
    return path


class CountingPhase:
    """A stand-in streaming phase predictor: phase = frames since reset / ``length``."""

    def __init__(self, length):
        self.length, self.t, self.resets = length, 0, 0

    def reset(self):
        self.t, self.resets = 0, self.resets + 1

    def step(self, frame):
        self.t += 1
        return self.t / self.length


def run_torchrun(script, nproc: int, *args, timeout: int = 600):
    """Run ``script`` under ``torchrun --standalone`` with the tests folder importable."""
    import os
    import shutil
    import subprocess
    import sys
    from pathlib import Path

    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(script).parent), os.environ.get("PYTHONPATH", "")])}
    torchrun = shutil.which("torchrun") or str(Path(sys.executable).with_name("torchrun"))
    cmd = [torchrun, "--standalone", f"--nproc_per_node={nproc}", str(script), *map(str, args)]
    r = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout)
    assert r.returncode == 0, r.stderr[-3000:]


def _scenes(out, count, split="train", layout="containers"):
    """A tiny-preset scene store of ``count`` scenes (``ohil generate scenes``' runner)."""
    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen
    from ohil.data.scenes import SCENES_PER_UNIT, scene_units

    job = gen.Job("scenes", to_dict(get_preset("tiny").env), SCENES_PER_UNIT, split)
    attrs = {"command": "test", "git_rev": "test", "seed": 0, "preset": "tiny"}
    return gen.generate(scene_units(count, split, 0, layout), job, out, attrs)


@pytest.fixture(scope="session")
def make_scenes():
    """``make_scenes(out, count, split="train", layout="containers")``: a tiny scene store."""
    return _scenes


@pytest.fixture(scope="session")
def container_scenes(tmp_path_factory):
    """Two-container scene stores: ``train.h5`` (12 scenes) and ``validation.h5`` (4)."""
    root = tmp_path_factory.mktemp("container_scenes")
    assert _scenes(root / "train.h5", 12)["merged"]
    assert _scenes(root / "validation.h5", 4, split="validation")["merged"]
    return root


@pytest.fixture(scope="session")
def refined_body(tiny, tmp_path_factory):
    """A tiny perception body with a second look on the target and receptacle (2 steps)."""
    from ohil.config import BCConfig
    from ohil.data.dataset import PrimitiveDataset
    from ohil.train.bc import OracleTrainable
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    root = tmp_path_factory.mktemp("refined")
    dataset = PrimitiveDataset(tiny)
    train(OracleTrainable(dataset, BCConfig(steps=2, batch_size=16, eval_every=2), 0), LoopConfig(2, eval_every=2),
          root / "oracle")  # fmt: skip
    options = PerceptionOptions(controller=str(root / "oracle"), refine=4, refine_points=2, displaced_goal=True)
    task = PerceptionTrainable(dataset, BCConfig(steps=2, batch_size=8, shift=0), 0, options)
    train(task, LoopConfig(steps=2, eval_every=2), root / "body")
    return root / "body"


def _train_only(task, prefix: str, out) -> dict:
    """Train ``task`` 3 steps into ``out``: every weight outside ``prefix`` stays bit for bit, some
    weight under it moves; the loop's summary back."""
    import torch

    from ohil.train.loop import LoopConfig, train

    before = {k: v.clone() for k, v in task.model.state_dict().items()}
    summary = train(task, LoopConfig(steps=3, eval_every=3), out)
    after = task.model.state_dict()
    assert all(torch.equal(before[k], after[k]) for k in after if not k.startswith(prefix))
    assert any(not torch.equal(before[k], after[k]) for k in after if k.startswith(prefix))
    return summary


@pytest.fixture(scope="session")
def train_only():
    """``train_only(task, prefix, out)``: a few steps of a part trained beside a frozen body (checked)."""
    return _train_only

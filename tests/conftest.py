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
def tiny_compound(tmp_path_factory):
    """One order-fulfillment-1 compound task at the tiny preset, held-out textures."""
    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    out = tmp_path_factory.mktemp("compound") / "of1.h5"
    job = gen.Job("compound", to_dict(p.env), 1, "test")
    gen.generate(gen.compound_units("order-fulfillment-1", 1, "test", 0), job, out, {"seed": 0})
    return out

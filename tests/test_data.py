"""Primitive and compound data: generation, determinism, resume, the store's checks, samplers."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import h5py
import numpy as np
import pytest

from conftest import make_tiny as _make
from ohil.config import get_preset
from ohil.data.dataset import MetaBatchSampler, PhaseBatchSampler, PrimitiveDataset
from ohil.data.inspect import validate
from ohil.data.store import DataError
from ohil.sim.textures import split_ids


def _arrays(path):
    """Every dataset and attribute of a store, for byte-for-byte comparison."""
    out = {}
    with h5py.File(path, "r") as f:

        def visit(name, obj):
            if isinstance(obj, h5py.Dataset):
                out[name] = obj[()]
            out[name + "@"] = {k: v for k, v in obj.attrs.items() if k not in ("command", "created")}

        f.visititems(visit)
    return out


def _assert_same(a, b):
    x, y = _arrays(a), _arrays(b)
    assert x.keys() == y.keys()
    for k in x:
        if k.endswith("@"):
            assert {kk: str(v) for kk, v in x[k].items()} == {kk: str(v) for kk, v in y[k].items()}, k
        else:
            np.testing.assert_array_equal(x[k], y[k], err_msg=k)


def test_tiny_generation_end_to_end(tiny):
    summary = validate(tiny)
    p = get_preset("tiny").data
    assert summary["subtasks"] == p.pick_place_subtasks + p.push_subtasks
    assert summary["demos"] == summary["subtasks"] * p.demos_per_subtask * 2
    ds = PrimitiveDataset(tiny)
    assert ds.action_dim == 4 and ds.state_dim == 4 and ds.image_shape == (32, 32)
    robot = ds.read(ds.demo_names("train", "robot")[0])
    demo = ds.read(ds.demo_names("train", "demonstrator")[0])
    assert robot["action"].shape == (len(robot["image"]), 4) and "action" not in demo
    t = len(demo["phase"])
    np.testing.assert_allclose(demo["phase"], np.arange(1, t + 1) / t, rtol=1e-6)
    with h5py.File(tiny) as f:
        assert f.attrs["schema_version"] == 1 and f.attrs["kind"] == "primitives"
        g = f["data/demo_000000"]
        assert {"subtask", "primitive", "embodiment", "task", "seed", "length"} <= set(g.attrs)
        assert g["obs/image"].compression == "lzf" and g["obs/image"].chunks[0] <= 8


def test_splits_disjoint_by_subtask_and_textures_held_out(tiny, tmp_path):
    ds = PrimitiveDataset(tiny)
    train, valid = ds.subtasks("train"), ds.subtasks("valid")
    assert train and valid and not set(train) & set(valid)
    test_ids = set(split_ids()["test"])
    import json

    with h5py.File(tiny) as f:
        for g in f["data"].values():
            task = json.loads(g.attrs["task"])
            used = {o["texture"] for o in task["objects"]} | set(task["receptacle_textures"])
            assert not used & test_ids


def test_same_data_whatever_the_workers_and_shards(tiny, tmp_path):
    _make(tmp_path / "w2.h5", workers=2)
    _assert_same(tiny, tmp_path / "w2.h5")
    first = _make(tmp_path / "sh.h5", shard=0, num_shards=2)
    assert not first["merged"] and not (tmp_path / "sh.h5").exists()
    assert _make(tmp_path / "sh.h5", shard=1, num_shards=2)["merged"]
    _assert_same(tiny, tmp_path / "sh.h5")


def test_resume_after_kill(tiny, tmp_path):
    out = tmp_path / "killed.h5"
    cmd = [sys.executable, "-m", "ohil.cli", "generate", "primitives", "--preset", "tiny", "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    parts = out.with_name(out.name + ".parts")
    deadline = time.time() + 120
    while time.time() < deadline and len(list(parts.glob("unit-*.h5"))) < 2:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    done = sorted(parts.glob("unit-*.h5"))
    assert 2 <= len(done) < 6 and not out.exists()
    (parts / ".unit-000005.h5.tmp").write_bytes(b"half-written")  # what a kill can leave
    r = subprocess.run(cmd, capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert f"{6 - len(done)} units generated now" in r.stdout, "finished parts were redone"
    assert not parts.exists()  # merged, then cleaned up
    _assert_same(tiny, out)
    again = subprocess.run(cmd, capture_output=True, text=True)
    assert again.returncode == 0 and "already complete" in again.stdout


def test_kills_in_the_merges_two_windows_resume_cleanly(tiny, tmp_path):
    """Killed (SIGKILL, at the test hooks) after the merged file is written but before its
    rename, a rerun removes the dead writer's temporary file and finishes; killed after the
    rename but before the parts are removed, a rerun with another configuration is refused
    and the same command finds the output complete. Before the mends the first left
    ``.OUT.<pid>.tmp`` behind for good and the second overwrote OUT."""
    out = tmp_path / "k.h5"
    cmd = [sys.executable, "-m", "ohil.cli", "generate", "primitives", "--preset", "tiny", "--out", str(out)]

    def run(*extra, kill_at=""):
        env = {**os.environ, "OHIL_TEST_KILL_AT": kill_at}
        return subprocess.run([*cmd, *extra], env=env, capture_output=True, text=True)

    killed = run(kill_at="store.before-rename")
    assert killed.returncode == -9, killed.stderr
    assert not out.exists() and len(list(tmp_path.glob(".k.h5.*.tmp"))) == 1
    killed = run(kill_at="generate.merged")  # the rerun merges (every part is there), then dies
    assert killed.returncode == -9, killed.stderr
    assert out.exists() and not list(tmp_path.glob(".k.h5.*.tmp")), "the dead merge's file was left"
    assert (tmp_path / "k.h5.parts").exists()
    written = out.read_bytes()
    other = run("--seed", "1")
    assert other.returncode == 2 and "another configuration" in other.stderr
    assert out.read_bytes() == written
    again = run()
    assert again.returncode == 0 and "already complete" in again.stdout, again.stderr
    assert not (tmp_path / "k.h5.parts").exists()
    _assert_same(tiny, out)


def test_the_store_writer_leaves_the_output_alone_until_it_is_whole(tmp_path):
    """An error while writing leaves OUT as it was and no temporary file; the root records
    the sizes the episodes have; episodes of other sizes are refused."""
    from ohil.data.store import StoreWriter, open_store, root_attr

    out = tmp_path / "w.h5"
    out.write_bytes(b"the previous version")
    images, phases = np.zeros((3, 8, 8, 3), np.uint8), np.linspace(1 / 3, 1, 3)
    with pytest.raises(RuntimeError, match="mid-write"), StoreWriter(out, "primitives") as w:
        w.add_episode(w.data, "demo_000000", images, phases)
        raise RuntimeError("mid-write")
    assert out.read_bytes() == b"the previous version" and not list(tmp_path.glob(".w.h5.*"))
    with pytest.raises(DataError, match="differ in image_shape"), StoreWriter(out, "primitives") as w:
        w.add_episode(w.data, "demo_000000", images, phases)
        w.add_episode(w.data, "demo_000001", np.zeros((3, 16, 16, 3), np.uint8), phases)
    with StoreWriter(out, "primitives") as w:
        w.add_episode(w.data, "demo_000000", images, phases, states=np.zeros((3, 5)), actions=np.zeros((3, 7)))
        w.assign("demo_000000", "train")
        w.attrs.update(texture_split="train")
    with open_store(out, kind="primitives") as f:
        assert root_attr(f, "action_dim") == 7 and root_attr(f, "state_dim") == 5
        assert root_attr(f, "image_shape") == [8, 8, 3] and list(f["mask/train"][()]) == [b"demo_000000"]


def test_rerun_with_another_config_is_refused(tiny, tmp_path):
    _make(tmp_path / "a.h5")
    with pytest.raises(DataError, match="another configuration"):
        _make(tmp_path / "a.h5", split="test")


def test_corruptions_are_caught(tiny, tmp_path):
    import shutil

    truncated = tmp_path / "truncated.h5"
    truncated.write_bytes(tiny.read_bytes()[: tiny.stat().st_size // 3])
    with pytest.raises(DataError, match="truncated"):
        PrimitiveDataset(truncated)
    old = tmp_path / "old.h5"
    shutil.copy(tiny, old)
    with h5py.File(old, "a") as f:
        f.attrs["schema_version"] = 0
    with pytest.raises(DataError, match="schema version 0"):
        PrimitiveDataset(old)
    missing = tmp_path / "missing.h5"
    shutil.copy(tiny, missing)
    with h5py.File(missing, "a") as f:
        del f["data/demo_000003/phase"]
    with pytest.raises(DataError, match="demo_000003 lacks obs/image or phase"):
        PrimitiveDataset(missing)
    with pytest.raises(DataError, match="lacks phase"):
        validate(missing)
    with pytest.raises(DataError, match="32x32 but the model expects 64x64"):
        PrimitiveDataset(tiny, image_shape=(64, 64))
    with pytest.raises(DataError, match="no such data set"):
        PrimitiveDataset(tmp_path / "nothing.h5")


def test_compound_data_is_refused_by_training_loaders(tiny_compound):
    out = tiny_compound
    summary = validate(out)
    assert summary["kind"] == "compound" and summary["tasks"] == 1
    with h5py.File(out) as f:
        g = f["data/task_000000"]
        assert "actions" in g["robot"] and "actions" not in g["demonstrator"]
        assert len(set(g["robot/primitive"][()])) == 2  # one pick & place, then the push
        assert "placement" in g["robot"].attrs and "task" in g.attrs
    with pytest.raises(DataError, match="compound .*evaluation"):
        PrimitiveDataset(out)


@pytest.mark.parametrize("inner", ["demonstrator", "robot"])
def test_meta_batches(tiny, inner):
    ds = PrimitiveDataset(tiny)
    sampler = MetaBatchSampler(ds, batch_size=3, demo_embodiment=inner, frames=6, seed=1)
    b = sampler.sample()
    assert b["inner_image"].shape == (3, 6, 32, 32, 3) and b["inner_image"].dtype == np.uint8
    assert b["outer_action"].shape == (3, 6, 4) and b["outer_state"].shape == (3, 6, 4)
    assert ("inner_action" in b) == (inner == "robot")
    cached = PrimitiveDataset(tiny, cache=True)
    for again in (
        MetaBatchSampler(ds, batch_size=3, demo_embodiment=inner, frames=6, seed=1).sample(),
        MetaBatchSampler(cached, batch_size=3, demo_embodiment=inner, frames=6, seed=1).sample(),
    ):
        for k in b:
            np.testing.assert_array_equal(b[k], again[k])


def test_phase_batches_pad_and_mask(tiny):
    ds = PrimitiveDataset(tiny)
    sampler = PhaseBatchSampler(ds, "demonstrator", batch_size=4, seed=0)
    b = sampler.sample()
    lengths = b["mask"].sum(1)
    assert b["image"].shape[:2] == b["phase"].shape == b["mask"].shape
    for i, t in enumerate(lengths):
        np.testing.assert_allclose(b["phase"][i, :t], np.arange(1, t + 1) / t, rtol=1e-6)
        assert not b["mask"][i, t:].any() and not b["image"][i, t:].any()


def test_paper_preset_generates_at_its_image_size_with_counts_shrunk(tmp_path):
    import dataclasses

    from ohil.config import DataConfig, to_dict
    from ohil.data import generate as gen

    p = get_preset("paper")
    assert (p.data.pick_place_subtasks, p.data.push_subtasks, p.data.demos_per_subtask) == (1800, 56, 8)
    p = dataclasses.replace(
        p, data=DataConfig(pick_place_subtasks=1, push_subtasks=1, demos_per_subtask=2, compound_tasks=1)
    )
    job = gen.Job("primitives", to_dict(p.env), p.data.demos_per_subtask, "train")
    out = tmp_path / "paper.h5"
    gen.generate(gen.primitive_units(p, "train", 0), job, out, {"seed": 0, "preset": "paper"})
    ds = PrimitiveDataset(out)
    assert ds.image_shape == (128, 160) and len(ds.demos) == 8


def test_generation_checks_before_it_writes_anything(tiny, tmp_path):
    """Bad arguments, a refused rerun or a directory as --out leave no config file behind."""
    from ohil.config import to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    job = gen.Job("primitives", to_dict(p.env), p.data.demos_per_subtask, "train")
    units = gen.primitive_units(p, "train", seed=0)
    started = []
    for kwargs, message in (
        ({"workers": 0}, "--workers must be at least 1"),
        ({"num_shards": 0}, "--num-shards must be at least 1"),
        ({"shard": 3, "num_shards": 2}, "--shard must be in"),
    ):
        with pytest.raises(ValueError, match=message):
            gen.generate(units, job, tmp_path / "x.h5", {}, on_start=lambda: started.append(1), **kwargs)
    (tmp_path / "dir.h5").mkdir()
    with pytest.raises(DataError, match="is a directory"):
        gen.generate(units, job, tmp_path / "dir.h5", {}, on_start=lambda: started.append(1))
    assert not started and not (tmp_path / "x.h5.parts").exists()


def test_complete_output_beside_an_empty_parts_folder(tiny, tmp_path):
    """A kill just after the merge's rename leaves OUT complete and an empty OUT.parts/: a
    rerun of the same command finds it complete, another configuration is still refused."""
    import shutil

    out = tmp_path / "x.h5"
    shutil.copy(tiny, out)
    (tmp_path / "x.h5.parts").mkdir()
    with pytest.raises(DataError, match="another configuration"):
        _make(out, split="test")
    assert out.read_bytes() == tiny.read_bytes()
    summary = _make(out)
    assert summary.get("already_complete") and not (tmp_path / "x.h5.parts").exists()


def test_a_dead_merges_temporary_file_is_removed(tiny, tmp_path):
    out = tmp_path / "y.h5"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".y.h5.{int(dead.stdout)}.tmp"
    stale.write_bytes(b"half a merge")
    mine = tmp_path / ".y.h5.1.tmp"  # a live process's (pid 1's) merge is left alone
    mine.write_bytes(b"in progress")
    _make(out)
    assert not stale.exists() and mine.exists() and out.exists()


def test_a_perturbed_run_is_recorded_and_refused_as_another_configuration(tmp_path):
    """``--perturb``: the robot demos change (their actions are the expert's corrections),
    the demonstrator's do not, the file records it, and it is part of the configuration."""
    from ohil.config import to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    units = gen.primitive_units(p, "train", seed=0)[:2]
    jobs = {amp: gen.Job("primitives", to_dict(p.env), 2, "train", perturb=amp) for amp in (0.0, 0.2)}
    for amp, job in jobs.items():
        gen.generate(units, job, tmp_path / f"{amp}.h5", {"seed": 0})
    with h5py.File(tmp_path / "0.0.h5") as clean, h5py.File(tmp_path / "0.2.h5") as noisy:
        assert clean.attrs["expert_perturbation"] == 0.0 and noisy.attrs["expert_perturbation"] == 0.2
        for name in clean["data"]:
            a, b = clean["data"][name], noisy["data"][name]
            same = np.array_equal(a["obs/image"][()], b["obs/image"][()])
            assert same == (a.attrs["embodiment"] == "demonstrator"), name
    with pytest.raises(DataError, match="another configuration"):
        gen.generate(units, jobs[0.0], tmp_path / "0.2.h5", {"seed": 0})


def test_a_dropping_run_is_recorded_and_refused_as_another_configuration(tmp_path):
    """``--drop``: the robot's pick demos change (they drop their object and go back for it:
    longer), the demonstrator's do not, the file records the share, and it is part of the
    configuration; so is ``--drop-grip`` (the fingers closed while the expert waits: other robot
    states)."""
    from ohil.config import to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    units = [u for u in gen.primitive_units(p, "train", seed=0) if u.env == "pick-place"][:1]
    runs = {"clean": (0.0, "open"), "open": (1.0, "open"), "closed": (1.0, "closed")}
    jobs = {k: gen.Job("primitives", to_dict(p.env), 2, "train", drop=d, drop_grip=g) for k, (d, g) in runs.items()}
    for k, job in jobs.items():
        gen.generate(units, job, tmp_path / f"{k}.h5", {"seed": 0})
    files = {k: h5py.File(tmp_path / f"{k}.h5") for k in runs}
    try:
        assert [f.attrs["expert_drop"] for f in files.values()] == [0.0, 1.0, 1.0]
        assert [f.attrs["expert_drop_grip"] for f in files.values()] == ["open", "open", "closed"]
        clean, dropped, closed = (files[k]["data"] for k in runs)
        for name in clean:
            a, b, c = clean[name], dropped[name], closed[name]
            if a.attrs["embodiment"] == "demonstrator":
                np.testing.assert_array_equal(a["obs/image"][()], b["obs/image"][()])
            else:
                assert len(b["actions"]) > len(a["actions"]) and len(c["actions"]) > len(a["actions"]), name
                n = min(len(b["actions"]), len(c["actions"]))
                assert not np.array_equal(b["obs/state"][:n], c["obs/state"][:n]), name
    finally:
        for f in files.values():
            f.close()
    with pytest.raises(DataError, match="another configuration"):
        gen.generate(units, jobs["clean"], tmp_path / "open.h5", {"seed": 0})
    with pytest.raises(DataError, match="another configuration"):
        gen.generate(units, jobs["closed"], tmp_path / "open.h5", {"seed": 0})


def test_a_larger_render_keeps_the_episodes_seed_for_seed(tiny, tmp_path):
    """`--image-size` renders the same demos larger: every state, action and privileged
    position equals the preset's store's, only the frames differ in size (the recorded env
    config says which); the frames agree with the small ones once area-resized."""
    import torch
    from torch.nn import functional as F

    out = tmp_path / "big.h5"
    cmd = [sys.executable, "-m", "ohil.cli", "generate", "primitives", "--preset", "tiny", "--image-size", "64"]
    r = subprocess.run([*cmd, "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    small, big = PrimitiveDataset(tiny), PrimitiveDataset(out)
    assert big.image_shape == (64, 64) and big.attrs["env_config"]["image_size"] == [64, 64]
    names = small.demo_names("train", "robot")
    assert names == big.demo_names("train", "robot")
    a, b = small.read(names[0]), big.read(names[0])
    for key in ("state", "action"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)
    np.testing.assert_array_equal(
        small.file["data"][names[0]]["obs"]["privileged"][()], big.file["data"][names[0]]["obs"]["privileged"][()]
    )
    shrunk = F.interpolate(torch.as_tensor(b["image"]).permute(0, 3, 1, 2).float(), size=(32, 32), mode="area")
    diff = (shrunk - torch.as_tensor(a["image"]).permute(0, 3, 1, 2).float()).abs().mean()
    assert diff < 12, f"the large frames are not the same scene (mean |difference| {diff:.1f} of 255)"


def test_a_larger_compound_render_keeps_the_tasks_seed_for_seed(tiny_compound, tmp_path):
    """`ohil generate compound --image-size` renders the same tasks larger (what a policy of that
    size composes on, its phase predictors reading the frames area-resized): every episode's
    boundaries, phases and actions equal the preset's store's; only the frames' size differs."""
    import json

    out = tmp_path / "of1_64.h5"
    cmd = [sys.executable, "-m", "ohil.cli", "generate", "compound", "--suite", "order-fulfillment-1", "--count", "1"]
    r = subprocess.run(
        [*cmd, "--preset", "tiny", "--image-size", "64", "--out", str(out)], capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    with h5py.File(tiny_compound) as f, h5py.File(out) as g:
        assert json.loads(g.attrs["env_config"])["image_size"] == [64, 64]
        for embodiment in ("robot", "demonstrator"):
            a, b = f["data/task_000000"][embodiment], g["data/task_000000"][embodiment]
            assert a.attrs["boundaries"] == b.attrs["boundaries"]
            for key in ("phase", "primitive", "actions"):
                if key in a:
                    np.testing.assert_array_equal(a[key][()], b[key][()], err_msg=f"{embodiment} {key}")
            assert a["obs/image"].shape[1:3] == (32, 32) and b["obs/image"].shape[1:3] == (64, 64)

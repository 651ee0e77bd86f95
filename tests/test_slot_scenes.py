"""Scene stores (`ohil generate scenes`) and the slot head trained on them beside a frozen body
(`ohil train slot`): determinism and sharding, occupancy that matches the scene, the store's
checks, the trainer's refusals, that only the new slot look learns, and that it can learn."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from ohil.data.store import DataError


def _scenes(out, count, split="train", image_size=None, shard=0, num_shards=1, seed=0):
    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen
    from ohil.data.scenes import SCENES_PER_UNIT, scene_units

    p = get_preset("tiny")
    if image_size is not None:
        p.env.image_size = (image_size, image_size)
    job = gen.Job("scenes", to_dict(p.env), SCENES_PER_UNIT, split)
    attrs = {"command": "test", "git_rev": "test", "seed": seed, "preset": "tiny"}
    return gen.generate(scene_units(count, split, seed), job, out, attrs, shard=shard, num_shards=num_shards)


@pytest.fixture(scope="module")
def small_units(request):
    """Scene units of 3 scenes, so that a few scenes make several units (and shards)."""
    from ohil.data import scenes

    old, scenes.SCENES_PER_UNIT = scenes.SCENES_PER_UNIT, 3
    request.addfinalizer(lambda: setattr(scenes, "SCENES_PER_UNIT", old))


@pytest.fixture(scope="module")
def train_scenes(tmp_path_factory, small_units):
    out = tmp_path_factory.mktemp("scenes") / "train.h5"
    assert _scenes(out, 16)["merged"]
    return out


@pytest.fixture(scope="module")
def bodies(tiny, tmp_path_factory):
    """A tiny release-point body (2 steps on the tiny data) and the oracle it was trained with."""
    from ohil.config import BCConfig
    from ohil.data.dataset import PrimitiveDataset
    from ohil.train.bc import OracleTrainable
    from ohil.train.loop import LoopConfig, train
    from ohil.train.perception import PerceptionOptions, PerceptionTrainable

    root = tmp_path_factory.mktemp("bodies")
    dataset = PrimitiveDataset(tiny)
    oracle = OracleTrainable(dataset, BCConfig(steps=2, batch_size=16, eval_every=2), 0, release_point=True)
    train(oracle, LoopConfig(steps=2, eval_every=2), root / "oracle")
    options = PerceptionOptions(controller=str(root / "oracle"), release_point=True)
    task = PerceptionTrainable(dataset, BCConfig(steps=2, batch_size=8, shift=0), 0, options)
    train(task, LoopConfig(steps=2, eval_every=2), root / "body")
    return {"body": root / "body", "oracle": root / "oracle"}


def test_a_scene_store_is_the_same_from_any_number_of_shards_and_its_occupancy_matches_the_scene(
    train_scenes, tmp_path, sim
):
    from ohil.config import get_preset, to_dict
    from ohil.data import store
    from ohil.data.scenes import read_scenes
    from ohil.sim.tasks import INSIDE_SLOTS

    one = read_scenes(train_scenes)
    sharded = tmp_path / "sharded.h5"
    first = _scenes(sharded, 16, shard=0, num_shards=2)
    assert not first["merged"] and (tmp_path / "sharded.h5.parts").is_dir()  # shard 0's parts wait for shard 1
    assert _scenes(sharded, 16, shard=1, num_shards=2)["merged"]
    two = read_scenes(sharded)
    for k in ("image", "state", "descriptor", "occupied", "centre", "seed"):
        np.testing.assert_array_equal(one[k], two[k])
    assert len(one["image"]) == 16 and one["image"].shape[1:] == (32, 32, 3) and one["texture_split"] == "train"
    assert _scenes(sharded, 16)["already_complete"]
    counts = one["occupied"].sum(1)
    assert (counts == 0).any() and (counts > 0).any()  # empty bins and bins with objects, as the sampler draws

    # every scene reset again from its recorded task and seed: the spots called full hold an object
    env = sim.make("pick-place", **{**to_dict(get_preset("tiny").env), "texture_split": "train"})
    with store.open_store(train_scenes, "scenes") as f:
        tasks = [store.task_from_json(t) for t in f["data/task"][()]]
    for i, spec in enumerate(tasks):
        assert spec.layout == "bin"
        obs, _ = env.reset(seed=int(one["seed"][i]), options={"task": spec})
        np.testing.assert_array_equal(obs["image"], one["image"][i])
        centre = env.receptacle_xy("bin")
        np.testing.assert_allclose(one["centre"][i], centre, atol=1e-6)
        for j in spec.preplaced:
            xy = env.object_pos(j)[:2] - centre
            assert one["occupied"][i][int(np.argmax(INSIDE_SLOTS @ xy))], (i, j)
        assert one["occupied"][i].sum() == len(spec.preplaced), i  # one object a spot


def test_a_scene_store_is_checked_and_refused_where_demos_are_needed(train_scenes, tmp_path):
    from ohil.data.dataset import PrimitiveDataset
    from ohil.data.inspect import info, validate

    summary = validate(train_scenes)
    assert summary["kind"] == "scenes" and summary["scenes"] == 16
    assert sum(summary["scenes_by_objects_in_bin"].values()) == 16
    with pytest.raises(DataError, match="ohil train slot"):
        PrimitiveDataset(train_scenes)
    with pytest.raises(DataError, match="scenes must be at least 1"):
        _scenes(tmp_path / "none.h5", 0)
    bad = tmp_path / "bad.h5"
    bad.write_bytes(b"not hdf5")
    with pytest.raises(DataError, match="not a readable HDF5"):
        info(bad)


def test_the_slot_look_alone_trains_on_scenes_beside_the_frozen_body(bodies, train_scenes, tmp_path, small_units):
    from ohil.data.scenes import read_scenes
    from ohil.learners import load_learner
    from ohil.models.images import images_to_tensor
    from ohil.train.loop import LoopConfig
    from ohil.train.slot import SlotConfig, SlotTrainable, train_slot

    cfg = SlotConfig(str(bodies["body"]), str(train_scenes), crop=3, batch_size=8)
    task = SlotTrainable(cfg, 0)
    assert task.new == ["slot_look", "slot_look_head"]
    assert task.scene_counts == {"train": 14, "validation": 2}  # the last tenth validates without --val-scenes
    # the crops centre on the body's own estimate of the bin's centre, never the true one
    body, _ = load_learner(bodies["body"])
    scenes = read_scenes(train_scenes)
    with torch.no_grad():
        est = body.perception(
            images_to_tensor(scenes["image"][:14]), torch.as_tensor(scenes["state"][:14]),
            torch.as_tensor(scenes["descriptor"][:14]),
        )["centre"][:, 3:5]  # fmt: skip
    torch.testing.assert_close(task.train_data["centre"], est)
    assert not torch.allclose(est, torch.as_tensor(scenes["centre"][:14]))
    assert all(torch.equal(a["images"], b["images"]) for a, b in [(task.sample_batch(3), task.sample_batch(3))])

    summary = train_slot(cfg, LoopConfig(steps=2, eval_every=2), tmp_path / "slot")
    assert summary["finished"]
    learner, ckpt = load_learner(tmp_path / "slot")
    assert learner.perception.config.slot_crop == 3 and learner.release_point
    assert ckpt["config"]["task"]["slot"]["new_parameters"] == ["slot_look", "slot_look_head"]
    before, after = body.state_dict(), learner.state_dict()
    assert {k.split(".")[1] for k in after if k not in before} == {"slot_look", "slot_look_head"}
    assert all(torch.equal(before[k], after[k]) for k in after if k in before)  # the body, bit for bit
    assert set(before) - set(after) == {k for k in before if k.startswith("perception.slot_head.")}
    metrics = [line for line in (tmp_path / "slot" / "metrics.jsonl").read_text().splitlines()]
    assert "val_slot_missed" in metrics[-1] and "val_slot_called_full" in metrics[-1]


def test_the_slot_look_can_fit_a_few_scenes(bodies, train_scenes):
    """Learning: 80 steps on 8 scenes take the training loss well below its start."""
    from ohil.train.slot import SlotConfig, SlotTrainable

    torch.manual_seed(0)
    task = SlotTrainable(SlotConfig(str(bodies["body"]), str(train_scenes), crop=3, batch_size=8), 0)
    task.train_data = {k: v[:8] for k, v in task.train_data.items()}
    batch = task._rows(task.train_data, np.arange(8))
    params = [p for p in task.model.parameters() if p.requires_grad]
    opt = torch.optim.Adam(params, lr=3e-3)
    first = None
    for _ in range(80):
        loss, _ = task.loss(task.model, batch)
        first = first if first is not None else float(loss.detach())
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < 0.3 * first, (first, float(loss))


def test_train_slot_refuses_what_it_cannot_use(bodies, train_scenes, tmp_path, small_units):
    from ohil.checkpoints import CheckpointError
    from ohil.train.slot import SlotConfig, SlotTrainable

    with pytest.raises(CheckpointError, match="release-point perception body"):
        SlotTrainable(SlotConfig(str(bodies["oracle"]), str(train_scenes)), 0)
    val = tmp_path / "val.h5"
    _scenes(val, 3, split="validation")
    with pytest.raises(DataError, match="training textures only"):
        SlotTrainable(SlotConfig(str(bodies["body"]), str(val)), 0)
    with pytest.raises(DataError, match="--val-scenes takes the validation textures"):
        SlotTrainable(SlotConfig(str(bodies["body"]), str(train_scenes), val_scenes=str(train_scenes)), 0)
    bigger = tmp_path / "bigger.h5"
    _scenes(bigger, 3, image_size=48)
    with pytest.raises(DataError, match="image_size"):
        SlotTrainable(SlotConfig(str(bodies["body"]), str(bigger)), 0)


def test_the_cli_generates_scenes_and_trains_a_slot_head(bodies, tmp_path):
    def ohil(*args):
        return subprocess.run([sys.executable, "-m", "ohil.cli", *args], capture_output=True, text=True)

    scenes = tmp_path / "s.h5"
    r = ohil("generate", "scenes", "--preset", "tiny", "--scenes", "6", "--out", str(scenes))
    assert r.returncode == 0 and "wrote" in r.stdout, r.stderr
    assert (tmp_path / "s.config.json").exists()
    r = ohil("train", "slot", "--body", str(bodies["body"]), "--scenes", str(scenes), "--out", str(tmp_path / "run"),
             "--crop", "3", "--steps", "2", "--batch-size", "4", "--threads", "1")  # fmt: skip
    assert r.returncode == 0 and "free spots called full" in r.stdout, r.stderr
    assert (tmp_path / "run" / "config.json").exists() and (tmp_path / "run" / "best.pt").exists()
    r = ohil("train", "slot", "--body", str(bodies["body"]), "--scenes", str(scenes), "--out", str(tmp_path / "run"),
             "--crop", "3", "--steps", "4", "--batch-size", "4", "--threads", "1", "--resume")  # fmt: skip
    assert r.returncode == 0 and "at step 4" in r.stdout, r.stderr
    r = ohil("train", "slot", "--body", str(tmp_path / "nothing.pt"), "--scenes", str(scenes), "--out",
             str(tmp_path / "run2"))  # fmt: skip
    assert r.returncode == 2 and "no checkpoint" in r.stderr and "Traceback" not in r.stderr

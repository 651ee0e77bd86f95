"""Scenes: the first frames of fresh pick & place scenes with a bin, for the slot head.

A release-point body's slot head says which of the bin's four spots already hold an object,
on an episode's first frame alone (the body holds the release point from then on). Which spots
are full is a property of the scene, not of any demo, so its training frames need no expert:
a reset and a render each. Demos give few such frames, and a slot look trained on them learns
the demos' frames by heart (docs/perception.md, "The slot head's pilots"); thousands of fresh
scenes are cheap. Made by ``ohil generate scenes`` through the same sharded, resumable runner
as the demonstrations (:func:`ohil.data.generate.generate`): a unit is a block of
:data:`SCENES_PER_UNIT` scenes, each a pure function of the base seed, the split and its index.

Layout (``kind = "scenes"``)::

    /                 attrs: schema_version, kind, texture_split, env_config (JSON), command,
                             git_rev, seed, preset, image_shape, scenes, run_hash, created
    /data/image       (N, H, W, 3) uint8: the robot's first frame, LZF-compressed
    /data/state       (N, S) float32: the robot state at that frame
    /data/descriptor  (N, 17) float32: the told task descriptor (what the conditioned rung reads)
    /data/occupied    (N, 4) bool: which spots (:data:`ohil.sim.tasks.INSIDE_SLOTS`) hold an object
    /data/centre      (N, 2) float32: the bin's true centre (to score, never to act)
    /data/task, /data/placement, /data/seed: each scene's TaskSpec and placement (JSON) and reset seed

Every bin scene is kept, an empty bin too (all spots free), in the proportions the task
sampler draws them.
"""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np

from ohil.data import store
from ohil.data.store import DataError
from ohil.seeds import derive_seed

SCENES_PER_UNIT = 100
"""Scenes per unit of work (one part file each)."""
SCENE_STREAMS = {"train": 10, "validation": 11, "test": 12}
"""Seed streams of the scenes' units, apart from the demonstrations' (:data:`ohil.data.generate.SEED_RANGES`)."""
FIELDS = ("image", "state", "descriptor", "occupied", "centre", "task", "placement", "seed")


def scene_units(count: int, split: str, seed: int) -> list:
    """Units of ``count`` scenes in all (the last block may be short): ``Unit.env`` is the
    block's size, encoded in the unit so that the job stays the same for every unit."""
    from ohil.data.generate import Unit

    if count < 1:
        raise DataError(f"--scenes must be at least 1, got {count}")
    blocks = -(-count // SCENES_PER_UNIT)
    return [
        Unit(
            j,
            f"pick-place:{min(SCENES_PER_UNIT, count - j * SCENES_PER_UNIT)}",
            derive_seed(seed, SCENE_STREAMS[split], j),
        )
        for j in range(blocks)
    ]


def bin_scene(unit_seed: int, k: int, split: str):
    """Scene ``k`` of a unit: the first bin pick & place task the unit's stream draws for it,
    and the reset seed of its placement."""
    from ohil import sim

    for attempt in range(1000):
        spec = sim.ENVS["pick-place"](np.random.default_rng(derive_seed(unit_seed, k, attempt)), split)
        if spec.layout == "bin":
            return spec, derive_seed(unit_seed, k, attempt, 1)
    raise RuntimeError("the pick & place sampler drew no bin scene in 1000 tries")  # pragma: no cover


def run_unit(unit, job, path: Path) -> tuple[int, int]:
    """Render ``unit``'s scenes into the part file ``path``; return (frames, 0)."""
    from ohil.data.generate import _env
    from ohil.learners.conditioned import task_descriptor
    from ohil.train.bc import occupied_slots

    env = _env("pick-place", job, "robot")
    count = int(unit.env.split(":")[1])
    rows = {k: [] for k in FIELDS}
    for k in range(count):
        spec, seed = bin_scene(unit.seed, k, job.texture_split)
        obs, _ = env.reset(seed=seed, options={"task": spec})
        placement = store.placement_to_json(env.placement)
        rows["image"].append(obs["image"])
        rows["state"].append(np.asarray(obs["state"], np.float32))
        rows["descriptor"].append(task_descriptor(spec))
        rows["occupied"].append(occupied_slots(spec, placement))
        rows["centre"].append(np.asarray(env.receptacle_xy(spec.primitives[0].receptacle), np.float32))
        rows["task"].append(store.task_to_json(spec))
        rows["placement"].append(placement)
        rows["seed"].append(seed)
    tmp = store.tmp_path_for(path)
    with h5py.File(tmp, "w") as f:
        _write_rows(f, rows)
        f.attrs.update(failures=0, seed=unit.seed, complete=True)
    store.finish_atomically(tmp, path)
    return count, 0


def _write_rows(group, rows: dict) -> None:
    strings = h5py.string_dtype()
    for k in FIELDS:
        if k in ("task", "placement"):
            group.create_dataset(k, data=np.asarray(rows[k], dtype=object), dtype=strings)
        elif k == "image":
            images = np.asarray(rows[k], np.uint8)
            group.create_dataset(k, data=images, chunks=(1, *images.shape[1:]), compression="lzf")
        else:
            group.create_dataset(k, data=np.asarray(rows[k]))


def merge(units: list, job, parts: Path, out: Path, root_attrs: dict) -> None:
    """Every part's scenes, in unit order, into ``out`` (written beside it, then renamed)."""
    from ohil.data.generate import part_path

    rows = {k: [] for k in FIELDS}
    for u in units:
        with h5py.File(part_path(parts, u.index), "r") as part:
            for k in FIELDS:
                values = part[k][()]
                rows[k] += [v.decode() if isinstance(v, bytes) else v for v in values]
    tmp = out.with_name(f".{out.name}.merge.tmp")
    out.parent.mkdir(parents=True, exist_ok=True)
    with h5py.File(tmp, "w") as f:
        _write_rows(f.create_group("data"), rows)
        root = {
            "schema_version": store.SCHEMA_VERSION,
            "kind": "scenes",
            "texture_split": job.texture_split,
            "env_config": job.env_config,
            "image_shape": list(rows["image"][0].shape),
            "scenes": len(rows["seed"]),
            **root_attrs,
        }
        store.write_root_attrs(f, {k: v for k, v in root.items() if v is not None})
    store.finish_atomically(tmp, out)


def read_scenes(path: str | Path) -> dict:
    """A scene store in memory: ``{field: array}`` plus ``texture_split``, ``env_config`` and
    ``path``; a clear :class:`DataError` if the file is not one."""
    path = Path(path)
    with store.open_store(path, "scenes") as f:
        missing = [k for k in FIELDS if k not in f["data"]]
        if missing:
            raise DataError(f"{path}: a scene store without {missing}; regenerate it with `ohil generate scenes`")
        out = {k: f["data"][k][()] for k in FIELDS if k not in ("task", "placement")}
        out.update(
            texture_split=str(f.attrs["texture_split"]),
            env_config=store.root_attr(f, "env_config"),
            path=str(path),
        )
    n = len(out["image"])
    if any(len(out[k]) != n for k in ("state", "descriptor", "occupied", "centre")) or out["occupied"].shape[1:] != (
        4,
    ):
        raise DataError(f"{path}: its arrays disagree in length or shape; regenerate it with `ohil generate scenes`")
    return out

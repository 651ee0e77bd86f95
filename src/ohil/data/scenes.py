"""Scenes: the first frames of fresh scenes, with a bin for the slot head or with two containers
for the receptacle verifier.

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

``--layout containers`` (root attr ``layout``; a store without it is a bin store) draws scenes
with two containers instead, push and pick & place in turn, for ``ohil train verifier``: there
``centre`` is the named container's true centre, ``/data/other`` (N, 2) the other's, and
``occupied`` is all False (no bin). A bin store's ``other`` is NaN.

``--layout pushes`` takes its frames from within pushes, not from their first frames: each
episode is a fresh push task (a bin's or a container's, as the push sampler draws them) that
the scripted expert performs with DART noise on its reach (:data:`PUSH_PERTURB`), and
:data:`FRAMES_PER_PUSH` frames at distinct steps drawn uniformly over its plan are kept (the
first frame among them as often as any other). ``centre`` is where the pushed receptacle
stands at that frame, the hand beside or behind it: what ``ohil train locator --point pushed``
trains on. Each row's ``seed`` is its episode's reset seed.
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
CONTAINER_STREAM_OFFSET = 10
"""A layout's streams: :data:`SCENE_STREAMS` plus this times the layout's place in :data:`LAYOUTS`
(bin 0, containers 1, pushes 2: each apart from the others')."""
LAYOUTS = {"bin": "pick-place", "containers": "containers", "pushes": "pushes"}
"""A store's layout -> the prefix of its units' ``env`` (a bin unit's is its suite, as before)."""
FRAMES_PER_PUSH = 4
"""Frames kept from each push episode of a ``pushes`` store (at distinct steps)."""
PUSH_PERTURB = 0.3
"""DART noise (action units) on a ``pushes`` episode's executed reach, as the DART demos' (so the
hand stands where a policy that errs a little puts it, not only on the expert's path)."""
FIELDS = ("image", "state", "descriptor", "occupied", "centre", "other", "task", "placement", "seed")


def scene_units(count: int, split: str, seed: int, layout: str = "bin") -> list:
    """Units of ``count`` scenes in all (the last block may be short): ``Unit.env`` is the
    layout's prefix (:data:`LAYOUTS`) and the block's size, encoded in the unit so that the job
    stays the same for every unit."""
    from ohil.data.generate import Unit

    if count < 1:
        raise DataError(f"--scenes must be at least 1, got {count}")
    if layout not in LAYOUTS:
        raise DataError(f"--layout must be one of {sorted(LAYOUTS)}, got {layout!r}")
    stream = SCENE_STREAMS[split] + CONTAINER_STREAM_OFFSET * list(LAYOUTS).index(layout)
    blocks = -(-count // SCENES_PER_UNIT)
    return [
        Unit(j, f"{LAYOUTS[layout]}:{min(SCENES_PER_UNIT, count - j * SCENES_PER_UNIT)}", derive_seed(seed, stream, j))
        for j in range(blocks)
    ]


def unit_layout(unit) -> str:
    """The layout a unit's scenes have (from its ``env``)."""
    prefix = unit.env.split(":")[0]
    return next((k for k, v in LAYOUTS.items() if v == prefix), "bin")


def bin_scene(unit_seed: int, k: int, split: str):
    """Scene ``k`` of a unit: the first bin pick & place task the unit's stream draws for it,
    and the reset seed of its placement."""
    from ohil import sim

    for attempt in range(1000):
        spec = sim.ENVS["pick-place"](np.random.default_rng(derive_seed(unit_seed, k, attempt)), split)
        if spec.layout == "bin":
            return spec, derive_seed(unit_seed, k, attempt, 1)
    raise RuntimeError("the pick & place sampler drew no bin scene in 1000 tries")  # pragma: no cover


def container_scene(unit_seed: int, k: int, split: str):
    """Scene ``k`` of a containers unit: its suite (push for even ``k``, pick & place for odd),
    the first two-container task that suite's stream draws for it, and the reset seed."""
    from ohil import sim

    suite = ("push", "pick-place")[k % 2]
    for attempt in range(1000):
        spec = sim.ENVS[suite](np.random.default_rng(derive_seed(unit_seed, k, attempt)), split)
        if spec.layout == "containers":
            return suite, spec, derive_seed(unit_seed, k, attempt, 1)
    raise RuntimeError(f"the {suite} sampler drew no two-container scene in 1000 tries")  # pragma: no cover


def push_frames(env, spec, seed: int, frames: int):
    """Reset ``env`` to the push ``spec`` with ``seed`` and let the expert push, with
    :data:`PUSH_PERTURB` of DART noise on its reach: yields ``frames`` observations at distinct
    steps of its plan, drawn uniformly (fewer if the plan is shorter), each as the episode stood
    before that step's action. A pure function of its arguments."""
    from ohil.experts import PERTURB_CORRELATION, Expert

    obs, _ = env.reset(seed=seed, options={"task": spec})
    expert = Expert(env, seed=np.random.SeedSequence([seed, 7]))
    rng = np.random.default_rng([seed, 19])
    noise, keep, t = np.zeros(3), None, 0
    while not expert.done:
        action, _ = expert.act()
        if keep is None:  # the plan exists from its first step on
            length = expert.lengths[0]
            keep = set(rng.choice(length, min(frames, length), replace=False).tolist())
        if t in keep:
            yield obs
        innovation = rng.normal(size=3) * np.sqrt(1 - PERTURB_CORRELATION**2)
        noise = PERTURB_CORRELATION * noise + innovation
        executed = action.copy()
        executed[:3] = np.clip(action[:3] + PUSH_PERTURB * noise, -1.0, 1.0)
        render = t + 1 in keep
        obs, _, _, _, info = env.step(executed, render=render)
        t += 1
        if info.get("unstable") or t >= max(keep) + 1:
            return


def _frames(unit, job):
    """``(env, spec, reset seed, observation)`` for each scene of ``unit``: a fresh scene's first
    frame (bin and container layouts), or frames from within pushes (``pushes``)."""
    from ohil import sim
    from ohil.data.generate import _env

    layout = unit_layout(unit)
    count = int(unit.env.split(":")[1])
    if layout != "pushes":
        for k in range(count):
            if layout == "bin":
                suite, (spec, seed) = "pick-place", bin_scene(unit.seed, k, job.texture_split)
            else:
                suite, spec, seed = container_scene(unit.seed, k, job.texture_split)
            env = _env(suite, job, "robot")  # one per suite and process (sim.cached_make)
            yield env, spec, seed, env.reset(seed=seed, options={"task": spec})[0]
        return
    env, made, episode = _env("push", job, "robot"), 0, 0
    while made < count:
        rng = np.random.default_rng(derive_seed(unit.seed, episode))
        spec, seed = sim.ENVS["push"](rng, job.texture_split), derive_seed(unit.seed, episode, 1)
        for obs in push_frames(env, spec, seed, min(FRAMES_PER_PUSH, count - made)):
            yield env, spec, seed, obs
            made += 1
        episode += 1


def run_unit(unit, job, path: Path) -> tuple[int, int]:
    """Render ``unit``'s scenes into the part file ``path``; return (frames, 0)."""
    from ohil.learners.conditioned import task_descriptor
    from ohil.sim.tasks import other_container
    from ohil.train.bc import occupied_slots

    count = int(unit.env.split(":")[1])
    rows = {k: [] for k in FIELDS}
    for env, spec, seed, obs in _frames(unit, job):
        placement = store.placement_to_json(env.placement)
        named = spec.primitives[0].receptacle
        rows["image"].append(obs["image"])
        rows["state"].append(np.asarray(obs["state"], np.float32))
        rows["descriptor"].append(task_descriptor(spec))
        rows["occupied"].append(occupied_slots(spec, placement) if spec.layout == "bin" else np.zeros(4, bool))
        rows["centre"].append(np.asarray(env.receptacle_xy(named), np.float32))
        other = env.receptacle_xy(other_container(named)) if spec.layout == "containers" else (np.nan, np.nan)
        rows["other"].append(np.asarray(other, np.float32))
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
            "layout": unit_layout(units[0]),
            **root_attrs,
        }
        store.write_root_attrs(f, {k: v for k, v in root.items() if v is not None})
    store.finish_atomically(tmp, out)


def read_scenes(path: str | Path) -> dict:
    """A scene store in memory: ``{field: array}`` plus ``texture_split``, ``layout``,
    ``env_config`` and ``path``; a clear :class:`DataError` if the file is not one. A bin store
    written before ``other`` existed gets it as NaN."""
    path = Path(path)
    with store.open_store(path, "scenes") as f:
        missing = [k for k in FIELDS if k not in f["data"] and k != "other"]
        if missing:
            raise DataError(f"{path}: a scene store without {missing}; regenerate it with `ohil generate scenes`")
        out = {k: f["data"][k][()] for k in FIELDS if k not in ("task", "placement") and k in f["data"]}
        out.update(
            texture_split=str(f.attrs["texture_split"]),
            layout=str(f.attrs.get("layout", "bin")),
            env_config=store.root_attr(f, "env_config"),
            path=str(path),
        )
    n = len(out["image"])
    out.setdefault("other", np.full((n, 2), np.nan, np.float32))
    if any(len(out[k]) != n for k in ("state", "descriptor", "occupied", "centre", "other")) or out["occupied"].shape[
        1:
    ] != (4,):
        raise DataError(f"{path}: its arrays disagree in length or shape; regenerate it with `ohil generate scenes`")
    return out


def scene_targets(path: str | Path) -> np.ndarray:
    """(N, 3) each scene's pick target, where it stands: the object's x and y as placed, and its
    half height (its centre, on the table top); NaN rows for a push (no target). From the
    store's own task specs and placements, so any scene store has them."""
    return scene_objects(path)[0]


def scene_objects(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Each pick scene's objects on the table, where they stand (x and y as placed, half height),
    from the store's own task specs and placements: (N, 3) the target (:func:`scene_targets`) and
    (N, M, 3) the others, M the most any scene has, NaN rows padding them; a push's rows are all
    NaN. Objects pre-placed in a receptacle are left out (a pick never targets them). The others
    are the distractors the target verifier trains on."""
    with store.open_store(Path(path), "scenes") as f:
        tasks, placements = f["data"]["task"].asstr()[()], f["data"]["placement"].asstr()[()]
    targets = np.full((len(tasks), 3), np.nan, np.float32)
    rows = []
    for i, (t, p) in enumerate(zip(tasks, placements, strict=True)):
        spec = store.task_from_json(t)
        obj = spec.primitives[0].obj
        if spec.primitives[0].kind == "push" or obj is None:
            rows.append([])
            continue
        placed = store.placement_from_json(p)
        stands = {j: (*placed.objects[j][:2], spec.objects[j].half_size[2]) for j in range(len(spec.objects))}
        targets[i] = stands[obj]
        rows.append([xyz for j, xyz in stands.items() if j != obj and j not in spec.preplaced])
    others = np.full((len(rows), max([len(r) for r in rows] + [1]), 3), np.nan, np.float32)
    for i, r in enumerate(rows):
        if r:
            others[i, : len(r)] = r
    return targets, others

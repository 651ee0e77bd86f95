"""Sharded, resumable generation of primitive and compound demonstration data.

Work is cut into *units*: one primitive subtask (K demos by each embodiment) or one
compound task (one demo by each). Each unit is a pure function of (config, base seed,
split, unit index), written to its own part file ``OUT.parts/unit-000123.h5`` through a
temporary file and a rename, so a killed run leaves only whole parts behind and a rerun
of the same command does only what is missing. ``--shard i --num-shards n`` takes the
units with ``index % n == i``; ``--workers`` spreads them over processes. When every part
exists, they are merged (again atomically) into ``OUT``. The same seed gives the same
bytes of data whatever the number of workers or shards.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ohil.config import EnvConfig, Preset, to_dict
from ohil.data import store
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.faults import kill_point
from ohil.parallel import worker_pool
from ohil.progress import tqdm
from ohil.seeds import derive_seed

SEED_RANGES = {"train": 0, "test": 1, "validation": 2, "compound-test": 3, "primitive-validation": 4}
"""Disjoint seed streams: primitive train / test / validation data and compound validation / test tasks."""
MAX_ATTEMPTS = 5
"""Expert episodes tried per wanted demo before the unit fails (only successes are kept)."""
DROP_ATTEMPTS = 12
"""The same with ``--drop``: a pick that drops its object fails more often (a cylinder rolls
away, a box lands on its edge), and a DART expert fails on some placements already."""
VALID_FRACTION = store.VALID_FRACTION


@dataclass(frozen=True)
class Unit:
    """One piece of work: a primitive subtask or a compound task."""

    index: int
    env: str
    """Env whose sampler makes the task (``pick-place``, ``push`` or a compound suite)."""
    seed: int


@dataclass(frozen=True)
class Job:
    """Everything a worker needs; the same for every unit of a run."""

    kind: str
    """``primitives``, ``compound`` or ``scenes`` (first frames, :mod:`ohil.data.scenes`)."""
    env_config: dict
    demos: int
    """Demos per embodiment per unit."""
    texture_split: str
    perturb: float = 0.0
    """DART-style noise on the robot expert's executed actions (:func:`ohil.experts.run_expert`);
    the recorded actions stay the expert's. 0: none."""
    drop: float = 0.0
    """Share of the robot's picks made to drop their object once in the carry, the expert then
    going back for it (:func:`ohil.experts.run_expert`'s ``drop``). 0: none."""
    drop_grip: str = "open"
    """The fingers while the expert waits after a drop: ``open`` or ``closed`` (again, on nothing)."""


def primitive_units(preset: Preset, split: str, seed: int) -> list[Unit]:
    d = preset.data
    kinds = ["pick-place"] * d.pick_place_subtasks + ["push"] * d.push_subtasks
    stream = SEED_RANGES["primitive-validation" if split == "validation" else split]
    return [Unit(j, env, derive_seed(seed, stream, j)) for j, env in enumerate(kinds)]


def compound_units(suite: str, count: int, split: str, seed: int) -> list[Unit]:
    stream = SEED_RANGES["validation" if split == "validation" else "compound-test"]
    return [Unit(j, suite, derive_seed(seed, stream, j)) for j in range(count)]


# ------------------------------------------------------------------ one unit
def _env(name: str, job: Job, embodiment: str):
    from ohil import sim

    cfg = {**job.env_config, "embodiment": embodiment, "texture_split": job.texture_split}
    cfg.pop("render_size", None)
    return sim.cached_make(name, **cfg)


def _successful_episodes(
    env, spec, base_seed: int, code: int, count: int, perturb: float = 0.0, drop: float = 0.0, drop_grip: str = "open"
):
    """``count`` successful expert episodes of ``spec``, each from a new placement."""
    from ohil.experts import run_expert

    episodes, failures = [], 0
    attempts = DROP_ATTEMPTS if drop > 0 else MAX_ATTEMPTS
    for k in range(count):
        for attempt in range(attempts):
            seed = derive_seed(base_seed, code, k, attempt)
            ep = run_expert(env, seed=seed, options={"task": spec}, perturb=perturb, drop=drop, drop_grip=drop_grip)
            if ep.success:
                episodes.append((seed, ep, env.placement))
                break
            failures += 1
        else:
            raise RuntimeError(f"the expert failed {attempts} times in a row on {spec.name} (seed {base_seed})")
    return episodes, failures


def _release_point(env, spec, placement) -> np.ndarray:
    """Where the expert of a pick demo released its object (:meth:`TabletopEnv.release_point`
    at the demo's start): its scene set up again from the placement, for ``--release-point``
    training to read instead of setting every demo up again at each start."""
    env.reset(options={"task": spec, "placement": placement})
    return np.asarray(env.release_point(spec.primitives[0].receptacle), np.float32)


def run_unit(unit: Unit, job: Job, path: Path) -> tuple[int, int]:
    """Generate ``unit`` into the part file ``path``; return (frames, expert failures)."""
    from ohil import sim

    spec = sim.ENVS[unit.env](np.random.default_rng(unit.seed), job.texture_split)
    tmp = store.tmp_path_for(path)
    frames = failures = 0
    with h5py.File(tmp, "w") as f:
        f.attrs["task"] = store.task_to_json(spec)
        f.attrs["env"] = unit.env
        f.attrs["seed"] = unit.seed
        for code, embodiment in enumerate(("robot", "demonstrator")):
            env = _env(unit.env, job, embodiment)
            robot = embodiment == "robot"  # the demonstrator has no actions to perturb, and never drops
            perturb, drop = (job.perturb, job.drop) if robot else (0.0, 0.0)
            episodes, failed = _successful_episodes(env, spec, unit.seed, code, job.demos, perturb, drop, job.drop_grip)
            failures += failed
            for k, (seed, ep, placement) in enumerate(episodes):
                g = f.create_group(f"{embodiment}_{k}")
                robot = embodiment == "robot"
                store.write_episode(
                    g,
                    ep.images,
                    ep.phases,
                    states=ep.states if robot else None,
                    actions=ep.actions if robot else None,
                    primitives=ep.primitives if job.kind == "compound" else None,
                    privileged=ep.privileged if robot else None,
                )
                g.attrs.update(seed=seed, embodiment=embodiment, length=len(ep.images))
                g.attrs["placement"] = store.placement_to_json(placement)
                g.attrs["boundaries"] = json.dumps(ep.boundaries)
                if robot and job.kind != "compound" and spec.primitives[0].kind == "pick-place":
                    g.attrs["release_point"] = _release_point(env, spec, placement)
                frames += len(ep.images)
        f.attrs["failures"] = failures
        f.attrs["complete"] = True
    store.finish_atomically(tmp, path)
    return frames, failures


def _kind_parts(job: Job):
    """``(run_unit, merge)`` for ``job``'s kind: scenes (:mod:`ohil.data.scenes`) have their own."""
    if job.kind == "scenes":
        from ohil.data import scenes

        return scenes.run_unit, scenes.merge
    return run_unit, merge


def _worker(args: tuple[Unit, Job, str]) -> tuple[int, int, int]:
    unit, job, path = args
    frames, failures = _kind_parts(job)[0](unit, job, Path(path))
    return unit.index, frames, failures


# ------------------------------------------------------------------ a whole run
def part_path(parts: Path, index: int) -> Path:
    return parts / f"unit-{index:06d}.h5"


def _part_ok(path: Path) -> bool:
    try:
        with h5py.File(path, "r") as f:
            return bool(f.attrs.get("complete", False))
    except OSError:
        return False


def _check_or_save_run_config(parts: Path, run_config: dict) -> None:
    cfg_path = parts / "run.json"
    if cfg_path.exists():
        old = json.loads(cfg_path.read_text())
        if old != run_config:
            raise DataError(
                f"{parts} holds parts made with another configuration ({cfg_path}); "
                "delete that folder or choose another --out"
            )
    else:
        from ohil.config import atomic_write_text

        atomic_write_text(cfg_path, json.dumps(run_config, indent=2) + "\n")


def generate(
    units: list[Unit],
    job: Job,
    out: Path,
    root_attrs: dict,
    workers: int = 1,
    shard: int = 0,
    num_shards: int = 1,
    on_start=None,
) -> dict:
    """Generate the units of this shard, then merge every part into ``out`` if all exist.

    ``on_start()`` is called once the arguments and any existing output have been checked,
    before anything is written (the CLI writes its config file there). Returns a summary:
    units done now, frames, expert failures, and whether ``out`` was written.
    """
    if num_shards < 1:
        raise UserError(f"--num-shards must be at least 1, got {num_shards}")
    if not 0 <= shard < num_shards:
        raise UserError(f"--shard must be in [0, {num_shards}), got {shard}")
    if workers < 1:
        raise UserError(f"--workers must be at least 1, got {workers}")
    out = Path(out)
    if out.is_dir():
        raise DataError(f"--out {out} is a directory; give the HDF5 file to write, e.g. {out / 'data.h5'}")
    parts = out.with_name(out.name + ".parts")
    job_record = dataclasses.asdict(job)
    for option, default in (("perturb", 0.0), ("drop", 0.0), ("drop_grip", "open")):
        if getattr(job, option) == default:
            del job_record[option]  # as data made before the option existed: their reruns still match
    run_config = {"job": job_record, "units": [dataclasses.asdict(u) for u in units]}
    run_hash = hashlib.sha256(json.dumps(run_config, sort_keys=True).encode()).hexdigest()
    if out.exists():
        # Complete already (a kill just after the merge's rename can leave an empty parts folder).
        with store.open_store(out) as f:
            if f.attrs.get("run_hash") != run_hash:
                raise DataError(
                    f"{out} exists and was made with another configuration; delete it or choose another --out"
                )
        if parts.exists():
            shutil.rmtree(parts)
        return {"units_done_now": 0, "frames": 0, "expert_failures": 0, "merged": True, "already_complete": True}
    if on_start is not None:
        on_start()
    parts.mkdir(parents=True, exist_ok=True)
    _check_or_save_run_config(parts, run_config)
    for stale in parts.glob(".*.tmp"):
        stale.unlink()
    mine = [u for u in units if u.index % num_shards == shard]
    todo = [u for u in mine if not _part_ok(part_path(parts, u.index))]
    frames = failures = 0
    args = [(u, job, str(part_path(parts, u.index))) for u in todo]
    try:
        with tqdm(total=len(mine), initial=len(mine) - len(todo), desc=f"generate {job.kind}", unit="unit") as bar:
            for _, f, fail in _map(_worker, args, workers):
                frames += f
                failures += fail
                bar.update()
                bar.set_postfix(frames=frames, expert_failures=failures)
    except KeyboardInterrupt as err:
        from ohil.provenance import command_line

        done = sum(_part_ok(part_path(parts, u.index)) for u in mine)
        raise Interrupted(
            f"interrupted: {done} of {len(mine)} units are kept in {parts}; rerun `{command_line()}` to resume "
            "(finished units are reused: the data comes out identical)"
        ) from err
    merged = False
    if all(_part_ok(part_path(parts, u.index)) for u in units):
        _kind_parts(job)[1](units, job, parts, out, {**root_attrs, "run_hash": run_hash})
        kill_point("generate.merged")
        shutil.rmtree(parts)  # everything is in ``out`` now; a rerun finds it complete
        merged = True
    return {"units_done_now": len(todo), "frames": frames, "expert_failures": failures, "merged": merged}


class Interrupted(KeyboardInterrupt):
    """Ctrl-C during a long command; its message says what was kept and how to resume."""


def _map(fn, args: list, workers: int):
    """``map`` over worker processes (spawned: no GL state is inherited), in order."""
    if workers <= 1 or len(args) <= 1:
        yield from map(fn, args)
        return
    with worker_pool(workers) as pool:
        yield from pool.map(fn, args)


def _valid_subtasks(units: list[Unit], seed: int) -> set[int]:
    """Validation subtasks: ~10% of each primitive's subtasks (at least one where there are two)."""
    rng = np.random.default_rng(derive_seed(seed, 99))
    chosen = set()
    for env in sorted({u.env for u in units}):
        idx = [u.index for u in units if u.env == env]
        n = store.validation_count(len(idx), VALID_FRACTION)
        chosen.update(int(i) for i in rng.choice(idx, n, replace=False))
    return chosen


def merge(units: list[Unit], job: Job, parts: Path, out: Path, root_attrs: dict) -> None:
    """Merge all part files into ``out`` (:class:`ohil.data.store.StoreWriter`: written to a
    temporary file, then renamed)."""
    valid = _valid_subtasks(units, root_attrs.get("seed", 0)) if job.kind == "primitives" else set()
    total_failures = 0
    with store.StoreWriter(out, job.kind) as w:
        n = 0
        for u in units:
            with h5py.File(part_path(parts, u.index), "r") as part:
                total_failures += int(part.attrs["failures"])
                if job.kind == "compound":
                    g = w.data.create_group(f"task_{u.index:06d}")
                    g.attrs.update(suite=u.env, task=part.attrs["task"], seed=u.seed)
                    for emb in ("demonstrator", "robot"):
                        w.copy_episode(part[f"{emb}_0"], g, emb)
                    continue
                primitive = json.loads(part.attrs["task"])["primitives"][0]
                for key in sorted(part.keys()):
                    name = f"demo_{n:06d}"
                    g = w.copy_episode(part[key], w.data, name)
                    g.attrs.update(
                        subtask=u.index,
                        primitive=primitive["kind"],
                        receptacle=primitive["receptacle"],
                        target=-1 if primitive["obj"] is None else primitive["obj"],
                        task=part.attrs["task"],
                    )
                    w.assign(name, "valid" if u.index in valid else "train")
                    n += 1
        w.attrs.update(
            texture_split=job.texture_split,
            env_config=job.env_config,
            expert_failures=total_failures,
            expert_perturbation=job.perturb,
            expert_drop=job.drop,
            expert_drop_grip=job.drop_grip,
            **root_attrs,
        )


def env_config_dict(cfg: EnvConfig) -> dict:
    return to_dict(cfg)

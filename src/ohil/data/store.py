"""The on-disk demonstration store: one HDF5 file per data set, in the robomimic manner.

Layout of a **primitive** data set (``kind = "primitives"``)::

    /                         attrs: schema_version, kind, texture_split, env_config (JSON),
                                     command, git_rev, seed, preset, image_shape, action_dim,
                                     state_dim, expert_failures, created
    /data/demo_000123/        attrs: subtask, primitive, embodiment, receptacle, target,
                                     task (JSON TaskSpec), seed, length
        obs/image             (T, H, W, 3) uint8, chunked per 8 frames, LZF-compressed
        obs/state             (T, S) float32            robot demos only
        actions               (T, A) float32            robot demos only
        phase                 (T,) float32: ground-truth t / T, t = 1..T
    /mask/train, /mask/valid  demo names, split by subtask (never by demo)

A **compound** data set (``kind = "compound"``) holds evaluation tasks instead::

    /data/task_000007/        attrs: suite, task (JSON), seed
        demonstrator/         obs/image, phase, primitive (T,) int16; attrs boundaries, placement
        robot/                obs/image, obs/state, actions, phase, primitive; attrs likewise

Compound files are for evaluation only: :func:`open_primitives` refuses them.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict
from pathlib import Path

import h5py
import numpy as np

from ohil.errors import UserError
from ohil.faults import kill_point
from ohil.sim.tasks import ObjectSpec, Placement, Primitive, TaskSpec

SCHEMA_VERSION = 1
KINDS = ("primitives", "compound", "scenes")
"""Data-set kinds; a ``scenes`` store (first frames for the slot head) is laid out in :mod:`ohil.data.scenes`."""
IMAGE_CHUNK = 8


VALID_FRACTION = 0.1
"""Share of subtasks held out for validation, in generated and imported data alike."""


def validation_count(subtasks: int, fraction: float = VALID_FRACTION) -> int:
    """Validation subtasks out of ``subtasks``: the rounded share, at least one when any is
    asked for and there are two or more, none when there is only one."""
    if subtasks < 2 or fraction <= 0:
        return 0
    return max(1, round(fraction * subtasks))


class DataError(UserError):
    """A data file is missing, corrupt or not what the caller needs; the message says which."""


# ------------------------------------------------------------------ (de)serialising specs
def task_to_json(spec: TaskSpec) -> str:
    return json.dumps(asdict(spec))


def task_from_json(text: str) -> TaskSpec:
    d = json.loads(text)
    d["objects"] = tuple(ObjectSpec(o["shape"], tuple(o["half_size"]), o["texture"]) for o in d["objects"])
    d["primitives"] = tuple(Primitive(**p) for p in d["primitives"])
    d["receptacle_textures"] = tuple(d["receptacle_textures"])
    d["preplaced"] = tuple(d["preplaced"])
    return TaskSpec(**d)


def placement_to_json(p: Placement) -> str:
    return json.dumps(
        {
            "objects": p.objects.tolist(),
            "receptacles": {k: v.tolist() for k, v in p.receptacles.items()},
            "bin_target": None if p.bin_target is None else p.bin_target.tolist(),
            "hand": p.hand.tolist(),
            "inside": {str(k): v.tolist() for k, v in p.inside.items()},
        }
    )


def placement_from_json(text: str) -> Placement:
    d = json.loads(text)
    return Placement(
        objects=np.asarray(d["objects"], float),
        receptacles={k: np.asarray(v, float) for k, v in d["receptacles"].items()},
        bin_target=None if d["bin_target"] is None else np.asarray(d["bin_target"], float),
        hand=np.asarray(d["hand"], float),
        inside={int(k): np.asarray(v, float) for k, v in d["inside"].items()},
    )


# ------------------------------------------------------------------ writing
def write_episode(
    group: h5py.Group, images, phases, states=None, actions=None, primitives=None, privileged=None
) -> None:
    """Write one episode's arrays into ``group`` (images chunked and compressed)."""
    images = np.asarray(images, np.uint8)
    t, h, w, c = images.shape
    obs = group.create_group("obs")
    obs.create_dataset("image", data=images, chunks=(min(IMAGE_CHUNK, t), h, w, c), compression="lzf")
    group.create_dataset("phase", data=np.asarray(phases, np.float32))
    if states is not None:
        obs.create_dataset("state", data=np.asarray(states, np.float32))
    if actions is not None:
        group.create_dataset("actions", data=np.asarray(actions, np.float32))
    if privileged is not None:
        obs.create_dataset("privileged", data=np.asarray(privileged, np.float32))
    if primitives is not None:
        group.create_dataset("primitive", data=np.asarray(primitives, np.int16))


def write_root_attrs(f: h5py.File, attrs: dict) -> None:
    for k, v in attrs.items():
        f.attrs[k] = json.dumps(v) if isinstance(v, (dict, list, tuple)) else v


def tmp_path_for(path: Path) -> Path:
    return path.with_name(f".{path.name}.tmp")


def finish_atomically(tmp: Path, path: Path) -> None:
    """Flush ``tmp`` to disk and move it over ``path`` in one rename."""
    with open(tmp, "rb+") as fh:
        os.fsync(fh.fileno())
    os.replace(tmp, path)


def remove_dead_temporaries(out: Path) -> None:
    """Delete ``.OUT.<pid>.tmp`` files of writers whose process is gone (killed before the rename)."""
    for tmp in out.parent.glob(f".{out.name}.*.tmp"):
        pid = tmp.name[len(out.name) + 2 : -len(".tmp")]
        try:
            os.kill(int(pid), 0)
        except (ValueError, ProcessLookupError):
            tmp.unlink(missing_ok=True)
        except PermissionError:
            pass  # alive, another user's


class StoreWriter:
    """Writes one data set, generated or imported alike: into ``.OUT.<pid>.tmp`` beside
    ``out``, renamed over ``out`` only once everything is in, so an error or a kill leaves
    ``out`` as it was (a dead writer's temporary file is removed by the next one).

    The writer records what the data says of itself (``schema_version``, ``kind``,
    ``image_shape``, ``action_dim``, ``state_dim``) from the episodes it is given; the caller
    adds the rest to :attr:`attrs`. Primitive data sets get their ``/mask/train`` and
    ``/mask/valid`` from :meth:`assign`::

        with StoreWriter(out, "primitives") as w:
            w.add_episode(w.data, "demo_000000", images, phases, states=states, actions=actions)
            w.assign("demo_000000", "train")
            w.attrs.update(texture_split="train", seed=0)
    """

    def __init__(self, out: str | os.PathLike, kind: str):
        if kind not in KINDS:
            raise ValueError(f"unknown data-set kind {kind!r}")
        self.out, self.kind = Path(out), kind
        self.tmp = self.out.with_name(f".{self.out.name}.{os.getpid()}.tmp")
        self.attrs: dict = {}
        self.masks: dict[str, list[str]] = {"train": [], "valid": []}
        self._dims: dict[str, object] = {}

    def __enter__(self) -> StoreWriter:
        self.out.parent.mkdir(parents=True, exist_ok=True)
        remove_dead_temporaries(self.out)
        try:
            self.file = h5py.File(self.tmp, "w")
        except PermissionError as err:
            from ohil.errors import refused_write

            raise refused_write(self.out, err) from err
        self.data = self.file.create_group("data")
        return self

    def add_episode(self, parent: h5py.Group, name: str, images, phases, **arrays) -> h5py.Group:
        """A new episode group ``parent/name`` holding the arrays (:func:`write_episode`)."""
        g = parent.create_group(name)
        write_episode(g, images, phases, **arrays)
        self._record_dims(g)
        return g

    def copy_episode(self, source: h5py.Group, parent: h5py.Group, name: str) -> h5py.Group:
        """A copy of an episode group written elsewhere (e.g. a generation part file)."""
        source.file.copy(source, parent, name=name)
        self._record_dims(parent[name])
        return parent[name]

    def _record_dims(self, g: h5py.Group) -> None:
        """Note the episode's image shape and action / state sizes; all episodes must agree."""
        dims = {"image_shape": list(g["obs/image"].shape[1:])}
        if "actions" in g:
            dims["action_dim"] = int(g["actions"].shape[1])
        if "obs/state" in g:
            dims["state_dim"] = int(g["obs/state"].shape[1])
        for key, value in dims.items():
            known = self._dims.setdefault(key, value)
            if known != value:
                raise DataError(f"episodes of one data set differ in {key}: {known} and {value}")

    def assign(self, name: str, split: str) -> None:
        """Put demo ``name`` in the ``train`` or ``valid`` mask (primitive data sets)."""
        self.masks[split].append(name)

    def __exit__(self, kind, err, tb) -> None:
        renamed = False
        try:
            if err is None:
                if self.kind == "primitives":
                    mask = self.file.create_group("mask")
                    for split, names in self.masks.items():
                        mask.create_dataset(split, data=np.array(names, dtype="S"))
                root = {"schema_version": SCHEMA_VERSION, "kind": self.kind, **self._dims, **self.attrs}
                write_root_attrs(self.file, {k: v for k, v in root.items() if v is not None})
                self.file.close()
                kill_point("store.before-rename")
                finish_atomically(self.tmp, self.out)
                renamed = True
        finally:
            if not renamed:
                if self.file.id.valid:
                    self.file.close()
                self.tmp.unlink(missing_ok=True)


# ------------------------------------------------------------------ reading and checking
def open_store(path: str | os.PathLike, kind: str | None = None) -> h5py.File:
    """Open a data set read-only after checking its schema; raise :class:`DataError` if bad."""
    path = Path(path)
    if not path.exists():
        raise DataError(f"{path}: no such data set; make one with `ohil generate primitives --out {path}`")
    if path.is_dir():
        raise DataError(f"{path}: a folder, not a data set; pass the .h5 file (e.g. {path}/train.h5)")
    try:
        f = h5py.File(path, "r")
    except OSError as err:
        reason = str(err).splitlines()[0].split("(")[0].strip()  # h5py's first line, without its dump
        raise DataError(
            f"{path}: not a readable HDF5 file ({reason}); it may be truncated: regenerate it "
            "(rerunning the same `ohil generate` command resumes)"
        ) from err
    try:
        version = f.attrs.get("schema_version")
        if version != SCHEMA_VERSION:
            raise DataError(
                f"{path}: schema version {version} but this ohil reads {SCHEMA_VERSION}; regenerate the data "
                "with this version of ohil"
            )
        found = f.attrs.get("kind")
        if found not in KINDS:
            raise DataError(f"{path}: unknown data-set kind {found!r}")
        if kind is not None and found != kind:
            if found == "compound":
                raise DataError(
                    f"{path}: this is a compound (evaluation) data set; training reads primitive data only. "
                    "Pass a file made by `ohil generate primitives`"
                )
            if found == "scenes":
                raise DataError(
                    f"{path}: a scene store (first frames, `ohil generate scenes`), which trains a slot head only "
                    "(`ohil train slot`); pass a file made by `ohil generate primitives`"
                )
            raise DataError(f"{path}: a {found} data set, but a {kind} data set is needed")
        if "data" not in f:
            raise DataError(f"{path}: missing group 'data'; the file is incomplete: regenerate it")
    except BaseException:
        f.close()
        raise
    return f


def root_attr(f: h5py.File, key: str):
    v = f.attrs[key]
    if isinstance(v, str) and v[:1] in "[{":
        return json.loads(v)
    return v.item() if isinstance(v, np.generic) else v

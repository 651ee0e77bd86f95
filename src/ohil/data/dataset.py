"""Reading primitive data sets, and the two samplers the learners consume.

:class:`PrimitiveDataset` indexes a primitive HDF5 store (never a compound one) and
opens the file lazily in each process. :class:`MetaBatchSampler` yields DAML
meta-batches; :class:`PhaseBatchSampler` yields padded sequences with t/T labels.
Images come out as uint8 ``(..., H, W, 3)``; the models convert them.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import h5py
import numpy as np

from ohil.config import EMBODIMENTS  # noqa: F401 - re-exported for the samplers' users
from ohil.data import store
from ohil.data.store import DataError
from ohil.errors import UserError


@dataclass(frozen=True)
class DemoRef:
    name: str
    subtask: int
    primitive: str
    embodiment: str
    length: int


class PrimitiveDataset:
    """Index of a primitive data set: demos by split, subtask and embodiment."""

    def __init__(self, path: str | os.PathLike, image_shape: tuple[int, int] | None = None, cache: bool = False):
        """Index ``path``; with ``cache`` every demo stays in memory after its first read
        (about 12 kB a 64x64 frame: 0.6 GB for the ``quickstart`` preset's data)."""
        self.path = Path(path)
        self.cache = cache
        self._cache: dict[str, dict[str, np.ndarray]] = {}
        with store.open_store(self.path, kind="primitives") as f:
            self.attrs = {k: store.root_attr(f, k) for k in f.attrs}
            self.image_shape = tuple(self.attrs["image_shape"][:2])
            if image_shape is not None and tuple(image_shape) != self.image_shape:
                raise DataError(
                    f"{self.path}: images are {self.image_shape[0]}x{self.image_shape[1]} but the model expects "
                    f"{image_shape[0]}x{image_shape[1]}; regenerate the data with a preset of that size"
                )
            if "mask" not in f or "train" not in f["mask"] or "valid" not in f["mask"]:
                raise DataError(f"{self.path}: missing mask/train or mask/valid; the file is incomplete")
            self.demos: dict[str, DemoRef] = {}
            for name, g in f["data"].items():
                for key in ("subtask", "primitive", "embodiment", "length"):
                    if key not in g.attrs:
                        raise DataError(f"{self.path}: demo {name} lacks attribute {key!r}; regenerate the data")
                if "obs" not in g or "image" not in g["obs"] or "phase" not in g:
                    raise DataError(f"{self.path}: demo {name} lacks obs/image or phase; regenerate the data")
                robot = g.attrs["embodiment"] == "robot"
                if robot and ("actions" not in g or "state" not in g["obs"]):
                    raise DataError(f"{self.path}: robot demo {name} lacks actions or obs/state")
                self.demos[name] = DemoRef(
                    name,
                    int(g.attrs["subtask"]),
                    str(g.attrs["primitive"]),
                    str(g.attrs["embodiment"]),
                    int(g.attrs["length"]),
                )
            self.splits = {s: [n.decode() for n in f["mask"][s][()]] for s in ("train", "valid")}
            missing = sorted({n for names in self.splits.values() for n in names} - set(self.demos))
            if missing:
                raise DataError(
                    f"{self.path}: mask/train or mask/valid names {len(missing)} demo(s) the file does not hold "
                    f"(first: {missing[0]}); check it with `ohil data validate` and regenerate it"
                )
            # A video-only data set (e.g. imported demonstrator videos) has no robot demos:
            # it trains a phase predictor, and DAML refuses it (see ``require_robot``).
            first_robot = next((d for d in self.demos.values() if d.embodiment == "robot"), None)
            self.action_dim = self.state_dim = None
            if first_robot is not None:
                self.action_dim = int(f["data"][first_robot.name]["actions"].shape[1])
                self.state_dim = int(f["data"][first_robot.name]["obs"]["state"].shape[1])
        self._file: h5py.File | None = None
        self._pid = None

    def require_robot(self) -> None:
        """Raise :class:`DataError` unless the data set holds robot demos (actions and states)."""
        if self.action_dim is None:
            raise DataError(
                f"{self.path}: no robot demonstrations (actions and states); DAML needs them: import robot data "
                "with `ohil import lerobot` or generate it with `ohil generate primitives`"
            )

    def action_std(self, split: str = "train") -> np.ndarray:
        """Per-dimension standard deviation of the robot actions in ``split`` (every frame)."""
        self.require_robot()
        names = self.demo_names(split, "robot")
        if not names:
            raise DataError(f"{self.path}: no robot demonstrations in the {split!r} split")
        actions = np.concatenate([self.file["data"][n]["actions"][()] for n in names]).astype(np.float64)
        std = actions.std(0)
        if not np.all(np.isfinite(std)) or std.min() <= 0:
            raise DataError(
                f"{self.path}: robot actions in {split!r} have a constant or non-finite dimension (std {std}); "
                "they cannot be standardised: train without --standardize-actions"
            )
        return std

    # Opened lazily, once per process (h5py handles must not cross a fork).
    @property
    def file(self) -> h5py.File:
        if self._file is None or self._pid != os.getpid():
            self._file = h5py.File(self.path, "r")
            self._pid = os.getpid()
        return self._file

    def __getstate__(self):
        state = dict(self.__dict__)
        state["_file"] = None
        state["_cache"] = {}
        return state

    def subtasks(self, split: str) -> dict[int, dict[str, list[str]]]:
        """Subtask -> embodiment -> demo names, for ``train`` or ``valid``."""
        out: dict[int, dict[str, list[str]]] = {}
        for name in self.splits[split]:
            d = self.demos[name]
            out.setdefault(d.subtask, {e: [] for e in EMBODIMENTS})[d.embodiment].append(name)
        return out

    def demo_names(self, split: str, embodiment: str | None = None) -> list[str]:
        return [n for n in self.splits[split] if embodiment is None or self.demos[n].embodiment == embodiment]

    def read(self, name: str, frames: np.ndarray | None = None) -> dict[str, np.ndarray]:
        """Arrays of one demo, all frames or the given (sorted) frame indices."""
        out = self._cache.get(name)
        if out is None:
            g = self.file["data"][name]
            out = {"image": g["obs"]["image"][()], "phase": g["phase"][()]}
            if "actions" in g:
                out["action"] = g["actions"][()]
                out["state"] = g["obs"]["state"][()]
            if self.cache:
                self._cache[name] = out
        if frames is not None:
            # Whole chunks are decompressed anyway; numpy indexing allows repeats.
            out = {k: v[np.asarray(frames)] for k, v in out.items()}
        return out


def subsample(length: int, count: int | None, rng: np.random.Generator | None) -> np.ndarray | None:
    """``count`` sorted frame indices of a demo: evenly spaced with a random offset, or all."""
    if count is None or count >= length:
        return None if count is None else np.linspace(0, length - 1, count).round().astype(int)
    edges = np.linspace(0, length, count + 1)
    if rng is None:
        return ((edges[:-1] + edges[1:]) / 2).astype(int)
    return np.floor(edges[:-1] + rng.random(count) * np.diff(edges)).astype(int)


class MetaBatchSampler:
    """DAML meta-batches: per subtask an inner (adaptation) demo and a different robot demo.

    Each batch is a dict of arrays: ``inner_image`` (B, Ti, H, W, 3) and, when the inner demo
    is a robot's, ``inner_action`` / ``inner_state``; ``outer_image``, ``outer_state``,
    ``outer_action`` (B, To, ...). With ``frames`` set every demo is subsampled to that many
    frames, so batches are dense.
    """

    def __init__(
        self,
        dataset: PrimitiveDataset,
        batch_size: int,
        demo_embodiment: str = "demonstrator",
        frames: int | None = 20,
        split: str = "train",
        seed: int = 0,
    ):
        if demo_embodiment not in EMBODIMENTS:
            raise UserError(f"demo_embodiment must be one of {EMBODIMENTS}, got {demo_embodiment!r}")
        if frames is None:
            raise UserError("MetaBatchSampler needs a frame count; pass frames=N")
        self.dataset, self.batch_size, self.demo_embodiment, self.frames = dataset, batch_size, demo_embodiment, frames
        tasks = dataset.subtasks(split)
        need_robot = 2 if demo_embodiment == "robot" else 1
        self.tasks = [
            (s, d) for s, d in sorted(tasks.items()) if len(d["robot"]) >= need_robot and len(d[demo_embodiment]) >= 1
        ]
        if not self.tasks:
            which = {"train": "training", "valid": "validation"}.get(split, split)
            raise DataError(
                f"{dataset.path}: no {which} subtask has the demos a meta-batch needs (each needs >= {need_robot} "
                f"robot demos{'' if demo_embodiment == 'robot' else ' and a demonstrator video'}); import more "
                "demos per task, or re-import with --valid-fraction 0 to keep every subtask for training"
            )
        self.rng = np.random.default_rng(seed)

    def sample(self) -> dict[str, np.ndarray]:
        """One meta-batch: per subtask an inner demo and a different robot demo to score."""
        picks = self.rng.choice(len(self.tasks), self.batch_size, replace=len(self.tasks) < self.batch_size)
        batch: dict[str, list] = {}
        for p in picks:
            _, demos = self.tasks[p]
            outer = demos["robot"][self.rng.integers(len(demos["robot"]))]
            pool = [n for n in demos[self.demo_embodiment] if n != outer]
            inner = pool[self.rng.integers(len(pool))]
            for prefix, name in (("inner", inner), ("outer", outer)):
                length = self.dataset.demos[name].length
                arrays = self.dataset.read(name, subsample(length, self.frames, self.rng))
                for k, v in arrays.items():
                    if k != "phase":
                        batch.setdefault(f"{prefix}_{k}", []).append(v)
        return {k: np.stack(v) for k, v in batch.items()}

    def __iter__(self):
        while True:
            yield self.sample()


class PhaseBatchSampler:
    """Phase-predictor batches of whole demos of one embodiment, padded with a mask.

    Yields ``image`` (B, T, H, W, 3) uint8, ``phase`` (B, T) float32 with t/T labels and
    ``mask`` (B, T) bool (False on padding), T the longest demo in the batch.
    """

    def __init__(
        self, dataset: PrimitiveDataset, embodiment: str, batch_size: int, split: str = "train", seed: int = 0
    ):
        if embodiment not in EMBODIMENTS:
            raise UserError(f"embodiment must be one of {EMBODIMENTS}, got {embodiment!r}")
        self.dataset, self.batch_size = dataset, batch_size
        self.names = dataset.demo_names(split, embodiment)
        if not self.names:
            raise DataError(f"{dataset.path}: no {split} demos by the {embodiment}")
        self.rng = np.random.default_rng(seed)

    def batch(self, names: list[str]) -> dict[str, np.ndarray]:
        demos = [self.dataset.read(n) for n in names]
        t_max = max(len(d["phase"]) for d in demos)
        h, w = self.dataset.image_shape
        images = np.zeros((len(demos), t_max, h, w, 3), np.uint8)
        phase = np.zeros((len(demos), t_max), np.float32)
        mask = np.zeros((len(demos), t_max), bool)
        for i, d in enumerate(demos):
            t = len(d["phase"])
            images[i, :t], phase[i, :t], mask[i, :t] = d["image"], d["phase"], True
        return {"image": images, "phase": phase, "mask": mask}

    def sample(self) -> dict[str, np.ndarray]:
        idx = self.rng.choice(len(self.names), self.batch_size, replace=len(self.names) < self.batch_size)
        return self.batch([self.names[i] for i in idx])

    def __iter__(self):
        while True:
            yield self.sample()

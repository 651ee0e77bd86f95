"""Bring your own data: video folders in, LeRobot v3 data sets in and out.

This module holds what the three conversions share (the imported-demo record and the
store writer); each conversion has its own module: :mod:`ohil.data.video_import`,
:mod:`ohil.data.lerobot_write` and :mod:`ohil.data.lerobot_read`.

Three conversions, all into (or out of) our HDF5 store (:mod:`ohil.data.store`):

``import_videos``
    A folder tree of primitive demonstrations, one video file (mp4, webm, gif, ...) or one
    folder of frames (png/jpg, sorted by name) each, grouped into subtasks by sub-folder::

        DIR/<subtask>/<demo>.mp4          one demonstration (a video file)
        DIR/<subtask>/<demo>/0001.png     one demonstration (a folder of frames)
        DIR/<demo>.mp4                    videos directly in DIR form one subtask, named after DIR

    Frames are centre-cropped to the model's aspect ratio and area-resized
    (:func:`ohil.video.fit_frames`); the phase label of frame t of T is t / T.

``export_lerobot`` / ``import_lerobot``
    The LeRobot data-set layout of ``codebase_version`` v3.0, written and read with pyarrow
    and PyAV (LeRobot's own package needs torchvision, which cannot be installed beside
    the pinned torch here)::

        DIR/meta/info.json                                  schema, fps, path templates
        DIR/meta/stats.json                                 mean/std/min/max/count per feature
        DIR/meta/tasks.parquet                              task string (index) -> task_index
        DIR/meta/subtasks.parquet                           subtask string (index) -> subtask_index
        DIR/meta/episodes/chunk-000/file-000.parquet        one row per episode
        DIR/data/chunk-000/file-000.parquet                 one row per frame
        DIR/videos/observation.images.image/chunk-000/file-000.mp4   all episodes, concatenated

    Every frame carries ``subtask_index``: the primitive it belongs to, so a compound
    demonstration keeps its segment boundaries. Importing cuts every episode at the changes
    of ``subtask_index`` (when present) into primitive demonstrations, grouped into subtasks
    by subtask string (else by task string), so the phase predictors and DAML train on it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ohil.data import store
from ohil.data.store import DataError

LEROBOT_VERSION = "v3.0"
VIDEO_KEY = "observation.images.image"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VALID_FRACTION = store.VALID_FRACTION


@dataclass
class ImportedDemo:
    """One primitive demonstration on its way into the store."""

    images: np.ndarray
    subtask: str
    embodiment: str
    primitive: str = "unknown"
    states: np.ndarray | None = None
    actions: np.ndarray | None = None
    attrs: dict = field(default_factory=dict)


def phase_labels(length: int) -> np.ndarray:
    """t / T for t = 1..T: the label of every frame of a primitive."""
    return (np.arange(1, length + 1) / length).astype(np.float32)


# ------------------------------------------------------------------ writing our store
def servable_subtasks(demos: list[ImportedDemo]) -> list[str]:
    """Subtasks (sorted) with at least 2 demos of the embodiment a learner is trained on: the
    robot's where there are robot demos, else the demonstrator's (a video-only set)."""
    embodiment = "robot" if any(d.embodiment == "robot" for d in demos) else "demonstrator"
    counts: dict[str, int] = {}
    for d in demos:
        if d.embodiment == embodiment:
            counts[d.subtask] = counts.get(d.subtask, 0) + 1
    return sorted(s for s, c in counts.items() if c >= 2)


def write_primitive_store(
    demos: list[ImportedDemo],
    out: str | os.PathLike,
    attrs: dict,
    valid_fraction: float = VALID_FRACTION,
    seed: int = 0,
    splits: dict[str, str] | None = None,
) -> dict:
    """Write ``demos`` as a primitive data set (atomically); subtasks are numbered by name.

    Validation subtasks are ``splits[name] == "valid"`` where given, else a seeded
    ``valid_fraction`` of the subtasks that can serve (:func:`servable_subtasks`: >= 2 demos
    of the data's learner embodiment, so that one adapts and one scores), and only while a
    servable subtask stays in training; none when there is only one subtask.
    """
    out = Path(out)
    if not demos:
        raise DataError("nothing to write: no demonstration could be read")
    names = sorted({d.subtask for d in demos})
    index = {n: i for i, n in enumerate(names)}
    if splits is None:
        servable = servable_subtasks(demos)
        n_valid = min(store.validation_count(len(names), valid_fraction), max(0, len(servable) - 1))
        rng = np.random.default_rng(seed)
        valid = {servable[i] for i in rng.choice(len(servable), n_valid, replace=False)} if n_valid else set()
    else:
        valid = {n for n in names if splits.get(n) == "valid"}
    for d in demos:
        if d.embodiment == "robot" and (d.actions is None or d.states is None):
            raise DataError(f"robot demonstration of subtask {d.subtask!r} lacks actions or states")
    shapes = {d.images.shape[1:] for d in demos}
    if len(shapes) != 1:
        raise DataError(f"demonstrations have different image shapes {sorted(shapes)}")
    with store.StoreWriter(out, "primitives") as w:
        for i, d in enumerate(demos):
            name = f"demo_{i:06d}"
            g = w.add_episode(w.data, name, d.images, phase_labels(len(d.images)), states=d.states, actions=d.actions)
            g.attrs.update(
                subtask=index[d.subtask],
                subtask_name=d.subtask,
                primitive=d.primitive,
                embodiment=d.embodiment,
                receptacle="",
                target=-1,
                seed=-1,
                length=len(d.images),
                **d.attrs,
            )
            w.assign(name, "valid" if d.subtask in valid else "train")
        w.attrs.update(texture_split="imported", expert_failures=0, subtask_names=names, **attrs)
    return {
        "demos": len(demos),
        "subtasks": len(names),
        "valid_subtasks": len(valid),
        "frames": int(sum(len(d.images) for d in demos)),
        "embodiments": sorted({d.embodiment for d in demos}),
    }

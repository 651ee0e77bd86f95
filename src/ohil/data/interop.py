"""Bring your own data: video folders in, LeRobot v3 data sets in and out.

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

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import h5py
import numpy as np

from ohil.config import EMBODIMENTS
from ohil.data import store
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.segment import label_runs
from ohil.video import FRAME_INPUTS, VIDEO_INPUTS, fit_frames, read_frames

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
    ``valid_fraction`` of the subtasks (none when there is only one).
    """
    out = Path(out)
    if not demos:
        raise DataError("nothing to write: no demonstration could be read")
    names = sorted({d.subtask for d in demos})
    index = {n: i for i, n in enumerate(names)}
    if splits is None:
        n_valid = store.validation_count(len(names), valid_fraction)
        rng = np.random.default_rng(seed)
        valid = {names[i] for i in rng.choice(len(names), n_valid, replace=False)}
    else:
        valid = {n for n in names if splits.get(n) == "valid"}
    robot = [d for d in demos if d.embodiment == "robot"]
    for d in robot:
        if d.actions is None or d.states is None:
            raise DataError(f"robot demonstration of subtask {d.subtask!r} lacks actions or states")
    shapes = {d.images.shape[1:] for d in demos}
    if len(shapes) != 1:
        raise DataError(f"demonstrations have different image shapes {sorted(shapes)}")
    mask = {"train": [], "valid": []}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp")
    try:
        with h5py.File(tmp, "w") as f:
            data = f.create_group("data")
            for i, d in enumerate(demos):
                name = f"demo_{i:06d}"
                g = data.create_group(name)
                store.write_episode(g, d.images, phase_labels(len(d.images)), d.states, d.actions)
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
                mask["valid" if d.subtask in valid else "train"].append(name)
            m = f.create_group("mask")
            for split, demo_names in mask.items():
                m.create_dataset(split, data=np.array(demo_names, dtype="S"))
            h, w, c = next(iter(shapes))
            root = {
                "schema_version": store.SCHEMA_VERSION,
                "kind": "primitives",
                "texture_split": "imported",
                "image_shape": [h, w, c],
                "expert_failures": 0,
                "subtask_names": names,
                **attrs,
            }
            if robot:
                root["action_dim"] = int(robot[0].actions.shape[1])
                root["state_dim"] = int(robot[0].states.shape[1])
            store.write_root_attrs(f, {k: v for k, v in root.items() if v is not None})
        store.finish_atomically(tmp, out)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return {
        "demos": len(demos),
        "subtasks": len(names),
        "valid_subtasks": len(valid),
        "frames": int(sum(len(d.images) for d in demos)),
        "embodiments": sorted({d.embodiment for d in demos}),
    }


# ------------------------------------------------------------------ video folders
def scan_video_tree(root: str | os.PathLike) -> tuple[list[tuple[str, Path]], list[tuple[Path, str]]]:
    """(subtask name, demo path) for every demo under ``root``, and (path, why) for what was skipped."""
    root = Path(root)
    if not root.is_dir():
        raise DataError(f"{root}: no such folder; pass a folder of subtask folders of videos")
    found, skipped = [], []
    loose: dict[Path, int] = {}  # image files that are not inside a demo's frame folder

    def visit(entry: Path, subtask: str) -> None:
        if entry.name.startswith("."):
            return
        if entry.is_dir() or entry.suffix.lower() in VIDEO_INPUTS:
            found.append((subtask, entry))
        elif entry.suffix.lower() in FRAME_INPUTS:
            loose[entry.parent] = loose.get(entry.parent, 0) + 1
        else:
            skipped.append((entry, f"not a video ({', '.join(VIDEO_INPUTS)}) or a folder of frames"))

    for entry in sorted(root.iterdir()):
        if entry.is_dir() and not entry.name.startswith("."):
            for demo in sorted(entry.iterdir()):
                visit(demo, entry.name)
        else:
            visit(entry, root.name)
    for folder, n in sorted(loose.items()):
        skipped.append((folder, f"{n} loose image files: put each demonstration's frames in a folder of its own"))
    return found, skipped


def import_videos(
    root: str | os.PathLike,
    out: str | os.PathLike,
    embodiment: str = "demonstrator",
    image_size: tuple[int, int] = (64, 64),
    valid_fraction: float = VALID_FRACTION,
    seed: int = 0,
    attrs: dict | None = None,
    progress: bool = True,
) -> dict:
    """Decode, fit and store every demonstration under ``root``; report what was skipped and why."""
    from tqdm import tqdm

    if embodiment not in EMBODIMENTS:
        raise UserError(f"embodiment must be demonstrator or robot, got {embodiment!r}")
    if embodiment == "robot":
        raise UserError("videos carry no actions: import robot demonstrations with `ohil import lerobot`")
    found, skipped = scan_video_tree(root)
    demos = []
    for subtask, path in tqdm(found, desc="import videos", unit="video", disable=not progress):
        try:
            frames = read_frames(path)
            if len(frames) < 2:
                raise UserError(f"{path}: only {len(frames)} frame; a demonstration needs at least 2")
        except ValueError as err:
            skipped.append((path, str(err)))
            continue
        demos.append(ImportedDemo(fit_frames(frames, image_size), subtask, embodiment, attrs={"source": str(path)}))
    if not demos:
        reasons = "; ".join(f"{p}: {why}" for p, why in skipped[:5])
        raise DataError(f"{root}: no readable demonstration found ({len(skipped)} skipped: {reasons})")
    summary = write_primitive_store(
        demos, out, {"source": str(root), **(attrs or {})}, valid_fraction=valid_fraction, seed=seed
    )
    summary["skipped"] = [{"path": str(p), "reason": why} for p, why in skipped]
    return summary


# ------------------------------------------------------------------ LeRobot v3: writing
@dataclass
class LeRobotEpisode:
    """One LeRobot episode: frames, per-frame subtask strings, optional state/action."""

    images: np.ndarray
    task: str
    subtasks: list[str]
    states: np.ndarray | None = None
    actions: np.ndarray | None = None
    extra: dict = field(default_factory=dict)


def _subtask_string(task_json: str, position: int, subtask_id: int | None) -> str:
    """A readable, unique name of one primitive of a task (our TaskSpec JSON)."""
    spec = json.loads(task_json)
    p = spec["primitives"][position]
    if p["obj"] is not None:
        o = spec["objects"][p["obj"]]
        what = f"{o['shape']} '{o['texture']}'"
    else:
        what = "bin"
    where = p["receptacle"] or "target"
    prefix = f"subtask {subtask_id:06d}: " if subtask_id is not None else ""
    return f"{prefix}{p['kind']} {what} -> {where}"


def episodes_from_store(path: str | os.PathLike, embodiment: str = "robot") -> tuple[list[LeRobotEpisode], dict]:
    """Our primitive or compound demos of ``embodiment`` as LeRobot episodes (and the store's attrs)."""
    if embodiment not in EMBODIMENTS:
        raise UserError(f"embodiment must be robot or demonstrator, got {embodiment!r}")
    episodes = []
    with store.open_store(path) as f:
        attrs = {k: store.root_attr(f, k) for k in f.attrs}
        if attrs["kind"] == "primitives":
            valid = {n.decode() for n in f["mask"]["valid"][()]} if "mask" in f else set()
            for name, g in f["data"].items():
                if g.attrs["embodiment"] != embodiment:
                    continue
                subtask = int(g.attrs["subtask"])
                if "task" in g.attrs and str(g.attrs["task"]).startswith("{"):
                    label = _subtask_string(g.attrs["task"], 0, subtask)
                else:
                    label = str(g.attrs.get("subtask_name", f"subtask {subtask:06d}"))
                episodes.append(
                    LeRobotEpisode(
                        g["obs"]["image"][()],
                        label,
                        [label] * int(g.attrs["length"]),
                        g["obs"]["state"][()] if "state" in g["obs"] else None,
                        g["actions"][()] if "actions" in g else None,
                        {
                            "ohil/source_demo": name,
                            "ohil/primitive": str(g.attrs["primitive"]),
                            "ohil/split": "valid" if name in valid else "train",
                        },
                    )
                )
        else:
            for name, task in f["data"].items():
                g = task[embodiment]
                spec = json.loads(task.attrs["task"])
                primitive = g["primitive"][()]
                names = [_subtask_string(task.attrs["task"], i, None) for i in range(len(spec["primitives"]))]
                label = f"{task.attrs['suite']}: " + "; then ".join(names)
                episodes.append(
                    LeRobotEpisode(
                        g["obs"]["image"][()],
                        label,
                        [names[int(i)] for i in primitive],
                        g["obs"]["state"][()] if "state" in g["obs"] else None,
                        g["actions"][()] if "actions" in g else None,
                        {"ohil/source_demo": f"{name}/{embodiment}", "ohil/primitive": "compound"},
                    )
                )
    if not episodes:
        raise DataError(f"{path}: no {embodiment} demonstrations to export")
    return episodes, attrs


def _encode_video(frames: Iterator[np.ndarray], path: Path, fps: int, size: tuple[int, int], crf: int) -> int:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.height, stream.width = size
        stream.pix_fmt = "yuv420p"
        stream.options = {"crf": str(crf), "g": "2"}
        for image in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            for packet in stream.encode(frame):
                container.mux(packet)
            n += 1
        for packet in stream.encode():
            container.mux(packet)
    return n


def _vector_column(values: np.ndarray):
    import pyarrow as pa

    values = np.ascontiguousarray(values, np.float32)
    return pa.FixedSizeListArray.from_arrays(pa.array(values.reshape(-1)), values.shape[1])


def _feature_stats(values: np.ndarray) -> dict:
    return {
        "mean": values.mean(0).tolist(),
        "std": values.std(0).tolist(),
        "min": values.min(0).tolist(),
        "max": values.max(0).tolist(),
        "count": [int(len(values))],
    }


def _write_string_index(path: Path, name: str, strings: list[str]) -> None:
    """A table of strings as the pandas index ``name`` with an ``{name}_index`` column (LeRobot's tasks.parquet)."""
    import pandas as pd

    df = pd.DataFrame({f"{name}_index": np.arange(len(strings), dtype=np.int64)}, index=pd.Index(strings, name=name))
    df.to_parquet(path)


def write_lerobot(
    episodes: list[LeRobotEpisode],
    out: str | os.PathLike,
    fps: int,
    robot_type: str | None = None,
    crf: int = 10,
    extra_info: dict | None = None,
) -> dict:
    """Write ``episodes`` as a LeRobot v3.0 data set in ``out`` (built in a temporary folder, then renamed)."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    out = Path(out)
    if out.exists():
        raise DataError(f"{out}: already exists; remove it or choose another --out (nothing was changed)")
    if not episodes:
        raise DataError("no episodes to export")
    size = episodes[0].images.shape[1:3]
    if any(e.images.shape[1:3] != size for e in episodes):
        raise DataError("episodes have different image sizes; LeRobot stores one size per camera")
    with_actions = episodes[0].actions is not None
    if any((e.actions is not None) != with_actions or (e.states is not None) != with_actions for e in episodes):
        raise DataError("either every episode has actions and states or none has")
    tasks = list(dict.fromkeys(e.task for e in episodes))
    subtasks = list(dict.fromkeys(s for e in episodes for s in e.subtasks))
    task_index = {t: i for i, t in enumerate(tasks)}
    subtask_index = {s: i for i, s in enumerate(subtasks)}
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.", suffix=".tmp"))
    try:
        (tmp / "meta").mkdir()
        lengths = [len(e.images) for e in episodes]
        starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        total = int(sum(lengths))
        columns: dict[str, object] = {
            "timestamp": pa.array(np.concatenate([np.arange(n) / fps for n in lengths]).astype(np.float32)),
            "frame_index": pa.array(np.concatenate([np.arange(n) for n in lengths]).astype(np.int64)),
            "episode_index": pa.array(np.repeat(np.arange(len(episodes)), lengths).astype(np.int64)),
            "index": pa.array(np.arange(total, dtype=np.int64)),
            "task_index": pa.array(np.repeat([task_index[e.task] for e in episodes], lengths).astype(np.int64)),
            "subtask_index": pa.array(
                np.array([subtask_index[s] for e in episodes for s in e.subtasks], dtype=np.int64)
            ),
        }
        # The per-frame phase label of our store: t / T within each primitive segment.
        phases = []
        for e in episodes:
            cuts = (
                [0] + [i for i in range(1, len(e.subtasks)) if e.subtasks[i] != e.subtasks[i - 1]] + [len(e.subtasks)]
            )
            phases += [phase_labels(b - a) for a, b in zip(cuts[:-1], cuts[1:], strict=True)]
        phase = np.concatenate(phases)
        columns["phase"] = pa.array(phase)
        stats = {"phase": _feature_stats(phase[:, None])}
        features = {
            VIDEO_KEY: {
                "dtype": "video",
                "shape": [int(size[0]), int(size[1]), 3],
                "names": ["height", "width", "channels"],
                "info": {
                    "video.height": int(size[0]),
                    "video.width": int(size[1]),
                    "video.codec": "h264",
                    "video.pix_fmt": "yuv420p",
                    "video.is_depth_map": False,
                    "video.fps": fps,
                    "video.channels": 3,
                    "has_audio": False,
                },
            }
        }
        if with_actions:
            for key, arrays in (
                ("observation.state", [e.states for e in episodes]),
                ("action", [e.actions for e in episodes]),
            ):
                values = np.concatenate(arrays).astype(np.float32)
                columns[key] = _vector_column(values)
                stats[key] = _feature_stats(values)
                features[key] = {"dtype": "float32", "shape": [int(values.shape[1])], "names": None}
        for key, dtype in (
            ("timestamp", "float32"),
            ("frame_index", "int64"),
            ("episode_index", "int64"),
            ("index", "int64"),
            ("task_index", "int64"),
            ("subtask_index", "int64"),
            ("phase", "float32"),
        ):
            features[key] = {"dtype": dtype, "shape": [1], "names": None}
        data_file = tmp / DATA_PATH.format(chunk_index=0, file_index=0)
        data_file.parent.mkdir(parents=True)
        pq.write_table(pa.table(columns), data_file)

        video_file = tmp / VIDEO_PATH.format(video_key=VIDEO_KEY, chunk_index=0, file_index=0)
        _encode_video((im for e in episodes for im in e.images), video_file, fps, size, crf)
        pixels = np.concatenate([e.images[:: max(1, len(e.images) // 10)] for e in episodes]).astype(np.float32) / 255
        per_channel = {
            k: np.asarray(v).reshape(3, 1, 1).tolist()
            for k, v in _feature_stats(pixels.reshape(-1, 3)).items()
            if k != "count"
        }
        stats[VIDEO_KEY] = {**per_channel, "count": [int(len(pixels))]}

        ep_columns: dict[str, list] = {
            "episode_index": list(range(len(episodes))),
            "tasks": [[e.task] for e in episodes],
            "length": lengths,
            "data/chunk_index": [0] * len(episodes),
            "data/file_index": [0] * len(episodes),
            "dataset_from_index": starts.tolist(),
            "dataset_to_index": (starts + np.asarray(lengths)).tolist(),
            f"videos/{VIDEO_KEY}/chunk_index": [0] * len(episodes),
            f"videos/{VIDEO_KEY}/file_index": [0] * len(episodes),
            f"videos/{VIDEO_KEY}/from_timestamp": (starts / fps).tolist(),
            f"videos/{VIDEO_KEY}/to_timestamp": ((starts + np.asarray(lengths)) / fps).tolist(),
            "meta/episodes/chunk_index": [0] * len(episodes),
            "meta/episodes/file_index": [0] * len(episodes),
        }
        for key in sorted({k for e in episodes for k in e.extra}):
            ep_columns[key] = [str(e.extra.get(key, "")) for e in episodes]
        ep_file = tmp / EPISODES_PATH.format(chunk_index=0, file_index=0)
        ep_file.parent.mkdir(parents=True)
        pq.write_table(pa.table(ep_columns), ep_file)
        _write_string_index(tmp / "meta" / "tasks.parquet", "task", tasks)
        _write_string_index(tmp / "meta" / "subtasks.parquet", "subtask", subtasks)
        info = {
            "codebase_version": LEROBOT_VERSION,
            "robot_type": robot_type,
            "total_episodes": len(episodes),
            "total_frames": total,
            "total_tasks": len(tasks),
            "chunks_size": 1000,
            "data_files_size_in_mb": 100,
            "video_files_size_in_mb": 200,
            "fps": fps,
            "splits": {"train": f"0:{len(episodes)}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH,
            "features": features,
            **(extra_info or {}),
        }
        (tmp / "meta" / "info.json").write_text(json.dumps(info, indent=4) + "\n")
        (tmp / "meta" / "stats.json").write_text(json.dumps(stats, indent=4) + "\n")
        os.replace(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return {"episodes": len(episodes), "frames": total, "tasks": len(tasks), "subtasks": len(subtasks), "fps": fps}


def export_lerobot(
    path: str | os.PathLike, out: str | os.PathLike, embodiment: str = "robot", fps: int | None = None, crf: int = 10
) -> dict:
    """Our data set (primitive or compound) as a LeRobot v3.0 data set of its ``embodiment``'s demos."""
    from ohil.sim.env import TabletopEnv

    episodes, attrs = episodes_from_store(path, embodiment)
    fps = fps or int(TabletopEnv.metadata["render_fps"])
    robot_type = "sawyer" if embodiment == "robot" else "demonstrator"
    extra = {
        "ohil": {"source": str(path), "kind": attrs["kind"], "embodiment": embodiment, "git_rev": attrs.get("git_rev")}
    }
    return write_lerobot(episodes, out, fps, robot_type, crf, extra)


# ------------------------------------------------------------------ LeRobot v3: reading
def _read_table(files: list[Path]):
    import pyarrow as pa
    import pyarrow.parquet as pq

    tables = []
    for p in files:
        try:
            tables.append(pq.read_table(p))
        except Exception as err:  # noqa: BLE001 - pyarrow raises several kinds on bad files
            raise DataError(f"{p}: not a readable parquet file ({err})") from err
    return pa.concat_tables(tables, promote_options="default") if len(tables) > 1 else tables[0]


def _string_index(path: Path, name: str) -> dict[int, str]:
    """index -> string of LeRobot's tasks.parquet / subtasks.parquet (string as pandas index or a column)."""
    table = _read_table([path])
    cols = table.column_names
    key = f"{name}_index"
    if key not in cols:
        raise DataError(f"{path}: no {key!r} column")
    label = name if name in cols else "__index_level_0__" if "__index_level_0__" in cols else None
    if label is None:
        raise DataError(f"{path}: no {name!r} strings (neither a column nor the index)")
    return dict(zip(table.column(key).to_pylist(), table.column(label).to_pylist(), strict=True))


def _vectors(column) -> np.ndarray:
    import pyarrow as pa

    column = column.combine_chunks()
    if pa.types.is_fixed_size_list(column.type) or pa.types.is_list(column.type):
        flat = np.asarray(column.flatten().to_numpy(zero_copy_only=False), np.float32)
        return flat.reshape(len(column), -1)
    return np.asarray(column.to_numpy(zero_copy_only=False), np.float32)[:, None]


class _VideoReader:
    """Frames of the mp4 files of one camera, decoded once each, in order."""

    def __init__(self):
        self.path, self.frames = None, None

    def get(self, path: Path, start: int, count: int) -> np.ndarray:
        import av

        if path != self.path:
            if not path.exists():
                raise DataError(f"{path}: video file missing")
            try:
                with av.open(str(path)) as c:
                    self.frames = np.stack([f.to_ndarray(format="rgb24") for f in c.decode(video=0)])
            except (av.error.FFmpegError, ValueError) as err:
                raise DataError(f"{path}: cannot decode ({err})") from err
            self.path = path
        if start + count > len(self.frames):
            raise DataError(
                f"{path}: {len(self.frames)} frames, but an episode needs frames {start}..{start + count - 1}"
            )
        return self.frames[start : start + count]


def import_lerobot(
    root: str | os.PathLike,
    out: str | os.PathLike,
    image_size: tuple[int, int] = (64, 64),
    camera: str | None = None,
    embodiment: str | None = None,
    valid_fraction: float = VALID_FRACTION,
    seed: int = 0,
    attrs: dict | None = None,
    progress: bool = True,
) -> dict:
    """A local LeRobot v3 data set as primitive demonstrations in our store (see the module doc)."""
    from PIL import Image
    from tqdm import tqdm

    root = Path(root)
    info_path = root / "meta" / "info.json"
    if not info_path.exists():
        raise DataError(f"{root}: no meta/info.json; is this a LeRobot data set folder?")
    try:
        info = json.loads(info_path.read_text())
    except json.JSONDecodeError as err:
        raise DataError(f"{info_path}: not valid JSON ({err})") from err
    features = info.get("features") if isinstance(info, dict) else None
    if not isinstance(features, dict) or not all(isinstance(v, dict) for v in features.values()):
        raise DataError(
            f"{info_path}: not a LeRobot info file (expected an object with a 'features' object of objects, got "
            f"{type(info).__name__}); is this a LeRobot v3 data set?"
        )
    if not isinstance(info.get("fps"), (int, float)) or info["fps"] <= 0:
        raise DataError(f"{info_path}: no positive 'fps' number")
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DataError(
            f"{root}: LeRobot codebase_version {version or 'unknown'}; this importer reads v3.x. Convert older "
            "data sets with LeRobot's `convert_dataset_v21_to_v30` first"
        )
    visual = [k for k, v in features.items() if v.get("dtype") in ("video", "image")]
    if camera is None:
        if not visual:
            raise DataError(f"{root}: no video or image feature in meta/info.json")
        camera = visual[0]
    elif camera not in visual:
        raise DataError(f"{root}: no camera {camera!r}; the data set has {visual}")
    has_actions = "action" in features and "observation.state" in features
    embodiment = embodiment or ("robot" if has_actions else "demonstrator")
    if embodiment == "robot" and not has_actions:
        raise DataError(f"{root}: robot demonstrations need 'action' and 'observation.state' features")
    fps = float(info["fps"])
    episodes = _read_table(
        sorted((root / "meta" / "episodes").glob("chunk-*/file-*.parquet")) or _missing(root, "meta/episodes")
    )
    data = _read_table(sorted((root / "data").glob("chunk-*/file-*.parquet")) or _missing(root, "data"))
    needed = ["episode_index", *(["action", "observation.state"] if embodiment == "robot" else [])]
    absent = [c for c in needed if c not in data.column_names]
    if absent:
        raise DataError(f"{root}/data: the frame tables lack column(s) {absent}; is this a LeRobot v3 data set?")
    tasks = _string_index(root / "meta" / "tasks.parquet", "task") if (root / "meta" / "tasks.parquet").exists() else {}
    sub_path = root / "meta" / "subtasks.parquet"
    subtask_names = _string_index(sub_path, "subtask") if sub_path.exists() else {}
    use_subtasks = "subtask_index" in data.column_names

    order = np.argsort(np.asarray(data.column("index").to_numpy(), np.int64)) if "index" in data.column_names else None
    if order is not None:
        data = data.take(order)
    ep_of_frame = np.asarray(data.column("episode_index").to_numpy(), np.int64)
    frame_rows = {int(e): np.flatnonzero(ep_of_frame == e) for e in np.unique(ep_of_frame)}
    states = _vectors(data.column("observation.state")) if embodiment == "robot" else None
    actions = _vectors(data.column("action")) if embodiment == "robot" else None
    sub_idx = np.asarray(data.column("subtask_index").to_numpy(), np.int64) if use_subtasks else None
    task_idx = np.asarray(data.column("task_index").to_numpy(), np.int64) if "task_index" in data.column_names else None

    rows = episodes.to_pylist()
    video_key = f"videos/{camera}/from_timestamp"
    if features[camera]["dtype"] == "video":
        rows.sort(key=lambda r: (r[f"videos/{camera}/chunk_index"], r[f"videos/{camera}/file_index"], r[video_key]))
    reader = _VideoReader()
    demos, splits, skipped = [], {}, []
    for row in tqdm(rows, desc="import lerobot", unit="episode", disable=not progress):
        ep = int(row["episode_index"])
        idx = frame_rows.get(ep)
        if idx is None or len(idx) == 0:
            raise DataError(f"{root}: episode {ep} has no rows in data/")
        length = int(row.get("length", len(idx)))
        if length != len(idx):
            raise DataError(f"{root}: episode {ep} has length {length} in meta/episodes but {len(idx)} rows in data/")
        if features[camera]["dtype"] == "video":
            path = root / info["video_path"].format(
                video_key=camera,
                chunk_index=row[f"videos/{camera}/chunk_index"],
                file_index=row[f"videos/{camera}/file_index"],
            )
            frames = reader.get(path, int(round(float(row[video_key]) * fps)), length)
        else:
            import io

            cells = data.column(camera).take(idx).to_pylist()
            frames = np.stack([np.asarray(Image.open(io.BytesIO(c["bytes"])).convert("RGB")) for c in cells])
        frames = fit_frames(frames, image_size)
        task = (row.get("tasks") or [None])[0]
        if task is None and task_idx is not None:
            task = tasks.get(int(task_idx[idx[0]]), f"task {int(task_idx[idx[0]])}")
        labels = (
            [subtask_names.get(int(s), f"subtask {int(s)}") for s in sub_idx[idx]] if use_subtasks else [task] * length
        )
        for a, b in label_runs(labels):
            if b - a < 2:
                skipped.append(
                    {
                        "path": f"{root} episode {ep} frames [{a}, {b})",
                        "reason": f"segment {labels[a]!r} has {b - a} frame; a demonstration needs at least 2",
                    }
                )
                continue
            name = labels[a]
            demos.append(
                ImportedDemo(
                    frames[a:b],
                    name,
                    str(row.get("ohil/embodiment") or embodiment),
                    _primitive_kind(name, row.get("ohil/primitive")),
                    None if states is None else states[idx[a:b]],
                    None if actions is None else actions[idx[a:b]],
                    {"source_episode": ep, "source_frames": [a, b], "task_name": str(task)},
                )
            )
            if row.get("ohil/split"):
                splits[name] = row["ohil/split"]
    summary = write_primitive_store(
        demos,
        out,
        {"source": str(root), "lerobot_fps": fps, **(attrs or {})},
        valid_fraction=valid_fraction,
        seed=seed,
        splits=splits or None,
    )
    summary["skipped"] = skipped
    return summary


def _primitive_kind(label: str, recorded: str | None) -> str:
    """Our primitive kind where the export recorded it or the subtask string names it, else "unknown"."""
    from ohil.sim.tasks import PRIMITIVE_KINDS

    if recorded and recorded in PRIMITIVE_KINDS:
        return recorded
    words = label.split(": ", 1)[-1].split()
    return words[0] if words and words[0] in PRIMITIVE_KINDS else "unknown"


def _missing(root: Path, what: str):
    raise DataError(f"{root}: no {what}/chunk-*/file-*.parquet files; the data set is incomplete")

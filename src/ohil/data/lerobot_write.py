"""Write our demonstrations as a LeRobot v3.0 data set (``ohil export lerobot``): see :mod:`ohil.data.interop`."""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ohil.config import EMBODIMENTS
from ohil.data import store
from ohil.data.interop import (
    DATA_PATH,
    EPISODES_PATH,
    LEROBOT_VERSION,
    VIDEO_KEY,
    VIDEO_PATH,
    phase_labels,
)
from ohil.data.store import DataError
from ohil.errors import UserError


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
        if attrs["kind"] == "scenes":
            raise UserError(f"{path}: a scene store holds first frames, not episodes; there is nothing to export")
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


PIX_FMTS = ("yuv420p", "yuv444p")
"""H.264 chroma layouts: ``yuv420p`` (every player; chroma at half resolution, so small frames
lose some colour: ~5 of 255 per pixel at 32x32 even at crf 0) or ``yuv444p`` (full chroma:
colours kept; larger files, and some players and browsers cannot decode it; measured in
benchmarks/video_export.py)."""


def _encode_video(
    frames: Iterator[np.ndarray], path: Path, fps: int, size: tuple[int, int], crf: int, pix_fmt: str = "yuv420p"
) -> int:
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    n = 0
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.height, stream.width = size
        stream.pix_fmt = pix_fmt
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
    pix_fmt: str = "yuv420p",
) -> dict:
    """Write ``episodes`` as a LeRobot v3.0 data set in ``out`` (built in a temporary folder, then
    renamed); ``pix_fmt`` is the video's chroma layout (:data:`PIX_FMTS`)."""
    if pix_fmt not in PIX_FMTS:
        raise UserError(f"unknown pixel format {pix_fmt!r}; choose from {PIX_FMTS}")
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
                    "video.pix_fmt": pix_fmt,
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
        _encode_video((im for e in episodes for im in e.images), video_file, fps, size, crf, pix_fmt)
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
    path: str | os.PathLike,
    out: str | os.PathLike,
    embodiment: str = "robot",
    fps: int | None = None,
    crf: int = 10,
    pix_fmt: str = "yuv420p",
) -> dict:
    """Our data set (primitive or compound) as a LeRobot v3.0 data set of its ``embodiment``'s demos."""
    from ohil.sim.env import TabletopEnv

    episodes, attrs = episodes_from_store(path, embodiment)
    # An imported store keeps its source's clock and robot: re-exported, its time runs as recorded.
    source_fps = attrs.get("lerobot_fps")
    fps = fps or (int(round(float(source_fps))) if source_fps else int(TabletopEnv.metadata["render_fps"]))
    robot_type = attrs.get("lerobot_robot_type") or ("sawyer" if embodiment == "robot" else "demonstrator")
    extra = {
        "ohil": {"source": str(path), "kind": attrs["kind"], "embodiment": embodiment, "git_rev": attrs.get("git_rev")}
    }
    return write_lerobot(episodes, out, fps, robot_type, crf, extra, pix_fmt)

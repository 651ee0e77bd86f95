"""Read a LeRobot v3.x data set into our store (``ohil import lerobot``): see :mod:`ohil.data.interop`."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ohil.data.interop import (
    VALID_FRACTION,
    ImportedDemo,
    write_primitive_store,
)
from ohil.data.store import DataError
from ohil.segment import label_runs
from ohil.video import fit_frames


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
    primitives: dict[str, str] | None = None,
) -> dict:
    """A local LeRobot v3 data set as primitive demonstrations in our store (see the module doc).

    Each demo's primitive kind is what our export recorded, else ``primitives[task string]``,
    else the task string's first word where it names a kind ("push the blue block" is
    ``push``), else ``unknown``; a ``primitives`` key that names no task string is refused."""
    from ohil.sim.tasks import PRIMITIVE_KINDS

    primitives = dict(primitives or {})
    bad = {k: v for k, v in primitives.items() if v not in PRIMITIVE_KINDS}
    if bad:
        raise DataError(f"--primitive: unknown kind(s) {bad}; choose from {list(PRIMITIVE_KINDS)}")
    from PIL import Image

    from ohil.progress import tqdm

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
    version = str(info.get("codebase_version", ""))
    if not version.startswith("v3"):
        raise DataError(
            f"{root}: LeRobot codebase_version {version or 'unknown'}; this importer reads v3.x. Convert older "
            "data sets with LeRobot's `convert_dataset_v21_to_v30` first"
        )
    if not isinstance(info.get("fps"), (int, float)) or info["fps"] <= 0:
        raise DataError(f"{info_path}: no positive 'fps' number")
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
                    _primitive_kind(name, row.get("ohil/primitive"), primitives),
                    None if states is None else states[idx[a:b]],
                    None if actions is None else actions[idx[a:b]],
                    {"source_episode": ep, "source_frames": [a, b], "task_name": str(task)},
                )
            )
            if row.get("ohil/split"):
                splits[name] = row["ohil/split"]
    unmatched = sorted(set(primitives) - {d.subtask for d in demos})
    if unmatched:
        raise DataError(
            f"--primitive: {unmatched} matches no task string of {root}; its task strings are "
            f"{sorted({d.subtask for d in demos})}"
        )
    summary = write_primitive_store(
        demos,
        out,
        {
            "source": str(root),
            "lerobot_fps": fps,
            "lerobot_robot_type": str(info.get("robot_type") or ""),
            **(attrs or {}),
        },
        valid_fraction=valid_fraction,
        seed=seed,
        splits=splits or None,
    )
    summary["skipped"] = skipped
    return summary


def _primitive_kind(label: str, recorded: str | None, mapping: dict[str, str] | None = None) -> str:
    """Our primitive kind where the export recorded it, the mapping names it or the subtask
    string's first word is one, else "unknown"."""
    from ohil.sim.tasks import PRIMITIVE_KINDS

    if recorded and recorded in PRIMITIVE_KINDS:
        return recorded
    if mapping and label in mapping:
        return mapping[label]
    words = label.split(": ", 1)[-1].split()
    return words[0] if words and words[0] in PRIMITIVE_KINDS else "unknown"


def _missing(root: Path, what: str):
    raise DataError(f"{root}: no {what}/chunk-*/file-*.parquet files; the data set is incomplete")

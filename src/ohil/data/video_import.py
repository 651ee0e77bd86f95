"""Import a folder tree of primitive videos (or frame folders) into our store: see :mod:`ohil.data.interop`."""

from __future__ import annotations

import os
from pathlib import Path

from ohil.config import EMBODIMENTS
from ohil.data.interop import (
    VALID_FRACTION,
    ImportedDemo,
    write_primitive_store,
)
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.video import FRAME_INPUTS, VIDEO_INPUTS, fit_frames, read_frames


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
    from ohil.progress import tqdm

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

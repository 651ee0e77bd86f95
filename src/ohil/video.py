"""Write frames as a GIF, an MP4 or a PNG strip, chosen by the file's extension."""

from __future__ import annotations

import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np

FORMATS = (".gif", ".mp4", ".png")


def strip(frames: np.ndarray, count: int = 10) -> np.ndarray:
    """``count`` evenly spaced frames side by side, (H, count * W, 3)."""
    frames = np.asarray(frames)
    idx = np.linspace(0, len(frames) - 1, min(count, len(frames))).round().astype(int)
    return np.concatenate(list(frames[idx]), axis=1)


def write_frames(path: str | os.PathLike, frames: np.ndarray, fps: int = 20) -> Path:
    """Save ``frames`` (T, H, W, 3) uint8 to ``path`` atomically; the format follows the suffix."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix not in FORMATS:
        raise ValueError(f"cannot write {path.name!r}: use one of {FORMATS}")
    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise ValueError(f"frames must be a non-empty (T, H, W, 3) array, got shape {frames.shape}")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp{suffix}")
    if suffix == ".png":
        iio.imwrite(tmp, strip(frames))
    elif suffix == ".gif":
        iio.imwrite(tmp, frames, duration=1000 / fps, loop=0)
    else:
        iio.imwrite(tmp, frames, fps=fps, codec="libx264", macro_block_size=1)
    os.replace(tmp, path)
    return path

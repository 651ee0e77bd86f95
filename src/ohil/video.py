"""Write frames as a GIF, an MP4 or a PNG strip, chosen by the file's extension."""

from __future__ import annotations

import os
from pathlib import Path

import imageio.v3 as iio
import numpy as np

from ohil.errors import UserError

FORMATS = (".gif", ".mp4", ".png")
VIDEO_INPUTS = (".mp4", ".webm", ".gif", ".avi", ".mov", ".mkv")
FRAME_INPUTS = (".png", ".jpg", ".jpeg")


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
        raise UserError(f"cannot write {path.name!r}: use one of {FORMATS}")
    frames = np.asarray(frames, dtype=np.uint8)
    if frames.ndim != 4 or frames.shape[-1] != 3 or len(frames) == 0:
        raise UserError(f"frames must be a non-empty (T, H, W, 3) array, got shape {frames.shape}")
    from ohil.config import make_parent
    from ohil.errors import check_writable, refused_write

    make_parent(path)
    tmp = path.with_name(f".{path.stem}.tmp{suffix}")
    check_writable(tmp, path)  # before imageio opens it: a refusal inside imageio leaves a __del__ traceback
    try:
        _write(tmp, frames, suffix, fps)
        os.replace(tmp, path)
    except PermissionError as err:
        Path(tmp).unlink(missing_ok=True)
        raise refused_write(path, err) from err
    return path


def _write(tmp: Path, frames: np.ndarray, suffix: str, fps: int) -> None:
    if suffix == ".png":
        iio.imwrite(tmp, strip(frames))
    elif suffix == ".gif":
        iio.imwrite(tmp, frames, duration=1000 / fps, loop=0)
    else:
        iio.imwrite(tmp, frames, fps=fps, codec="libx264", macro_block_size=1)


def fit_frames(frames: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """Centre-crop frames to the aspect ratio of ``size`` (height, width), then resize.

    The crop keeps the middle of the longer side; the resize averages pixels (PIL's
    area filter), so a 480x640 phone video becomes the 64x64 the models read.
    """
    from PIL import Image

    frames = np.asarray(frames)
    h, w = frames.shape[1:3]
    th, tw = size
    if (h, w) == (th, tw):
        return frames.astype(np.uint8)
    if h * tw > w * th:  # too tall
        ch = round(w * th / tw)
        y0, x0, ch, cw = (h - ch) // 2, 0, ch, w
    else:
        cw = round(h * tw / th)
        y0, x0, ch, cw = 0, (w - cw) // 2, h, cw
    out = [
        np.asarray(Image.fromarray(f[y0 : y0 + ch, x0 : x0 + cw]).resize((tw, th), Image.Resampling.BOX))
        for f in frames.astype(np.uint8)
    ]
    return np.stack(out)


def _decode(path: Path, read):
    """``read()``, with any decoder failure as one line naming ``path`` (ffmpeg's log trimmed)."""
    try:
        return read()
    except Exception as err:  # noqa: BLE001 - decoders raise many kinds on bad files
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        reason = next((line for line in reversed(lines) if "invalid" in line.lower() or "error" in line.lower()), None)
        reason = reason or (lines[0] if lines else type(err).__name__)
        raise UserError(f"{path}: cannot decode it ({reason[:200]}); is the file complete?") from err


def read_frames(path: str | os.PathLike) -> np.ndarray:
    """Frames (T, H, W, 3) uint8 of a video file or of a folder of images (sorted by name)."""
    path = Path(path)
    if not path.exists():
        raise UserError(f"{path}: no such video or folder")
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in FRAME_INPUTS)
        if not files:
            raise UserError(f"{path}: no {FRAME_INPUTS} frames in this folder")
        frames = [_decode(p, lambda p=p: np.asarray(iio.imread(p))) for p in files]
    elif path.suffix.lower() in VIDEO_INPUTS:
        frames = _decode(path, lambda: list(iio.imiter(path)))
    else:
        raise UserError(f"{path}: not a video ({VIDEO_INPUTS}) or a folder of frames")
    frames = [f[..., :3] if f.ndim == 3 else np.repeat(f[..., None], 3, axis=-1) for f in frames]
    if not frames:
        raise UserError(f"{path}: the video has no frames")
    shapes = {f.shape for f in frames}
    if len(shapes) > 1:
        raise UserError(f"{path}: frames of different sizes {sorted(shapes)}")
    return np.stack(frames).astype(np.uint8)

"""Image tensors for every model: uint8 frames to float tensors, and shift augmentation."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ohil.errors import UserError


def images_to_tensor(images) -> torch.Tensor:
    """uint8 (..., H, W, 3) -> float (..., 3, H, W) in [0, 1]."""
    x = torch.as_tensor(images)
    if x.dtype != torch.uint8 or x.shape[-1] != 3:
        raise UserError(f"images must be uint8 (..., H, W, 3), got {tuple(x.shape)} {x.dtype}")
    return x.movedim(-1, -3).float().div_(255.0)


def random_shift(frames: torch.Tensor, offsets: np.ndarray, shift: int) -> torch.Tensor:
    """Shift each sequence (B, T, C, H, W) by its (dy, dx) in [0, 2 * shift] (edge padding)."""
    if shift == 0:
        return frames
    b, t, c, h, w = frames.shape
    padded = nn.functional.pad(frames.flatten(0, 1), (shift,) * 4, mode="replicate")
    padded = padded.reshape(b, t, c, h + 2 * shift, w + 2 * shift)
    out = torch.empty_like(frames)
    for i, (dy, dx) in enumerate(offsets):
        out[i] = padded[i, :, :, dy : dy + h, dx : dx + w]
    return out

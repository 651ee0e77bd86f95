"""Demo encoder: from one demonstration's frames, the context a perception looks for.

A one-shot learner on the perceive-then-act body has one thing to produce from a
demonstration: the context that the told rung is handed (the target's and the receptacle's
appearance, :func:`~ohil.learners.conditioned.task_descriptor`), never where anything is.
The encoder reads ``frames`` frames of the demo, evenly spaced from the first to the last
(for a pick: before the reach, during the carry, after the release), each beside its
difference to the first frame (what moved: the target; where it went: the receptacle). Per
frame, convs give maps; their spatial soft-argmax keypoints and mean features, with the
frame's place in the demo, make one vector; attention pooling over the frames and an MLP
give the context (or an LSTM reads the frames in order: the paper's LSTM baseline on this
body, ``pool="lstm"``). Its push flag (the last entry) leaves through a sigmoid, as the
perception copies it to the controller, which was trained on 0 or 1.

It reads images only: the same network serves robot demos and demonstrator videos (which
have no actions or states).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from ohil.errors import UserError
from ohil.models.perception import soft_argmax_pixels


@dataclass
class DemoEncoderConfig:
    """Architecture of the demo encoder."""

    image_size: tuple[int, int] = (64, 64)
    frames: int = 4
    """Frames read from a demo, evenly spaced from its first to its last."""
    context_dim: int = 17
    filters: int = 32
    conv_layers: int = 4
    """The first two with stride 2, the rest stride 1 (3x3; the first 5x5)."""
    hidden: int = 128
    push_index: int | None = 16
    """Entry of the context that is a probability (the push flag): through a sigmoid."""
    pool: str = "attention"
    """How the frames' vectors become one: ``attention`` (weights from each frame's own
    vector) or ``lstm`` (an LSTM read in time order, its last state: the paper's LSTM
    baseline, on this body)."""

    def __post_init__(self) -> None:
        self.image_size = tuple(int(s) for s in self.image_size)
        if self.frames < 2:
            raise UserError(f"the demo encoder reads at least 2 frames (first and last), got {self.frames}")
        if min(self.context_dim, self.filters, self.conv_layers, self.hidden) < 1:
            raise UserError("demo-encoder sizes must be positive")
        if self.pool not in ("attention", "lstm"):
            raise UserError(f"the demo encoder pools by attention or lstm, got {self.pool!r}")


def frame_indices(length: int, count: int) -> np.ndarray:
    """``count`` frame indices of a demo of ``length`` frames, evenly spaced, first and last included."""
    if length < 1:
        raise UserError("an empty demonstration: it has no frames to encode")
    return np.linspace(0, length - 1, count).round().astype(int)


class DemoEncoder(nn.Module):
    """(B, K, 3, H, W) demo frames in [0, 1] (K = ``config.frames``) -> (B, context_dim)."""

    def __init__(self, config: DemoEncoderConfig):
        super().__init__()
        self.config = c = config
        convs, norms, ch = [], [], 6
        for i in range(c.conv_layers):
            k, s = (5, 2) if i == 0 else ((3, 2) if i == 1 else (3, 1))
            convs.append(nn.Conv2d(ch, c.filters, k, stride=s, padding=k // 2))
            norms.append(nn.GroupNorm(1, c.filters))
            ch = c.filters
        self.convs, self.norms = nn.ModuleList(convs), nn.ModuleList(norms)
        self.frame = nn.Sequential(nn.Linear(3 * c.filters + 1, c.hidden), nn.ReLU(), nn.Linear(c.hidden, c.hidden))
        if c.pool == "lstm":
            self.lstm = nn.LSTM(c.hidden, c.hidden, batch_first=True)
        else:
            self.score = nn.Linear(c.hidden, 1)
        self.head = nn.Sequential(
            nn.ReLU(), nn.Linear(c.hidden, c.hidden), nn.ReLU(), nn.Linear(c.hidden, c.context_dim)
        )

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        c = self.config
        b, k, _, h, w = frames.shape
        if k != c.frames or (h, w) != c.image_size:
            raise UserError(
                f"the demo encoder takes {c.frames} frames of {c.image_size[0]}x{c.image_size[1]}, got {k} of {h}x{w}"
            )
        x = torch.cat([frames, frames - frames[:, :1]], 2).flatten(0, 1)  # (B K, 6, H, W)
        for conv, norm in zip(self.convs, self.norms, strict=True):
            x = F.relu(norm(conv(x)))
        keypoints = soft_argmax_pixels(x, (1, 1)).flatten(1)  # (B K, 2 filters), in [0, 1]
        place = torch.linspace(0.0, 1.0, k).repeat(b)[:, None]
        per_frame = self.frame(torch.cat([keypoints, x.mean((2, 3)), place], -1)).reshape(b, k, -1)
        if c.pool == "lstm":
            pooled = self.lstm(per_frame)[0][:, -1]
        else:
            weights = torch.softmax(self.score(per_frame), 1)  # attention over the frames
            pooled = (weights * per_frame).sum(1)
        out = self.head(pooled)
        if c.push_index is not None:
            i = c.push_index
            out = torch.cat([out[:, :i], torch.sigmoid(out[:, i : i + 1]), out[:, i + 1 :]], -1)
        return out

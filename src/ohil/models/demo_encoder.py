"""Demo encoder: from one demonstration's frames, the context a perception looks for.

A one-shot learner on the perceive-then-act body has one thing to produce from a
demonstration: the context that the told rung is handed (the target's and the receptacle's
appearance, :func:`~ohil.learners.conditioned.task_descriptor`), never where anything is.
The encoder reads ``frames`` frames of the demo, evenly spaced from the first to the last
(for a pick: before the reach, during the carry, after the release), each beside its
difference to the first frame (what moved: the target; where it went: the receptacle). Per
frame, convs give maps; their spatial soft-argmax keypoints, mean and max features (the
max keeps what a few pixels show, such as a small object that moved), with the frame's
place in the demo, make one vector; attention pooling over the frames and an MLP give the
context (or an LSTM reads the frames in order: the paper's LSTM baseline on this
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
    colour_maps: int = 0
    """Attention maps per frame that read colours (0: none). Each map, a softmax over the
    image from the conv features, averages the frame's pixels and their squares under it:
    the mean and std of the colour where it looks. Every frame also sees the demo's last
    frame minus its first (where the target was and where it went), and a linear path takes
    these colour statistics to the context, beside the MLP: colours the training textures
    never had map to the context as the descriptor would. Training may teach the first
    frame's first two maps to look at the target and the receptacle (:func:`look_loss`)."""

    def __post_init__(self) -> None:
        self.image_size = tuple(int(s) for s in self.image_size)
        if self.frames < 2:
            raise UserError(f"the demo encoder reads at least 2 frames (first and last), got {self.frames}")
        if min(self.context_dim, self.filters, self.conv_layers, self.hidden) < 1:
            raise UserError("demo-encoder sizes must be positive")
        if self.pool not in ("attention", "lstm"):
            raise UserError(f"the demo encoder pools by attention or lstm, got {self.pool!r}")
        if self.colour_maps < 0:
            raise UserError(f"colour_maps must be >= 0, got {self.colour_maps}")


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
        convs, norms, ch = [], [], 9 if c.colour_maps else 6
        for i in range(c.conv_layers):
            k, s = (5, 2) if i == 0 else ((3, 2) if i == 1 else (3, 1))
            convs.append(nn.Conv2d(ch, c.filters, k, stride=s, padding=k // 2))
            norms.append(nn.GroupNorm(1, c.filters))
            ch = c.filters
        self.convs, self.norms = nn.ModuleList(convs), nn.ModuleList(norms)
        colours = 6 * c.colour_maps  # mean and std of RGB under each colour map
        if c.colour_maps:
            self.colour_logits = nn.Conv2d(c.filters, c.colour_maps, 1)
            self.colour_linear = nn.Linear(colours, c.context_dim)
        self.frame = nn.Sequential(
            nn.Linear(4 * c.filters + 1 + colours, c.hidden), nn.ReLU(), nn.Linear(c.hidden, c.hidden)
        )
        if c.pool == "lstm":
            self.lstm = nn.LSTM(c.hidden, c.hidden, batch_first=True)
        else:
            self.score = nn.Linear(c.hidden, 1)
        self.head = nn.Sequential(
            nn.ReLU(), nn.Linear(c.hidden, c.hidden), nn.ReLU(), nn.Linear(c.hidden, c.context_dim)
        )

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        return self.encode(frames)[0]

    def encode(self, frames: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor | None]:
        """(B, K, 3, H, W) frames -> the (B, context_dim) context and the colour maps' logits
        (B, K, colour_maps, H, W), upsampled from the conv grid (None without colour maps)."""
        c = self.config
        b, k, _, h, w = frames.shape
        if k != c.frames or (h, w) != c.image_size:
            raise UserError(
                f"the demo encoder takes {c.frames} frames of {c.image_size[0]}x{c.image_size[1]}, got {k} of {h}x{w}"
            )
        inputs = [frames, frames - frames[:, :1]]
        if c.colour_maps:
            inputs.append((frames[:, -1:] - frames[:, :1]).expand(-1, k, -1, -1, -1))
        x = torch.cat(inputs, 2).flatten(0, 1)  # (B K, 6 or 9, H, W)
        for conv, norm in zip(self.convs, self.norms, strict=True):
            x = F.relu(norm(conv(x)))
        keypoints = soft_argmax_pixels(x, (1, 1)).flatten(1)  # (B K, 2 filters), in [0, 1]
        place = torch.linspace(0.0, 1.0, k).repeat(b)[:, None]
        features = [keypoints, x.mean((2, 3)), x.amax((2, 3)), place]  # the max: a small object's features
        logits = None
        if c.colour_maps:  # read at the image's resolution: a small object's own pixels
            logits = F.interpolate(self.colour_logits(x), size=(h, w), mode="bilinear", align_corners=False)
            colours = colour_stats(frames.flatten(0, 1), logits)  # (B K, 6 M)
            features.append(colours)
        per_frame = self.frame(torch.cat(features, -1)).reshape(b, k, -1)
        if c.pool == "lstm":
            pooled = self.lstm(per_frame)[0][:, -1]
            out = self.head(pooled)
        else:
            weights = torch.softmax(self.score(per_frame), 1)  # attention over the frames
            out = self.head((weights * per_frame).sum(1))
        if c.colour_maps:  # the same frame weights pool the colours for the linear path
            pooled_colours = colours.reshape(b, k, -1)
            pooled_colours = pooled_colours[:, -1] if c.pool == "lstm" else (weights * pooled_colours).sum(1)
            out = out + self.colour_linear(pooled_colours)
        if c.push_index is not None:
            i = c.push_index
            out = torch.cat([out[:, :i], torch.sigmoid(out[:, i : i + 1]), out[:, i + 1 :]], -1)
        return out, None if logits is None else logits.reshape(b, k, *logits.shape[1:])


def colour_stats(images: torch.Tensor, logits: torch.Tensor) -> torch.Tensor:
    """(N, 3, H, W) frames and (N, M, h, w) map logits -> (N, 6 M): per map (a softmax over
    the grid), the RGB mean and std of the frame under it (pixels pooled to the map's grid)."""
    h, w = logits.shape[-2:]
    weights = F.softmax(logits.flatten(2), -1)  # (N, M, h w)
    mean = F.adaptive_avg_pool2d(images, (h, w)).flatten(2)  # (N, 3, h w)
    square = F.adaptive_avg_pool2d(images**2, (h, w)).flatten(2)
    m = torch.einsum("nmp,ncp->nmc", weights, mean)
    std = (torch.einsum("nmp,ncp->nmc", weights, square) - m**2).clamp_min(1e-6).sqrt()
    return torch.cat([m, std], -1).flatten(1)


def look_loss(logits: torch.Tensor, uv: torch.Tensor, mask: torch.Tensor, image_size, sigma: float = 1.5):
    """Cross-entropy that teaches the first frame's first ``P`` colour maps where to look.

    ``logits`` (B, K, M, h, w) from :meth:`DemoEncoder.encode`, ``uv`` (B, P, 2) the image
    positions of what each of them should read (the target and the receptacle where they were
    at the demo's start: known in training, from the stored positions and the camera), ``mask``
    (B, P) which count (a push has no target object). The label is a Gaussian of ``sigma``
    map pixels: at image resolution, 1.5 keeps most of its mass inside a 5-pixel object, so
    the map that fits it reads the object's colour, not the table's around it."""
    from ohil.models.perception import heatmap_cross_entropy, heatmap_targets

    first = logits[:, 0, : uv.shape[1]]  # (B, P, h, w)
    ce = heatmap_cross_entropy(first, heatmap_targets(uv, image_size, first.shape[-2:], sigma))
    return (ce * mask).sum() / mask.sum().clamp_min(1.0)

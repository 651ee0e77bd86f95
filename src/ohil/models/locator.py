"""The locators: where, within a pixel, does a pick's receptacle (or its target) lie?

A pick holds its receptacle (its release point) from the episode's first frame, so that frame's
estimate stands for the whole episode, and its error is a bias the controller cannot average
away: 0.4-0.7 cm median in depth on the verifier body's test rows (``results/
perception_table_verifier.md``), where the controller's budget is about 0.3. The body finds the
receptacle with a heat map at a quarter of the frame's resolution and a second look whose crop
is smaller than a container, trained on demo frames whose crops were centred within a pixel of
the truth; it learned to return its crop's centre (docs/perception.md, "Where the depth error
came from").

The locator is a small conv net that looks at a crop of the frame's own pixels around the
body's estimate, wide enough to hold the whole bin or container, beside the descriptor's
receptacle part (colour mean and std), and says how far the receptacle's true centre (projected
onto the image at the table top) lies from the crop's centre, in image pixels. It is trained on
fresh scenes' first frames (``ohil generate scenes``, ``ohil train locator``), with crops
centred anywhere within a few pixels of the truth, so that it cannot learn the centre; at a
rollout's first frame it runs :attr:`LocatorConfig.passes` times, each crop centred where the
last one put the receptacle. The same network on the descriptor's object part
(``point="target"``, ``ohil train locator --point target``) finds a pick's target, which the body
then holds until its controller first closes the fingers. A push's receptacle moves with the hand
beside it, in no first frame; its locator (``point="pushed"``, ``ohil train locator --point
pushed``) is trained on frames from within expert pushes (``ohil generate scenes --layout
pushes``) and runs on every frame of a push.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ohil.errors import UserError
from ohil.models.layers import channels_last, refresh_constants, run_layers
from ohil.models.perception import crop
from ohil.models.verifier import OBJECT_PART, RECEPTACLE_PART

POINTS = {"receptacle": RECEPTACLE_PART, "target": OBJECT_PART, "pushed": RECEPTACLE_PART}
"""What a locator can find, and the part of the descriptor that names it: a pick's receptacle or
target on its first frame, or a push's receptacle on every frame (the hand beside or behind it)."""


@dataclass
class LocatorConfig:
    """The locator's network and how a rollout uses it."""

    crop: int = 24
    """Half width of its crop, in image pixels (of the body's frames)."""
    side: int = 48
    """The crop is resampled to ``side`` x ``side`` (1:1 at the defaults)."""
    filters: int = 32
    hidden: int = 128
    passes: int = 2
    """Looks at a rollout's first frame, each centred on the last one's answer."""
    point: str = "receptacle"
    """What it finds (:data:`POINTS`): a pick's receptacle's centre at the table top, a pick's
    target object's centre, or a push's receptacle's centre at the table top."""

    @property
    def part(self) -> slice:
        """The descriptor's part that it reads."""
        return POINTS[self.point]

    def __post_init__(self) -> None:
        if self.point not in POINTS:
            raise UserError(f"a locator finds one of {sorted(POINTS)}, got {self.point!r}")
        if self.crop < 2 or self.side < 16 or self.side % 8 or self.filters < 1 or self.hidden < 1 or self.passes < 1:
            raise UserError(
                "a locator needs crop >= 2, side >= 16 and a multiple of 8, filters, hidden and passes >= 1; got "
                f"crop {self.crop}, side {self.side}, filters {self.filters}, hidden {self.hidden}, passes {self.passes}"
            )


class Locator(nn.Module):
    """(N, 3, side, side) crops and (N, P) parts of the descriptor (its :attr:`LocatorConfig.part`)
    -> (N, 2) offsets of the point's centre from each crop's centre, in image pixels."""

    def __init__(self, config: LocatorConfig):
        super().__init__()
        self.config = c = config
        f, d = c.filters, c.part.stop - c.part.start
        self.convs = nn.Sequential(
            nn.Conv2d(3 + d + 2, f, 3, 1, 1), nn.ReLU(), nn.Conv2d(f, f, 3, 2, 1), nn.ReLU(),
            nn.Conv2d(f, 2 * f, 3, 2, 1), nn.ReLU(), nn.Conv2d(2 * f, 2 * f, 3, 2, 1), nn.ReLU(),
        )  # fmt: skip
        cells = (c.side // 8) ** 2
        self.head = nn.Sequential(nn.Linear(2 * f * cells + d, c.hidden), nn.ReLU(), nn.Linear(c.hidden, 2))
        ramp = (torch.arange(c.side, dtype=torch.float32) + 0.5) / c.side * 2 - 1
        grid = torch.stack([ramp.expand(c.side, c.side), ramp[:, None].expand(c.side, c.side)])
        self.register_buffer("grid", grid, persistent=False)  # u, v from -1 to 1 across the crop

    def forward(self, crops: torch.Tensor, part: torch.Tensor, constants: dict | None = None) -> torch.Tensor:
        """``constants`` (from :meth:`episode_constants` for these parts): the first conv reads
        the crop's three channels alone and adds what the part and coordinate channels give,
        every conv in channels-last memory (a rollout's frames; only the float rounding changes)."""
        s = crops.shape[-1]
        if constants is None:
            x = torch.cat([crops, self._constant_channels(part, s)], 1)
            x = run_layers(self.convs, x)
        else:
            first, *later = [m for m in self.convs if type(m) is nn.Conv2d]  # each followed by a ReLU
            x = channels_last(crops)
            x = F.relu(F.conv2d(x, constants["weight"], None, first.stride, first.padding) + constants["first"])
            for conv, weight in zip(later, constants["weights"], strict=True):
                x = F.relu(F.conv2d(x, weight, conv.bias, conv.stride, conv.padding))
        return run_layers(self.head, torch.cat([x.flatten(1), part], -1)) * self.config.crop

    def _constant_channels(self, part: torch.Tensor, s: int) -> torch.Tensor:
        """(N, P + 2, s, s): the input channels after the crop's (the part, the coordinates)."""
        return torch.cat([part[:, :, None, None].expand(-1, -1, s, s), self.grid.expand(len(part), -1, -1, -1)], 1)

    def episode_constants(self, context: torch.Tensor) -> dict:
        """What the first conv computes from the channels that stay the same while ``context``
        (N, D) does (its part of the descriptor, the coordinate channels), bias included, and the
        convs' weights in channels-last memory: :meth:`forward`'s ``constants`` for a rollout,
        whose every frame has the same context. The weights are read now."""
        convs = [m for m in self.convs if type(m) is nn.Conv2d]
        first, s, last = convs[0], self.config.side, channels_last
        channels = self._constant_channels(context[:, self.config.part], s)
        return {
            "context": context,
            "weight": last(first.weight[:, :3]),
            "first": last(F.conv2d(channels, first.weight[:, 3:], first.bias, first.stride, first.padding)),
            "weights": [last(m.weight) for m in convs[1:]],
        }

    def offsets(
        self, images: torch.Tensor, points: torch.Tensor, context: torch.Tensor, constants: dict | None = None
    ) -> torch.Tensor:
        """(N, 3, H, W) images, (N, 2) image points, (N, D) descriptors -> (N, 2) offsets, pixels
        (``constants``: as in :meth:`forward`, for these descriptors)."""
        c = self.config
        crops = crop(images, points[:, None], float(c.crop), c.side)
        return self(crops, context[:, c.part], constants)

    def locate(
        self,
        images: torch.Tensor,
        points: torch.Tensor,
        context: torch.Tensor,
        passes: int | None = None,
        constants: dict | None = None,
    ) -> torch.Tensor:
        """Where its point is: (N, 2) image points, from ``points`` through ``passes`` looks (None:
        :attr:`LocatorConfig.passes`, as a rollout looks). ``constants``: a rollout's dict,
        empty on its first frame, which this call fills with :meth:`episode_constants` (again if
        the context changed) and later calls read."""
        if constants is not None:
            refresh_constants(constants, context, self.episode_constants)
        for _ in range(self.config.passes if passes is None else passes):
            points = points + self.offsets(images, points, context, constants)
        return points

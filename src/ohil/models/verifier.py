"""The verifiers: which of a scene's containers (or objects) does the told descriptor name?

On held-out textures the perception's receptacle map sometimes peaks on the other container of
a two-container scene (the one beside where the hand starts, or the one whose texture stands
out from the table), and a push or a release then goes to the wrong one. The map's *second*
peak is then mostly on the named container. The verifier is a small conv net that looks at a
crop of the image's own pixels around a candidate point beside the descriptor's receptacle part
(colour mean and std) and says whether the crop shows the named container: trained on fresh
two-container scenes' first frames (``ohil generate scenes --layout containers``, ``ohil train
verifier``), with crops at both containers and at the map's own peaks, the body frozen.

At a rollout's first frame (:meth:`ohil.learners.perception.PerceiveActPolicy.explain`) the
candidates are the receptacle map's :attr:`VerifierConfig.candidates` highest peaks, each
scored by the verifier's logit plus :attr:`VerifierConfig.beta` times the map's own logit
there; the best one is where the receptacle is looked for from then on, within
:attr:`VerifierConfig.window` pixels of where it was found a frame before
(:func:`window_mask`).

The same network on the descriptor's object part (``point="target"``, ``ohil train verifier
--point target``) checks a pick's target: on the first frame the target map's peaks compete
the same way, and the target locator starts from the winner (the body's own estimate where
the winner is the map's own peak), so that a map that peaks on another object of the scene is
overruled where the named object is among its next peaks.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ohil.errors import UserError
from ohil.models.layers import run_layers
from ohil.models.perception import HEATMAPS, crop, map_pixel_centres

RECEPTACLE_PART = slice(10, 16)
"""The descriptor's receptacle part (:func:`ohil.learners.conditioned.task_descriptor`)."""
OBJECT_PART = slice(0, 10)
"""The descriptor's object part (:func:`ohil.learners.conditioned.task_descriptor`)."""
PARTS = {"receptacle": RECEPTACLE_PART, "target": OBJECT_PART}
"""What a verifier can check, and the descriptor part that names it."""
MAPS = {"receptacle": HEATMAPS.index("receptacle"), "target": HEATMAPS.index("object")}
"""Each point's heat map (its channel of :meth:`ohil.models.perception.Perception.heatmap_logits`)."""
CROPS = {"receptacle": 16, "target": 10}
"""Each point's default crop half width (image pixels): a container, or an object and not its neighbours."""


@dataclass
class VerifierConfig:
    """The verifier's network and the rule that uses it."""

    crop: int | None = None
    """Half width of its crop, in image pixels (of the body's frames); None: its point's
    (:data:`CROPS`)."""
    side: int = 32
    """The crop is resampled to ``side`` x ``side``."""
    filters: int = 32
    candidates: int = 3
    """How many of the receptacle map's peaks compete."""
    separation: int = 2
    """Peaks closer than this many map pixels are one."""
    beta: float = 2.0
    """Weight of the map's own logit beside the verifier's."""
    window: float = 12.0
    """After the first frame, the receptacle is looked for within this many image pixels of
    where it was found a frame before (a receptacle verifier's; a target's starts the target
    locator once)."""
    point: str = "receptacle"
    """What it checks (:data:`PARTS`): the receptacle a push or a pick names, or a pick's target."""

    def __post_init__(self) -> None:
        if self.point not in PARTS:
            raise UserError(f"a verifier checks one of {sorted(PARTS)}, got {self.point!r}")
        if self.crop is None:
            self.crop = CROPS[self.point]
        if self.crop < 2 or self.side < 8 or self.candidates < 1 or self.window <= 0:
            raise UserError(
                f"a verifier needs crop >= 2, side >= 8, candidates >= 1 and window > 0; got crop {self.crop}, "
                f"side {self.side}, candidates {self.candidates}, window {self.window}"
            )


class Verifier(nn.Module):
    """(N, 3, side, side) crops and (N, d) descriptor parts (the point's, :data:`PARTS`) -> (N,)
    logits (> 0: the crop shows the named container or object)."""

    def __init__(self, config: VerifierConfig):
        super().__init__()
        self.config = config
        self.part = PARTS[config.point]
        f, d = config.filters, self.part.stop - self.part.start
        self.convs = nn.Sequential(
            nn.Conv2d(3 + d, f, 3, 2, 1), nn.ReLU(), nn.Conv2d(f, f, 3, 2, 1), nn.ReLU(),
            nn.Conv2d(f, 2 * f, 3, 2, 1), nn.ReLU(),
        )  # fmt: skip
        self.head = nn.Sequential(nn.Linear(4 * f + d, 64), nn.ReLU(), nn.Linear(64, 1))

    def forward(self, crops: torch.Tensor, named: torch.Tensor) -> torch.Tensor:
        s = crops.shape[-1]
        x = torch.cat([crops, named[:, :, None, None].expand(-1, -1, s, s)], 1)
        x = run_layers(self.convs, x)
        return run_layers(self.head, torch.cat([x.mean((2, 3)), x.amax((2, 3)), named], -1)).squeeze(-1)

    def score(self, images: torch.Tensor, points: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """(N, 3, H, W) images, (N, K, 2) image points, (N, D) descriptors -> (N, K) logits."""
        c = self.config
        n, k = points.shape[:2]
        crops = crop(images, points, float(c.crop), c.side)
        return self(crops, context[:, self.part].repeat_interleave(k, 0)).reshape(n, k)


def map_peaks(
    logits: torch.Tensor, size: tuple[int, int], count: int, separation: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """(N, h, w) one heat map per row -> its ``count`` highest peaks, each at least
    ``separation`` map pixels from a higher one: (N, count, 2) image points of an image of
    ``size`` (the peaks' pixel centres) and (N, count) their logits."""
    n, h, w = logits.shape
    us, vs = map_pixel_centres(logits, size)
    flat = logits.reshape(n, -1).clone()
    ys, xs = torch.arange(h).repeat_interleave(w), torch.arange(w).repeat(h)
    points, values = [], []
    for _ in range(count):
        values.append(flat.max(-1).values)
        best = flat.argmax(-1)
        by, bx = ys[best], xs[best]
        points.append(torch.stack([us[bx], vs[by]], -1))
        near = ((ys[None] - by[:, None]).abs() <= separation) & ((xs[None] - bx[:, None]).abs() <= separation)
        flat = flat.masked_fill(near, float("-inf"))
    return torch.stack(points, 1), torch.stack(values, 1)


def window_mask(logits: torch.Tensor, size: tuple[int, int], centres: torch.Tensor, half: float) -> torch.Tensor:
    """``logits`` (N, C, h, w) with every map pixel farther than ``half`` image pixels (in u or v)
    from its map's centre in ``centres`` (N, C, 2) set to -inf; a NaN centre leaves its map whole."""
    h, w = logits.shape[-2:]
    us, vs = map_pixel_centres(logits, size)
    far_u = (us.view(1, 1, 1, w) - centres[..., 0, None, None]).abs() > half
    far_v = (vs.view(1, 1, h, 1) - centres[..., 1, None, None]).abs() > half
    far = (far_u | far_v) & ~torch.isnan(centres).any(-1)[..., None, None]
    return logits.masked_fill(far, float("-inf"))


def choose(verifier: Verifier, images, logits_map, context, size) -> tuple[torch.Tensor, dict]:
    """Where the verifier's point (a receptacle, a target) is on a first frame, ``logits_map`` its
    heat map (N, h, w): (N, 2) image points, the best of the map's peaks
    by verifier logit + beta x map logit, and what decided (``points``, ``verifier``, ``map``,
    ``chosen``) for a caller that records it."""
    c = verifier.config
    points, values = map_peaks(logits_map, size, c.candidates, c.separation)
    verdict = verifier.score(images, points, context)
    chosen = (verdict + c.beta * values).argmax(-1)
    picked = points[torch.arange(len(points)), chosen]
    return picked, {"points": points, "verifier": verdict, "map": values, "chosen": chosen}

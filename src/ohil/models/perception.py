"""Perception: from an image, the robot state and a context, the primitive's task positions.

The context says *what* to look for (the told task's appearance descriptor on the ladder's
conditioned rung; what a demonstration produces for a one-shot learner); the network says
*where* it is. Out come the positions a controller reads, in the layout of the simulator's
privileged state (:meth:`ohil.sim.env.TabletopEnv.privileged_state`): the target object's
xyz, the receptacle's xy, the goal's xy and the push flag (taken from the context).

Design (measured in ``docs/perception.md``): the image, the context as constant input
channels and two coordinate channels go through a few convs to maps at half the image's
resolution. Three of the last layer's channels are *heat maps* (target object, receptacle,
goal): their spatial softmax is trained by cross-entropy against a Gaussian at the true
point's projected image position (dense supervision: regression alone confuses the
objects). Each heat map's expected position is turned into a table position through the
known camera (:class:`ohil.sim.camera.CameraModel`, kept here as numbers): back-projected
onto the plane at the point's height (the object's half height, from the context; the
table for the receptacle and goal). An MLP over every channel's soft-argmax keypoints,
those table positions and the robot state adds a correction, trained by regression.

With ``refine`` > 0 the network takes a *second look*: around each first heat map's peak it
crops ``2 refine`` image pixels square (bilinear, ``refine_scale`` crop pixels per image
pixel), and a small conv net over the crop, the context and which point it looks for gives a
finer heat map, trained like the first against the same projected point; its expected
position replaces the first look's in the geometry. The first look finds the object among
the others; the second places it within a fraction of an image pixel.

Every pass works under :func:`torch.func.functional_call` (nothing is stored on the module
during a pass; no BatchNorm), so an inner step can adapt the context.

A rollout's frames share their context, so the first convs of the trunk and of the second look
see the same context, coordinate and which-point channels at every step: ``forward(...,
constants={})`` computes what those channels give through the first convs once (the bias
included), and each later call with the same dict convolves only the image's three channels
and adds it (:meth:`Perception.episode_constants`). The convs are linear, so the outputs are
the same up to float rounding (tested); the step is cheaper by the channels left out.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import torch
from torch import nn
from torch.nn import functional as F

from ohil.errors import UserError
from ohil.models.layers import channels_last, refresh_constants, run_layers
from ohil.sim.tasks import INSIDE_SLOTS

HEATMAPS = ("object", "receptacle", "goal")
"""The heat-map channels, in order."""
POSITION_DIM = 7
"""Object xyz, receptacle xy, goal xy."""
DM = 10.0
"""Positions are regressed in decimetres (errors of a few cm are O(0.1-1))."""


@dataclass
class PerceptionConfig:
    """Architecture of the perception network."""

    image_size: tuple[int, int] = (64, 64)
    """Input (height, width)."""
    trunk_size: tuple[int, int] | None = None
    """Size the first look reads the image at (area-resized from ``image_size``); None: the
    image's own. A large image with a small trunk keeps the first look's cost and gives the
    second look, which crops the full image, real pixels where a small image has only
    interpolated ones."""
    state_dim: int = 4
    """Robot-state size (end-effector xyz first)."""
    context_dim: int = 17
    """Size of the context (the task descriptor on the conditioned rung)."""
    half_height_index: int | None = 9
    """Index in the context of the object's half height x 10 (the descriptor's), the height
    of the plane its heat map is back-projected onto; None: the table plus 2.5 cm."""
    push_index: int | None = 16
    """Index in the context of the push flag (copied to the output); None: output 0."""
    filters: int = 32
    """Conv filters per layer."""
    conv_layers: int = 4
    """Conv layers: the first 5x5 with stride 2, the rest 3x3 with stride 1."""
    hidden: int = 256
    """Width of the correction MLP's two hidden layers."""
    sigma: float = 1.0
    """Standard deviation, in heat-map pixels, of the Gaussian the heat maps are trained toward."""
    window: int = 0
    """Half-width, in heat-map pixels, of the window around each heat map's peak that its
    position is read from (a local soft-argmax: probability on a distractor elsewhere does not
    pull the estimate toward it); 0: the whole map."""
    camera: dict = field(default_factory=dict)
    """The camera (:meth:`ohil.sim.camera.CameraModel.to_dict`): ``pos``, ``rot``, ``fovy``."""
    receptacle_z: float = 0.0
    """Height of the plane the receptacle and goal heat maps are back-projected onto (the
    table top, where their projected labels lie)."""
    refine: int = 0
    """Half-width, in image pixels, of the second look's crop around each first estimate; 0:
    no second look."""
    refine_scale: int = 2
    """Crop pixels per image pixel in the second look."""
    refine_layers: int = 3
    """Conv layers (3x3, stride 1) of the second look."""
    refine_jitter: float = 1.0
    """Standard deviation, in image pixels, of the noise added to the crop centres in training
    (so that the second look learns to correct first estimates that are off)."""
    correction_keypoints: bool = True
    """The correction MLP reads every trunk channel's soft-argmax keypoint beside the heat-map
    points, their table positions and the robot state; False: zeros in their place (the weights
    keep their shape), so that what the arm does elsewhere in the image cannot move the estimate
    (the goal-kind head reads them either way)."""
    refine_coords: bool = True
    """The second look reads two coordinate channels across its crop; False: zeros in their
    place (the weights keep their shape), so that it cannot learn where in its crop the point
    usually lies (near the centre, where the first look put it) and must find it in what the
    crop shows: but for the crop's edges, a shifted crop then shifts its map alike."""
    refine_points: int = 3
    """How many of the heat maps, in :data:`HEATMAPS` order, get the second look: 3 (all), or 2
    (the object and the receptacle; the goal, a bare spot on the table, keeps its first look)."""
    film: bool = False
    """The context also scales and shifts every trunk layer's channels (FiLM, Perez et al.
    2018: ``x * (1 + gamma(c)) + beta(c)`` after each norm, from a linear map of the context
    that starts at zero, so that a checkpoint trained without it loads unchanged); off: the
    context enters as constant input channels alone, which through the first conv is only a
    context-dependent bias of its channels."""
    displaced_goal: bool = False
    """A push's goal is of one of two kinds: a *marker* the goal heat map finds (the bin's), or a
    *displacement* of the receptacle (a container's: a bare spot beside where it stood). With
    this on, a goal-kind head (an MLP on the detached features and the trunk's pooled maps,
    trained by cross-entropy on which kind the demo's task has) chooses between the goal map's
    estimate and the receptacle's estimate plus a learned offset; off: the goal map's estimate
    always."""

    release_slots: float = 0.0
    """Estimate a pick's release point (:meth:`ohil.sim.env.TabletopEnv.release_point`) for a
    controller that reads it: > 0, the distance (m) along x and y from the bin's centre to its
    four quadrant spots. A bin head (an MLP on the pooled maps) says whether the pick's
    receptacle is the bin, a slot head (an MLP on the trunk's features where each spot projects
    into the image, beside which spot it is) whether each spot already holds an object, and
    :func:`release_rule` turns the receptacle's estimated centre, the free spots and the hand
    (the robot state) into the spot the expert would drop on; a container gets its centre. The
    receptacle is still trained on its centre (``loss_of``'s ``centre``); 0: off."""

    slot_crop: int = 0
    """With ``release_slots``: > 0, the slot head reads a crop of the image at its own
    resolution, this many image pixels each side of each spot's projection, through a small
    CNN of its own (the *slot look*), so that its loss trains nothing else; 0: the trunk's maps
    sampled at the spot (their loss then reaches the trunk)."""

    slot_window: int = 0
    """With ``release_slots`` and no ``slot_crop``: > 0, the slot head reads a ``k`` x ``k`` grid,
    one trunk cell apart, of the trunk's maps *detached*, centred where an object standing in
    the spot shows its middle (:data:`SLOT_LOOK_Z`), through a head of its own; 0: one sample at
    the spot's floor."""

    def __post_init__(self) -> None:
        self.image_size = tuple(int(s) for s in self.image_size)
        self.trunk_size = self.image_size if self.trunk_size is None else tuple(int(s) for s in self.trunk_size)
        if any(t > i for t, i in zip(self.trunk_size, self.image_size, strict=True)):
            raise UserError(f"trunk_size {self.trunk_size} is larger than the image {self.image_size}")
        if min(self.filters, self.conv_layers, self.hidden, self.state_dim, self.context_dim) < 1:
            raise UserError("perception sizes must be positive")
        if self.conv_layers < 2:
            raise UserError("the perception needs at least 2 conv layers (one for the heat maps)")
        if self.sigma <= 0:
            raise UserError(f"sigma must be positive, got {self.sigma}")
        if self.refine < 0 or self.refine_scale < 1 or self.refine_layers < 1 or self.refine_jitter < 0:
            raise UserError("refine, refine_jitter must be >= 0 and refine_scale, refine_layers >= 1")
        if not 1 <= self.refine_points <= len(HEATMAPS):
            raise UserError(f"refine_points must be 1-{len(HEATMAPS)}, got {self.refine_points}")
        if self.slot_crop < 0 or (self.slot_crop and not self.release_slots):
            raise UserError(f"slot_crop must be >= 0 and needs release_slots, got {self.slot_crop}")
        if self.slot_window < 0 or (self.slot_window and (not self.release_slots or self.slot_crop)):
            raise UserError(
                f"slot_window must be >= 0 and needs release_slots and no slot_crop, got {self.slot_window}"
            )
        if self.camera and not {"pos", "rot", "fovy"} <= set(self.camera):
            raise UserError("camera needs pos, rot and fovy (see ohil.sim.camera.CameraModel.to_dict)")

    @property
    def map_size(self) -> tuple[int, int]:
        return ((self.trunk_size[0] + 1) // 2, (self.trunk_size[1] + 1) // 2)

    @property
    def crop_size(self) -> int:
        """Side of the second look's crop, in crop pixels."""
        return 2 * self.refine * self.refine_scale


POSITION_LOSSES = ("mse", "l1")


def map_pixel_centres(logits: torch.Tensor, size: tuple[int, int]) -> tuple[torch.Tensor, torch.Tensor]:
    """The (w,) u and (h,) v of the centres of an (N, C, h, w) map's pixels, in pixels of an image
    of ``size`` that the map covers whole (image pixel centres at half-integers). Shared between
    calls: read them, never write into them."""
    h, w = logits.shape[-2:]
    return _pixel_centres(h, w, tuple(size), logits.dtype)


def _shared(make):
    """``make``'s tensors made once per argument and shared between calls (read only), as plain
    tensors whichever autograd mode the first call ran in."""
    return lru_cache(maxsize=64)(torch.inference_mode(False)(make))


@_shared
def _pixel_centres(h: int, w: int, size: tuple[int, int], dtype: torch.dtype) -> tuple[torch.Tensor, torch.Tensor]:
    us = (torch.arange(w, dtype=dtype) + 0.5) * (size[1] / w)
    vs = (torch.arange(h, dtype=dtype) + 0.5) * (size[0] / h)
    return us, vs


@_shared
def _indices(n: int) -> torch.Tensor:
    """``torch.arange(n)``."""
    return torch.arange(n)


@_shared
def _coordinate_grid(h: int, w: int) -> tuple[torch.Tensor, torch.Tensor]:
    """The (1, 1, h, w) x and y coordinate channels, each from -1 to 1."""
    ys = torch.linspace(-1.0, 1.0, h).view(1, 1, h, 1).expand(1, 1, h, w)
    xs = torch.linspace(-1.0, 1.0, w).view(1, 1, 1, w).expand(1, 1, h, w)
    return xs, ys


def area_resize(images: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(N, C, H, W) -> (N, C, h, w), each pixel the mean of the ones it covers (as
    ``F.interpolate(mode="area")``); a whole-number factor takes the plain average pool, which
    gives the same numbers at half the cost."""
    (big_h, big_w), (h, w) = images.shape[-2:], size
    if big_h % h == 0 and big_w % w == 0 and big_h // h == big_w // w:
        return F.avg_pool2d(images, big_h // h)
    return F.interpolate(images, size=size, mode="area")


def soft_argmax_pixels(logits: torch.Tensor, size: tuple[int, int]) -> torch.Tensor:
    """(N, C, h, w) logits -> (N, C, 2) expected (u, v) in pixels of an image of ``size``
    (pixel centres at half-integers), each map covering the whole image."""
    h, w = logits.shape[-2:]
    return F.softmax(logits.flatten(2), -1) @ _pixel_grid(h, w, tuple(size), logits.dtype)


@_shared
def _pixel_grid(h: int, w: int, size: tuple[int, int], dtype: torch.dtype) -> torch.Tensor:
    """(h * w, 2): the (u, v) of each map pixel's centre, row by row."""
    us, vs = _pixel_centres(h, w, size, dtype)
    return torch.stack([us.expand(h, w), vs[:, None].expand(h, w)], -1).reshape(h * w, 2)


def local_soft_argmax_pixels(logits: torch.Tensor, size: tuple[int, int], window: int) -> torch.Tensor:
    """As :func:`soft_argmax_pixels`, over the (2 window + 1)^2 map pixels around each map's peak."""
    n, c, h, w = logits.shape
    flat = logits.flatten(2)
    peak = flat.argmax(-1)  # (N, C)
    py, px = peak // w, peak % w
    ys, xs = _indices(h), _indices(w)
    near_y = (ys.view(1, 1, h) - py[..., None]).abs() <= window  # (N, C, h)
    near_x = (xs.view(1, 1, w) - px[..., None]).abs() <= window
    near = (near_y[..., :, None] & near_x[..., None, :]).flatten(2)
    masked = flat.masked_fill(~near, float("-inf")).reshape(n, c, h, w)
    return soft_argmax_pixels(masked, size)


def track_prior(logits: torch.Tensor, size: tuple[int, int], previous: torch.Tensor, sd: float) -> torch.Tensor:
    """``logits`` (N, C, h, w) plus the log of a Gaussian prior (``sd`` image pixels) around
    ``previous`` (N, C, 2) image positions: a peak near where the point was a frame ago wins
    over an alike one elsewhere unless the map prefers the other by more than the prior's
    penalty (0.5 (d / sd)^2 at distance d)."""
    h, w = logits.shape[-2:]
    us, vs = map_pixel_centres(logits, size)
    du = (us.view(1, 1, 1, w) - previous[..., 0, None, None]) / sd
    dv = (vs.view(1, 1, h, 1) - previous[..., 1, None, None]) / sd
    return logits - 0.5 * (du**2 + dv**2)


def heatmap_targets(uv: torch.Tensor, size: tuple[int, int], map_size: tuple[int, int], sigma: float) -> torch.Tensor:
    """(N, C, 2) image positions -> (N, C, h, w) normalised Gaussians on the heat-map grid."""
    h, w = map_size
    u = uv[..., 0:1] * (w / size[1]) - 0.5
    v = uv[..., 1:2] * (h / size[0]) - 0.5
    gx = torch.exp(-((torch.arange(w, dtype=uv.dtype) - u) ** 2) / (2 * sigma**2))  # (N, C, w)
    gy = torch.exp(-((torch.arange(h, dtype=uv.dtype) - v) ** 2) / (2 * sigma**2))  # (N, C, h)
    g = gy[..., :, None] * gx[..., None, :]
    return g / g.flatten(2).sum(-1).clamp_min(1e-12)[..., None, None]


def heatmap_cross_entropy(logits: torch.Tensor, targets: torch.Tensor) -> torch.Tensor:
    """(N, C, h, w) logits and target distributions -> (N, C) cross-entropy of each map's
    spatial softmax against its target."""
    return -(targets * F.log_softmax(logits.flatten(2), -1).reshape_as(targets)).flatten(2).sum(-1)


SLOT_FILTERS = 16
"""Channels of the slot look's convs (:attr:`PerceptionConfig.slot_crop`)."""

SLOT_LOOK_Z = 0.033
"""Height (m, above the receptacle plane) at which the slot look centres its crops: the middle of
an object standing in a spot (the floor, 6 mm, plus a half height of 2-3 cm). From this
camera an object rises well above its foot's projection, over the floor of the spot behind
it, so a crop at the floor would see its neighbour's object as much as its own."""

SLOTS = torch.as_tensor(INSIDE_SLOTS, dtype=torch.float32)
"""A receptacle's quadrant spots in units of the slot offset (:data:`ohil.sim.tasks.INSIDE_SLOTS`)."""


def release_rule(centre: torch.Tensor, occupied: torch.Tensor, hand: torch.Tensor, offset: float) -> torch.Tensor:
    """(N, 2) where to release into a bin centred at ``centre`` (N, 2) whose spots
    ``occupied`` (N, 4) bool already hold objects, the hand at ``hand`` (N, 2): the spot
    farthest from the occupied ones, or with none, the spot nearest the hand (the rule of
    :meth:`ohil.sim.env.TabletopEnv.release_point`, with the spots standing for the objects)."""
    spots = centre[:, None] + SLOTS.to(centre) * offset  # (N, 4, 2)
    apart = torch.cdist(spots, spots)  # (N, 4, 4)
    from_occupied = torch.where(occupied[:, None, :], apart, torch.full_like(apart, 1e3)).amin(-1)
    from_hand = -torch.linalg.norm(spots - hand[:, None], dim=-1)
    gaps = torch.where(occupied.any(-1, keepdim=True), from_occupied, from_hand)
    return spots[torch.arange(len(spots)), gaps.argmax(-1)]


def crop(images: torch.Tensor, centres: torch.Tensor, half: float, side: int) -> torch.Tensor:
    """(N, C, H, W) images, (N, K, 2) centres in pixels -> (N * K, C, side, side) bilinear
    crops ``2 half`` image pixels square around each centre (zeros outside the image)."""
    n, k, _ = centres.shape
    h, w = images.shape[-2:]
    steps = (torch.arange(side, dtype=images.dtype) + 0.5) * (2 * half / side) - half  # pixel offsets
    u = centres[..., 0, None] + steps  # (N, K, side)
    v = centres[..., 1, None] + steps
    gx = (2 * u / w - 1)[..., None, :].expand(n, k, side, side)
    gy = (2 * v / h - 1)[..., :, None].expand(n, k, side, side)
    grid = torch.stack([gx, gy], -1).reshape(n, k * side, side, 2)  # the K crops stacked, each image read once
    out = F.grid_sample(images, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    return out.reshape(n, -1, k, side, side).transpose(1, 2).reshape(n * k, -1, side, side)


def logit_head(width: int) -> nn.Sequential:
    """The scene heads' MLP: ``width`` features -> 64 -> one logit (goal kind, bin, slots)."""
    return nn.Sequential(nn.Linear(width, 64), nn.ReLU(), nn.Linear(64, 1))


class Perception(nn.Module):
    """(images (N, 3, H, W) in [0, 1], states (N, S), context (N, D) or (D,)) -> estimates."""

    def __init__(self, config: PerceptionConfig):
        super().__init__()
        self.config = c = config
        if not c.camera:
            raise UserError("the perception needs its camera (PerceptionConfig.camera); build it from the data's")
        ch = 3 + c.context_dim + 2
        convs, norms = [], []
        for i in range(c.conv_layers):
            k, s = (5, 2) if i == 0 else (3, 1)
            out = c.filters
            convs.append(nn.Conv2d(ch, out, k, stride=s, padding=k // 2))
            norms.append(nn.GroupNorm(1, out))
            ch = out
        self.convs, self.norms = nn.ModuleList(convs), nn.ModuleList(norms)
        self.heads = nn.Conv2d(c.filters, len(HEATMAPS), 1)
        if c.film:
            self.film = nn.ModuleList(nn.Linear(c.context_dim, 2 * c.filters) for _ in range(c.conv_layers))
            for layer in self.film:  # the identity until trained
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)
        if c.refine:
            ch = 3 + c.context_dim + len(HEATMAPS) + 2
            layers = []
            for _ in range(c.refine_layers):
                layers += [nn.Conv2d(ch, c.filters, 3, padding=1), nn.GroupNorm(1, c.filters), nn.ReLU()]
                ch = c.filters
            layers.append(nn.Conv2d(c.filters, 1, 1))
            self.refiner = nn.Sequential(*layers)
        width = 2 * c.filters + 2 * len(HEATMAPS) + POSITION_DIM + c.state_dim
        self.mlp = nn.Sequential(
            nn.Linear(width, c.hidden),
            nn.ReLU(),
            nn.Linear(c.hidden, c.hidden),
            nn.ReLU(),
            nn.Linear(c.hidden, POSITION_DIM),
        )
        nn.init.zeros_(self.mlp[-1].weight)
        nn.init.zeros_(self.mlp[-1].bias)  # starts as the camera's geometry alone
        if c.displaced_goal:
            # Which kind is a property of the scene (a bin and its marker, or two containers):
            # the head reads the trunk's maps pooled over the image beside the keypoint features.
            self.goal_kind = logit_head(width + 2 * c.filters)
            self.goal_offset = nn.Parameter(torch.zeros(2))  # metres from the receptacle (an Adam step ~ 1 mm)
        if c.release_slots:
            self.bin_head = logit_head(width + 2 * c.filters)
            if c.slot_crop:  # its own names: a trunk-read slot head of an --init does not load into it
                self.slot_look = nn.Sequential(
                    nn.Conv2d(3, SLOT_FILTERS, 3, padding=1), nn.GroupNorm(4, SLOT_FILTERS), nn.ReLU(),
                    nn.Conv2d(SLOT_FILTERS, SLOT_FILTERS, 3, stride=2, padding=1), nn.GroupNorm(4, SLOT_FILTERS),
                    nn.ReLU(),
                    nn.Conv2d(SLOT_FILTERS, SLOT_FILTERS, 3, stride=2, padding=1), nn.ReLU(),
                )  # fmt: skip
                # each crop's maps pooled by mean and max, beside which spot it is
                self.slot_look_head = logit_head(2 * SLOT_FILTERS + len(SLOTS))
            elif c.slot_window:
                self.slot_window_head = logit_head(c.slot_window**2 * c.filters + len(SLOTS))
            else:
                self.slot_head = logit_head(c.filters + len(SLOTS))
        cam = c.camera
        self.register_buffer("cam_pos", torch.tensor(cam["pos"], dtype=torch.float32), persistent=False)
        self.register_buffer("cam_rot", torch.tensor(cam["rot"], dtype=torch.float32), persistent=False)
        h = c.image_size[0]
        focal = h / 2 / torch.tan(torch.deg2rad(torch.tensor(float(cam["fovy"]))) / 2)
        self.register_buffer("focal", focal, persistent=False)

    # ------------------------------------------------------------------ geometry
    def project(self, points: torch.Tensor) -> torch.Tensor:
        """World points (..., 3) -> (u, v) pixels (as :meth:`CameraModel.project`)."""
        h, w = self.config.image_size
        p = (points - self.cam_pos) @ self.cam_rot.T
        depth = -p[..., 2]
        return torch.stack([w / 2 + self.focal * p[..., 0] / depth, h / 2 - self.focal * p[..., 1] / depth], -1)

    def back_project(self, uv: torch.Tensor, z: torch.Tensor) -> torch.Tensor:
        """(u, v) pixels (..., 2) -> world points (..., 3) on the plane at height ``z`` (...)."""
        h, w = self.config.image_size
        ray = torch.stack(
            [(uv[..., 0] - w / 2) / self.focal, -(uv[..., 1] - h / 2) / self.focal, -torch.ones_like(uv[..., 0])], -1
        )
        ray = ray @ self.cam_rot
        t = (z - self.cam_pos[2]) / ray[..., 2]
        return self.cam_pos + t[..., None] * ray

    def trunk(self, images: torch.Tensor, context: torch.Tensor, constants: dict | None = None) -> torch.Tensor:
        """(N, 3, H, W) images and (N, D) contexts -> the trunk's (N, filters, h, w) maps (the
        image, the context as constant channels and two coordinate channels, through the convs),
        the images first area-resized to :attr:`PerceptionConfig.trunk_size`. ``constants``
        (from :meth:`episode_constants` for this context): the first conv reads the image's
        channels alone and adds what the others give, every conv in channels-last memory."""
        if tuple(images.shape[-2:]) != self.config.trunk_size:
            images = area_resize(images, self.config.trunk_size)
        if constants is not None:  # channels-last, as the constants are (the convs are faster so)
            images = channels_last(images)
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms, strict=True)):
            if constants is not None:
                if i == 0:
                    x = F.conv2d(images, constants["trunk_weight"], None, conv.stride, conv.padding)
                    x = x + constants["trunk"]
                else:
                    x = F.conv2d(x, constants["trunk_weights"][i - 1], conv.bias, conv.stride, conv.padding)
                x = run_layers((norm,), x)
            else:
                if i == 0:
                    x = torch.cat([images, self._constant_channels(context, *images.shape[-2:])], 1)
                x = run_layers((conv, norm), x)
            if self.config.film:
                gamma, beta = self.film[i](context)[:, :, None, None].chunk(2, 1)
                x = x * (1 + gamma) + beta
            x = F.relu(x)
        return x

    def _constant_channels(self, context: torch.Tensor, h: int, w: int) -> torch.Tensor:
        """(N, D + 2, h, w): the trunk's input channels after the image's (the context, x, y)."""
        n = len(context)
        xs, ys = _coordinate_grid(h, w)
        return torch.cat([context[:, :, None, None].expand(-1, -1, h, w), xs.expand(n, -1, -1, -1),
                          ys.expand(n, -1, -1, -1)], 1)  # fmt: skip

    def _crop_constant_channels(self, context: torch.Tensor, k: int) -> torch.Tensor:
        """(N * K, D + 3 + 2, s, s): the second look's input channels after the crop's (the
        context, which point, the crop's x and y) for the first K points of N contexts."""
        c = self.config
        n, side = len(context), c.crop_size
        which = torch.eye(len(HEATMAPS), dtype=context.dtype)[:k].repeat(n, 1)  # (N * K, 3)
        ctx = context.repeat_interleave(k, 0)
        xs, ys = _coordinate_grid(side, side)
        coords = torch.cat([xs, ys], 1)
        if not c.refine_coords:
            coords = torch.zeros_like(coords)
        return torch.cat(
            [
                torch.cat([ctx, which], -1)[:, :, None, None].expand(-1, -1, side, side),
                coords.expand(n * k, -1, -1, -1),
            ],
            1,
        )

    def episode_constants(self, context: torch.Tensor) -> dict:
        """What the first convs compute from the channels that stay the same while ``context``
        (N, D) does: the trunk's context and coordinate channels, and the second look's context,
        which-point and crop-coordinate channels, through their first conv's weights, bias
        included. :meth:`forward` with ``constants`` set then convolves only the image's (and the
        crop's) three channels and adds these. For a rollout, whose every frame has the same
        context; the weights are read now, so a change to them needs a new dict."""
        c = self.config
        conv = self.convs[0]
        h, w = c.trunk_size
        last = channels_last
        out = {
            "context": context,
            "trunk_weight": last(conv.weight[:, :3]),
            "trunk": last(F.conv2d(self._constant_channels(context, h, w), conv.weight[:, 3:], conv.bias,
                                   conv.stride, conv.padding)),
            "trunk_weights": [last(later.weight) for later in self.convs[1:]],
        }  # fmt: skip
        if c.refine:
            first = self.refiner[0]
            out["crop_weight"] = last(first.weight[:, :3])
            out["crop"] = last(
                F.conv2d(
                    self._crop_constant_channels(context, c.refine_points),
                    first.weight[:, 3:],
                    first.bias,
                    first.stride,
                    first.padding,
                )
            )
            out["crop_weights"] = [last(m.weight) for m in tuple(self.refiner)[1:] if isinstance(m, nn.Conv2d)]
        return out

    def heatmap_logits(self, images: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """(N, 3, h, w) the first look's heat-map logits alone (they read the image and the
        context, never the robot state)."""
        return self.heads(self.trunk(images, context))

    def plane_heights(self, context: torch.Tensor) -> torch.Tensor:
        """(N, 3) heights of the object, receptacle and goal planes."""
        c = self.config
        n = len(context)
        obj = context[:, c.half_height_index] / 10 if c.half_height_index is not None else torch.full((n,), 0.025)
        rec = torch.full((n,), c.receptacle_z)
        return torch.stack([obj, rec, rec], -1)

    def label_points(self, privileged: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        """(N, 3, 3) the world points the heat maps are trained toward, from the privileged
        state: the object's centre, and the receptacle and goal on the table."""
        z = self.plane_heights(context)
        obj = privileged[:, 0:3]
        rec = torch.cat([privileged[:, 3:5], z[:, 1:2]], -1)
        goal = torch.cat([privileged[:, 5:7], z[:, 2:3]], -1)
        return torch.stack([obj, rec, goal], 1)

    # ------------------------------------------------------------------ passes
    def second_look(
        self,
        images: torch.Tensor,
        context: torch.Tensor,
        centres: torch.Tensor,
        constants: dict | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Crops around ``centres`` (N, K, 2) of the first K heat maps -> their heat-map
        ``logits`` (N, K, s, s) and the expected positions (N, K, 2) in image pixels
        (``constants``: as in :meth:`trunk`, for K = ``refine_points``)."""
        c = self.config
        n, k = centres.shape[:2]
        side = c.crop_size
        crops = crop(images, centres, float(c.refine), side)  # (N * K, 3, s, s)
        if constants is not None and k == c.refine_points:
            first, later = self.refiner[0], iter(constants["crop_weights"])
            crops = channels_last(crops)
            x = F.conv2d(crops, constants["crop_weight"], None, first.stride, first.padding) + constants["crop"]
            for m in tuple(self.refiner)[1:]:
                if type(m) is nn.Conv2d:
                    x = F.conv2d(x, next(later), m.bias, m.stride, m.padding)
                else:
                    x = run_layers((m,), x)
            logits = x
        else:
            logits = run_layers(self.refiner, torch.cat([crops, self._crop_constant_channels(context, k)], 1))
        logits = logits.reshape(n, k, side, side)
        local = soft_argmax_pixels(logits, (2 * c.refine, 2 * c.refine))  # pixels from the crop's corner
        return logits, centres - c.refine + local

    def forward(
        self,
        images: torch.Tensor,
        states: torch.Tensor,
        context: torch.Tensor,
        jitter: torch.Tensor | None = None,
        displaced: torch.Tensor | None = None,
        track: torch.Tensor | None = None,
        track_sd: float = 0.0,
        scene: bool = True,
        look_at: torch.Tensor | None = None,
        look_within: float = 0.0,
        constants: dict | None = None,
        receptacle_at: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """``logits`` (N, 3, h, w) of the heat maps, their ``uv`` (N, 3, 2), and ``estimate``
        (N, 8): object xyz, receptacle xy, goal xy and the push flag. With a second look, also
        its ``crop_logits`` (N, K, s, s), ``crop_centres`` and refined ``crop_uv`` (N, K, 2) of
        the first K = ``refine_points`` maps; ``jitter`` (N, 3, 2), in pixels, moves the crop
        centres (training). With ``displaced_goal``, also ``goal_kind_logit`` (N,) (> 0: the
        goal is a displacement of the receptacle); ``displaced`` (N,) bool, the true kind
        (training), chooses the goal in its place. ``track`` (N, K, 2): where the second look
        found its points a frame ago (image pixels); the crops are then centred on the peak
        of each first map times a Gaussian prior of ``track_sd`` pixels around them
        (:func:`track_prior`), so that an alike object elsewhere does not take the crop from
        the one being followed (a rollout's memory; see :mod:`ohil.learners.perception`).
        ``scene=False`` skips the scene heads (the goal kind, the bin and its spots): the
        columns of :meth:`scene_columns` are then the positions' own, for a caller that holds
        them from an earlier frame; every other column is unchanged. ``look_at`` (N, K, 2): the
        second look's crops centre on a peak within ``look_within`` image pixels of these points
        (NaN: anywhere; :func:`ohil.models.verifier.window_mask`), where a rollout's verifier
        found the receptacle. ``constants``: a rollout's dict, empty on its first frame, which
        this call fills with :meth:`episode_constants` (again if the context changed) and later
        calls read, so that the first convs see only the image's channels. ``receptacle_at``
        (N, 2): the receptacle's table position, in metres, in place of the estimated one before
        the scene heads read it (where a rollout's receptacle locator found it; NaN rows keep
        theirs)."""
        c = self.config
        n, _, h, w = images.shape
        if (h, w) != c.image_size:
            raise UserError(f"images are {h}x{w} but this perception was built for {c.image_size[0]}x{c.image_size[1]}")
        if context.dim() == 1:
            context = context.expand(n, -1)
        if constants is not None:
            refresh_constants(constants, context, self.episode_constants)
        x = self.trunk(images, context, constants)
        logits = self.heads(x)
        if c.window:
            uv = local_soft_argmax_pixels(logits, c.image_size, c.window)
        else:
            uv = soft_argmax_pixels(logits, c.image_size)
        out = {"logits": logits, "uv": uv}
        point = uv
        if c.refine:
            # Centred on each map's peak (a map split between two objects has its mean between
            # them), not differentiated through: the first look learns from its own loss.
            k = c.refine_points
            first = logits[:, :k].detach()
            if track is not None and track_sd > 0:
                first = track_prior(first, c.image_size, track, track_sd)
            if look_at is not None:
                from ohil.models.verifier import window_mask

                first = window_mask(first, c.image_size, look_at, look_within)
            centres = local_soft_argmax_pixels(first, c.image_size, 2)
            if jitter is not None:
                centres = centres + jitter[:, :k]
            out["crop_centres"] = centres
            out["crop_logits"], out["crop_uv"] = self.second_look(images, context, centres, constants)
            point = torch.cat([out["crop_uv"], uv[:, k:]], 1)
        plane = self.back_project(point, self.plane_heights(context))  # (N, 3, 3)
        geometric = torch.cat([plane[:, 0], plane[:, 1, :2], plane[:, 2, :2]], -1)  # (N, 7)
        keypoints = soft_argmax_pixels(x, c.image_size).flatten(1) / max(c.image_size)
        features = torch.cat([keypoints, point.flatten(1) / max(c.image_size), geometric * DM, states], -1)
        inputs = features
        if not c.correction_keypoints:
            inputs = torch.cat([torch.zeros_like(keypoints), features[:, keypoints.shape[1] :]], -1)
        positions = geometric + run_layers(self.mlp, inputs) / DM
        if receptacle_at is not None:
            given = torch.where(torch.isnan(receptacle_at), positions[:, 3:5], receptacle_at.to(positions))
            positions = torch.cat([positions[:, :3], given, positions[:, 5:]], -1)
        push = context[:, c.push_index : c.push_index + 1] if c.push_index is not None else torch.zeros(n, 1)
        scene_goal = c.displaced_goal and scene
        scene_release = c.release_slots and scene
        if scene_goal or scene_release:  # what the scene-kind heads read
            pooled = torch.cat([features, x.mean((2, 3)), x.amax((2, 3))], -1).detach()
        if scene_goal:
            logit = self.goal_kind(pooled).squeeze(-1)
            out["goal_kind_logit"] = logit
            gate = torch.sigmoid(logit) if displaced is None else displaced.to(logit.dtype)
            gate = (gate * push[:, 0])[:, None]  # a pick's goal is its receptacle, as the map gives it
            moved = positions[:, 3:5] + self.goal_offset
            positions = torch.cat([positions[:, :5], gate * moved + (1 - gate) * positions[:, 5:7]], -1)
        # The privileged layout holds no object on a push (zeros): a controller trained on it
        # must see the same, not whatever the object map found.
        positions = torch.cat([positions[:, :3] * (1 - push), positions[:, 3:]], -1)
        if scene_release:
            out["centre"] = positions
            out["bin_logit"] = self.bin_head(pooled).squeeze(-1)
            out["slot_logits"] = self.slot_logits(x, positions[:, 3:5].detach(), context, images)
            spot = release_rule(positions[:, 3:5], out["slot_logits"] > 0, states[:, :2], c.release_slots)
            bin_pick = ((out["bin_logit"] > 0).to(push.dtype) * (1 - push[:, 0]))[:, None]
            release = bin_pick * spot + (1 - bin_pick) * positions[:, 3:5]  # a push keeps its receptacle
            positions = torch.cat([positions[:, :3], release, (1 - push) * release + push * positions[:, 5:7]], -1)
        out["estimate"] = torch.cat([positions, push], -1)
        return out

    def scene_columns(self, push: bool) -> slice | None:
        """The estimate's columns the scene heads change, for a push or a pick (None: none):
        a push's goal with ``displaced_goal``, a pick's receptacle and goal (its release
        point) with ``release_slots``."""
        if push:
            return slice(5, 7) if self.config.displaced_goal else None
        return slice(3, 7) if self.config.release_slots else None

    def slot_logits(
        self, x: torch.Tensor, centre: torch.Tensor, context: torch.Tensor, images: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(N, 4) whether each quadrant spot of a bin centred at ``centre`` (N, 2) holds an object
        (> 0): the slot head on :meth:`slot_features`."""
        return self.slot_head_layers()(self.slot_features(x, centre, context, images))[..., 0]

    def slot_head_layers(self) -> nn.Module:
        """The slot head that reads :meth:`slot_features` (the slot look's, the window's or the
        one-sample head)."""
        c = self.config
        return self.slot_look_head if c.slot_crop else self.slot_window_head if c.slot_window else self.slot_head

    def slot_features(
        self, x: torch.Tensor, centre: torch.Tensor, context: torch.Tensor, images: torch.Tensor | None = None
    ) -> torch.Tensor:
        """(N, 4, F) what the slot head reads of each spot of a bin centred at ``centre``: the
        trunk's maps ``x`` sampled where the spot projects, or with ``slot_crop`` the slot look's
        features of the ``images``' crop around where an object standing there would show its
        middle (:data:`SLOT_LOOK_Z`), or with ``slot_window`` a window of the detached maps
        there; beside them, which spot it is (one-hot)."""
        c = self.config
        spots = centre[:, None] + SLOTS.to(centre) * c.release_slots
        z = self.plane_heights(context)[:, 1:2, None].expand(-1, len(SLOTS), 1)
        if c.slot_crop or c.slot_window:
            z = z + SLOT_LOOK_Z
        uv = self.project(torch.cat([spots, z], -1))  # image pixels
        n = len(x)
        if c.slot_crop:
            crops = crop(images, uv, float(c.slot_crop), 2 * c.slot_crop)  # (N * 4, 3, s, s)
            maps = run_layers(self.slot_look, crops)
            feats = torch.cat([maps.mean((2, 3)), maps.amax((2, 3))], -1).reshape(n, len(SLOTS), -1)
        else:
            h, w = c.image_size
            k = c.slot_window or 1
            cell = torch.tensor([w / x.shape[-1], h / x.shape[-2]], dtype=uv.dtype)  # image pixels a trunk cell
            steps = torch.arange(k, dtype=uv.dtype) - (k - 1) / 2
            offsets = torch.stack(torch.meshgrid(steps, steps, indexing="xy"), -1).reshape(-1, 2) * cell  # (k*k, 2)
            points = uv[:, :, None] + offsets  # (N, 4, k*k, 2)
            grid = torch.stack([points[..., 0] / w * 2 - 1, points[..., 1] / h * 2 - 1], -1)
            maps = x.detach() if c.slot_window else x
            feats = F.grid_sample(maps, grid, align_corners=False)  # (N, C, 4, k*k)
            feats = feats.permute(0, 2, 3, 1).reshape(n, len(SLOTS), -1)  # (N, 4, k*k*C)
        which = torch.eye(len(SLOTS), dtype=x.dtype).expand(n, -1, -1)
        return torch.cat([feats, which], -1)

    def loss(
        self,
        images,
        states,
        context,
        privileged,
        heatmap_weight: float = 1.0,
        jitter: torch.Tensor | None = None,
        displaced: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """Heat-map cross-entropy (object maps on picks only; goal maps on pushes only, where
        the goal differs from the receptacle) plus the position MSE in decimetres (and, with
        ``displaced_goal``, the goal-kind cross-entropy on push frames against ``displaced``)."""
        out = self(images, states, context, jitter, displaced)
        return self.loss_of(out, context, privileged, heatmap_weight, displaced=displaced)

    def loss_of(
        self,
        out: dict[str, torch.Tensor],
        context,
        privileged,
        heatmap_weight: float = 1.0,
        goal_mask: torch.Tensor | None = None,
        displaced: torch.Tensor | None = None,
        point_weight: float = 0.0,
        position_loss: str = "mse",
        centre: torch.Tensor | None = None,
        occupied: torch.Tensor | None = None,
        bin_pick: torch.Tensor | None = None,
        slot_mask: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, dict[str, float]]:
        """:meth:`loss` of a forward pass's output ``out`` (so that a caller can reuse it).
        ``goal_mask`` (N,) bool: the frames whose goal is trained (its heat map and its
        position); None: every frame's. ``displaced`` (N,) bool: whose goal is a displacement
        of the receptacle; with ``displaced_goal`` it trains the goal-kind head (the trainer
        always passes it; without it, as when a frozen body scores a context, the head's
        cross-entropy is left out). ``point_weight``: weight of the second look's point loss, the
        smooth-L1 distance in image pixels between each crop's expected position and its true
        point (as DSNT, Nibali et al. 2018). The cross-entropy alone leaves the expectation of a
        broad crop map pulled toward the crop's centre, so that the second look hardly moves the
        first look's estimate. ``position_loss``: ``mse`` (squared error in decimetres) or ``l1``
        (absolute error in decimetres: small errors, as on the frames where the object stands on
        the table, weigh as much as the carry's large ones). With ``release_slots``: ``centre``
        (N, 4) the receptacle's centre and a pick's goal (``privileged`` then holds the release
        point, which the positions are not trained on), ``occupied`` (N, 4) the spots that hold
        an object, ``bin_pick`` (N,) whether the pick's receptacle is the bin and ``slot_mask``
        (N,) the frames whose spots are trained (a bin pick before its grasp); the bin and slot
        heads' cross-entropies join the loss."""
        c = self.config
        if context.dim() == 1:
            context = context.expand(len(privileged), -1)
        estimate = out["estimate"]
        if c.release_slots and centre is not None:  # the receptacle's map and position train on its centre
            estimate = out["centre"]
            privileged = torch.cat([privileged[:, :3], centre, privileged[:, 7:]], -1)
        push = privileged[:, 7] > 0.5
        goal = push if goal_mask is None else push & goal_mask
        mask = torch.stack([~push, torch.ones_like(push), goal], 1).float()  # (N, 3)
        true_uv = self.project(self.label_points(privileged, context))
        targets = heatmap_targets(true_uv, c.image_size, c.map_size, c.sigma)
        ce = heatmap_cross_entropy(out["logits"], targets)
        ce = (ce * mask).sum() / mask.sum()
        parts = {}
        if c.refine:
            # The same points in crop pixels; a point outside its crop teaches nothing there.
            k = c.refine_points
            local = true_uv[:, :k] - (out["crop_centres"] - c.refine)
            inside = ((local > 0) & (local < 2 * c.refine)).all(-1).float() * mask[:, :k]
            side = c.crop_size
            crop_targets = heatmap_targets(local, (2 * c.refine,) * 2, (side, side), c.sigma)
            crop_ce = heatmap_cross_entropy(out["crop_logits"], crop_targets)
            crop_ce = (crop_ce * inside).sum() / inside.sum().clamp_min(1.0)
            ce = ce + crop_ce
            parts["crop_ce"] = float(crop_ce.detach())
            px = F.smooth_l1_loss(out["crop_uv"], true_uv[:, :k], reduction="none").sum(-1)
            px = (px * inside).sum() / inside.sum().clamp_min(1.0)
            parts["crop_point_px"] = float(px.detach())
            parts["crop_inside"] = float(inside.sum() / mask[:, :k].sum().clamp_min(1.0))
        goal_coords = torch.ones(len(mask), 1) if goal_mask is None else goal_mask.float()[:, None]
        coord_mask = torch.cat([mask[:, :1].expand(-1, 3), torch.ones(len(mask), 2), goal_coords.expand(-1, 2)], 1)
        err = (estimate[:, :POSITION_DIM] - privileged[:, :POSITION_DIM]) * DM
        if position_loss not in POSITION_LOSSES:
            raise UserError(f"unknown position loss {position_loss!r}; choose from {POSITION_LOSSES}")
        err = err**2 if position_loss == "mse" else err.abs()
        mse = (err * coord_mask).sum() / coord_mask.sum()
        total = heatmap_weight * ce + mse
        if c.refine and point_weight:
            total = total + point_weight * px
        if c.displaced_goal and displaced is not None:  # a frozen body is scored without its head's labels
            logit = out["goal_kind_logit"]
            kind = F.binary_cross_entropy_with_logits(logit, displaced.to(logit.dtype), reduction="none")
            kind = (kind * push).sum() / push.sum().clamp_min(1)
            total = total + kind
            parts["goal_kind_ce"] = float(kind.detach())
        if c.release_slots and occupied is not None:
            picks = (~push).float()
            bin_ce = F.binary_cross_entropy_with_logits(out["bin_logit"], bin_pick.float(), reduction="none")
            bin_ce = (bin_ce * picks).sum() / picks.sum().clamp_min(1)
            slot_ce = F.binary_cross_entropy_with_logits(out["slot_logits"], occupied.float(), reduction="none")
            trained = slot_mask.float()[:, None]
            slot_ce = (slot_ce * trained).sum() / (trained.sum() * len(SLOTS)).clamp_min(1)
            total = total + bin_ce + slot_ce
            parts["bin_ce"], parts["slot_ce"] = float(bin_ce.detach()), float(slot_ce.detach())
        return total, {
            "heatmap_ce": float(ce.detach()),
            "position_mse_dm": float(mse.detach()),
            **parts,
        }

"""The DAML visuomotor policy and the learned adaptation loss L_psi.

Policy (the paper's simulated network, numbers from the authors' code): 4 conv layers of
24 5x5 filters with stride 2 (configurable), layer norm and ReLU; a spatial soft-argmax turns each of the
24 feature maps into an expected (x, y) image position; the 48 feature points are joined
with the robot state and a learned bias-transformation vector and go through 3 fully
connected layers of 200 units. Heads: the action and, as an auxiliary output, the
end-effector pose (xyz + gripper opening). Bias transformation also appends learned
constant channels to the image. Two-head: the adaptation (inner) pass reads its own final
action and pose heads.

All forward passes are written so that :func:`torch.func.functional_call` can run them
with any parameter dict: nothing is stored on the module during a pass, and there is no
BatchNorm.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from ohil.errors import UserError


@dataclass
class PolicyConfig:
    """Architecture of the DAML policy."""

    image_size: tuple[int, int] = (64, 64)
    """Input (height, width)."""
    action_dim: int = 4
    """Action size (read from the data)."""
    state_dim: int = 4
    """Robot-state size (read from the data)."""
    pose_dim: int = 4
    """Auxiliary pose output: end-effector xyz + gripper opening."""
    filters: int = 24
    conv_layers: int = 4
    kernel: int = 5
    hidden: int = 200
    fc_layers: int = 3
    bias_transform: int = 20
    """Size of the learned vector appended to the fully connected input."""
    bias_channels: int = 2
    """Learned constant channels appended to the image."""
    context_dim: int = 0
    """Size of a conditioning vector that enters at the input: a linear map of it is added to
    the learned constant channels, before the first conv (0: none, the paper's policy). The
    task-conditioned rung feeds a descriptor of the target's appearance here."""
    context_entry: str = "input"
    """Where the context enters: ``input`` (a linear map of it added to the learned constant
    image channels, before the first conv) or ``film`` (a per-channel scale and shift of the
    first conv layer's normalised feature map, FiLM: Perez et al. 2018)."""
    context_param: bool = False
    """Hold the context as a parameter of its own (``context``), used when no context is
    passed: what DAML's inner step adapts with ``adapt="context"`` (CAVIA's context vector)."""
    strides: tuple[int, ...] | None = None
    """Stride of each conv layer; None: 2 for every layer (the paper's). At 64x64 four
    stride-2 layers leave 4x4 feature maps for the soft-argmax; (2, 2, 1, 1) keeps 16x16."""
    action_bins: int = 0
    """0: continuous actions (MSE); > 0: each dimension discretised into this many bins."""
    action_scale: tuple[float, ...] | None = None
    """Per-dimension scale that divides behaviour-cloning errors (the training data's
    action standard deviations: every dimension then weighs the same in the MSE); None:
    the raw MSE (the paper's). Continuous actions only."""

    def __post_init__(self) -> None:
        self.image_size = tuple(int(s) for s in self.image_size)
        if self.strides is None:
            self.strides = (2,) * self.conv_layers
        self.strides = tuple(int(s) for s in self.strides)
        if len(self.strides) != self.conv_layers or min(self.strides) < 1:
            raise UserError(
                f"strides must give one positive stride per conv layer ({self.conv_layers}), got {self.strides}"
            )
        if self.context_entry not in ("input", "film"):
            raise UserError(f"unknown context_entry {self.context_entry!r}; choose input or film")
        if self.context_param and not self.context_dim:
            raise UserError("context_param needs context_dim > 0")
        if self.context_dim < 0 or (self.context_dim and self.bias_channels < 1):
            raise UserError("context_dim must be non-negative and needs bias_channels >= 1 to enter through")
        if min(self.action_dim, self.state_dim, self.filters, self.conv_layers, self.hidden, self.fc_layers) < 1:
            raise UserError("policy sizes must be positive")
        if self.action_bins == 1 or self.action_bins < 0:
            raise UserError("action_bins must be 0 (continuous) or at least 2")
        if self.action_scale is not None:
            self.action_scale = tuple(float(s) for s in self.action_scale)
            if len(self.action_scale) != self.action_dim or min(self.action_scale) <= 0:
                raise UserError(
                    f"action_scale must give one positive scale per action dimension ({self.action_dim}), "
                    f"got {self.action_scale}"
                )
            if self.action_bins:
                raise UserError("action_scale applies to continuous actions; binned actions use cross-entropy")


def spatial_soft_argmax(features: torch.Tensor) -> torch.Tensor:
    """(N, C, H, W) -> (N, 2C): expected x and y in [-1, 1] of each channel's softmax."""
    n, c, h, w = features.shape
    probs = F.softmax(features.flatten(2), dim=-1).reshape(n, c, h, w)
    xs = torch.linspace(-1.0, 1.0, w, device=features.device, dtype=features.dtype)
    ys = torch.linspace(-1.0, 1.0, h, device=features.device, dtype=features.dtype)
    x = (probs.sum(2) * xs).sum(-1)
    y = (probs.sum(3) * ys).sum(-1)
    return torch.cat([x, y], dim=1)


def conv_layers(c: PolicyConfig, in_channels: int) -> tuple[nn.ModuleList, nn.ModuleList]:
    """The policy's conv stack (one conv and one layer norm per stride), shared with the
    LSTM learner's demo encoder: ``kernel`` x ``kernel`` convs of ``filters``, GroupNorm(1)."""
    convs, norms, ch = [], [], in_channels
    for stride in c.strides:
        convs.append(nn.Conv2d(ch, c.filters, c.kernel, stride=stride, padding=c.kernel // 2))
        norms.append(nn.GroupNorm(1, c.filters))  # layer norm over (C, H, W)
        ch = c.filters
    return nn.ModuleList(convs), nn.ModuleList(norms)


@torch.no_grad()
def act_with(policy: DAMLPolicy, params: dict, image: torch.Tensor, state: torch.Tensor) -> torch.Tensor:
    """Actions (N, A) in [-1, 1] of ``policy`` under ``params`` for images (N, 3, H, W) and states (N, S)."""
    from torch.func import functional_call

    out, _ = functional_call(policy, params, (image, state))
    return policy.actions(out).clamp(-1.0, 1.0)


class DAMLPolicy(nn.Module):
    """pi_theta(o_t, s_t) -> action; ``hidden`` gives the last hidden layer for L_psi."""

    kind = "daml-policy"

    def __init__(self, config: PolicyConfig | None = None):
        super().__init__()
        self.config = c = config or PolicyConfig()
        self.image_bias = nn.Parameter(torch.zeros(c.bias_channels, 1, 1))
        if c.context_dim and c.context_entry == "input":
            self.context_in = nn.Linear(c.context_dim, c.bias_channels)
        if c.context_dim and c.context_entry == "film":
            self.context_film = nn.Linear(c.context_dim, 2 * c.filters)
            nn.init.zeros_(self.context_film.weight)  # starts as the identity: scale 1, shift 0
            nn.init.zeros_(self.context_film.bias)
        if c.context_param:
            self.context = nn.Parameter(torch.zeros(c.context_dim))
        self.convs, self.norms = conv_layers(c, 3 + c.bias_channels)
        self.fc_bias = nn.Parameter(torch.zeros(c.bias_transform))
        fcs, width = [], 2 * c.filters + c.state_dim + c.bias_transform
        for _ in range(c.fc_layers):
            fcs.append(nn.Linear(width, c.hidden))
            width = c.hidden
        self.fcs = nn.ModuleList(fcs)
        out = c.action_dim * (c.action_bins or 1)
        self.action_head = nn.Linear(c.hidden, out)
        self.pose_head = nn.Linear(c.hidden, c.pose_dim)
        # Two-head: the adaptation pass has final layers of its own.
        self.inner_action_head = nn.Linear(c.hidden, out)
        self.inner_pose_head = nn.Linear(c.hidden, c.pose_dim)

    def hidden(
        self, images: torch.Tensor, states: torch.Tensor | None, context: torch.Tensor | None = None
    ) -> torch.Tensor:
        """Last hidden layer (N, hidden) for float images (N, 3, H, W) and states (N, S).

        ``states=None`` (a video-only demonstration) feeds zeros in their place. ``context``
        ((N, context_dim) or (context_dim,)) is required when ``context_dim > 0``.
        """
        n, _, h, w = images.shape
        if (h, w) != self.config.image_size:
            raise UserError(f"images are {h}x{w} but the policy was built for {self.config.image_size}")
        channels = self.image_bias[None, :, 0, 0].expand(n, -1)
        film = None
        if self.config.context_dim:
            if context is None and self.config.context_param:
                context = self.context
            if context is None:
                raise UserError("this policy is conditioned: pass its context vector")
            if self.config.context_entry == "input":
                channels = channels + self.context_in(context.expand(n, -1))
            else:
                film = self.context_film(context.expand(n, -1))[:, :, None, None]
        x = torch.cat([images, channels[:, :, None, None].expand(-1, -1, h, w)], dim=1)
        for i, (conv, norm) in enumerate(zip(self.convs, self.norms, strict=True)):
            x = norm(conv(x))
            if i == 0 and film is not None:
                scale, shift = film.chunk(2, dim=1)
                x = x * (1 + scale) + shift
            x = F.relu(x)
        points = spatial_soft_argmax(x)
        if states is None:
            states = images.new_zeros(n, self.config.state_dim)
        z = torch.cat([points, states, self.fc_bias.expand(n, -1)], dim=1)
        for fc in self.fcs:
            z = F.relu(fc(z))
        return z

    def forward(
        self,
        images: torch.Tensor,
        states: torch.Tensor | None,
        inner: bool = False,
        context: torch.Tensor | None = None,
    ):
        """The normal pass: (action output, pose output), the action output (N, A) or
        (N, A * bins) logits. With ``inner=True``, the adaptation pass: (hidden, inner action
        output, inner pose output) from the inner heads."""
        z = self.hidden(images, states, context)
        if inner:
            return z, self.inner_action_head(z), self.inner_pose_head(z)
        return self.action_head(z), self.pose_head(z)

    def actions(self, action_output: torch.Tensor) -> torch.Tensor:
        """Continuous actions in [-1, 1] from the action output (bin centres if discretised)."""
        bins = self.config.action_bins
        if not bins:
            return action_output
        logits = action_output.reshape(*action_output.shape[:-1], self.config.action_dim, bins)
        centres = torch.linspace(-1.0, 1.0, bins, device=logits.device, dtype=logits.dtype)
        return centres[logits.argmax(-1)]


@dataclass
class AdaptationLossConfig:
    """The learned adaptation objective L_psi."""

    kind: str = "linear"
    """``linear`` (the paper's sim choice), ``temporal`` (3 temporal conv layers) or ``bc``
    (behaviour cloning on the demo's own actions: robot demos only)."""
    temporal_filters: int = 32
    temporal_width: int = 10
    temporal_layers: int = 3

    def __post_init__(self) -> None:
        if self.kind not in ("linear", "temporal", "bc"):
            raise UserError(f"unknown adaptation loss {self.kind!r}; choose linear, temporal or bc")


class AdaptationLoss(nn.Module):
    """L_psi from the inner pass alone: the demo's frames, no actions, state or body pose."""

    kind = "daml-adaptation-loss"

    def __init__(self, config: AdaptationLossConfig, policy: PolicyConfig):
        super().__init__()
        self.config = config
        outputs = policy.action_dim * (policy.action_bins or 1) + policy.pose_dim
        if config.kind == "linear":
            # A per-timestep linear head over the inner action and pose outputs.
            self.head = nn.Linear(outputs, outputs)
        elif config.kind == "temporal":
            layers, ch = [], policy.hidden + outputs
            for i in range(config.temporal_layers):
                last = i == config.temporal_layers - 1
                layers.append(
                    nn.Conv1d(ch, outputs if last else config.temporal_filters, config.temporal_width, padding="same")
                )
                ch = config.temporal_filters
            self.temporal = nn.ModuleList(layers)

    def forward(self, hidden: torch.Tensor, inner_action: torch.Tensor, inner_pose: torch.Tensor) -> torch.Tensor:
        """Scalar loss for one demo: inputs are (T, ...) per frame of the demo."""
        outputs = torch.cat([inner_action, inner_pose], dim=-1)
        if self.config.kind == "linear":
            return self.head(outputs).pow(2).mean()
        x = torch.cat([hidden, outputs], dim=-1).T.unsqueeze(0)  # (1, C, T)
        for i, conv in enumerate(self.temporal):
            x = conv(x)
            if i < len(self.temporal) - 1:
                x = F.relu(x)
        return x.pow(2).mean()

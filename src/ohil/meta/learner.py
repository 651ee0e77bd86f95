"""The meta-learner module: theta (the policy) and psi (the adaptation loss) together.

Its ``forward`` is the meta-objective, so DistributedDataParallel can wrap it; its
``adapt_to`` is what evaluation calls once per demonstration (then the adapted weights
are cached and every control step is a plain forward pass).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from ohil.config import POSE_TARGETS
from ohil.errors import UserError
from ohil.meta.adapt import AdaptConfig, Demo, Params, adapt, meta_objective
from ohil.models.policy import AdaptationLoss, AdaptationLossConfig, DAMLPolicy, PolicyConfig, act_with


@dataclass
class MetaLearnerConfig:
    """Everything that defines a DAML meta-learner."""

    policy: PolicyConfig = field(default_factory=PolicyConfig)
    adaptation_loss: AdaptationLossConfig = field(default_factory=AdaptationLossConfig)
    adapt: AdaptConfig = field(default_factory=AdaptConfig)
    pose_weight: float = 0.1
    """Weight of the auxiliary pose loss in the meta-objective."""
    pose_target: str = "final"
    """What the auxiliary pose head predicts: ``final`` (the pose at the primitive's end, the
    paper's) or ``subgoal`` (the pose at the next grasp or release, then at the end)."""

    def __post_init__(self) -> None:
        if self.pose_target not in POSE_TARGETS:
            raise UserError(f"unknown pose_target {self.pose_target!r}; choose from {POSE_TARGETS}")


class MetaLearner(nn.Module):
    kind = "daml"
    reads = frozenset()  # the demonstration and the robot's own observations only

    def __init__(self, config: MetaLearnerConfig):
        super().__init__()
        self.config = config
        self.policy = DAMLPolicy(config.policy)
        self.adaptation_loss = AdaptationLoss(config.adaptation_loss, config.policy)
        if config.adapt.learn_alpha:
            # One log step size per policy tensor ("." is not allowed in a ParameterDict key).
            start = math.log(config.adapt.alpha)
            self.log_alpha = nn.ParameterDict(
                {_key(k): nn.Parameter(torch.tensor(start)) for k, _ in self.policy.named_parameters()}
            )

    @property
    def needs_actions(self) -> bool:
        """Whether adaptation reads the demo's actions (the ``bc`` inner loss: robot demos only)."""
        return self.config.adaptation_loss.kind == "bc"

    def params(self) -> tuple[Params, Params]:
        return dict(self.policy.named_parameters()), dict(self.adaptation_loss.named_parameters())

    def step_sizes(self) -> dict[str, torch.Tensor] | None:
        """The learned per-tensor step sizes by policy parameter name (None: ``alpha`` for all)."""
        if not self.config.adapt.learn_alpha:
            return None
        return {k: self.log_alpha[_key(k)].exp() for k, _ in self.policy.named_parameters()}

    def forward(self, tasks: list[tuple[Demo, Demo]]):
        theta, psi = self.params()
        c = self.config
        return meta_objective(
            self.policy,
            self.adaptation_loss,
            theta,
            psi,
            tasks,
            c.adapt,
            c.pose_weight,
            c.pose_target,
            self.step_sizes(),
        )

    @property
    def image_size(self) -> tuple[int, int]:
        return self.config.policy.image_size

    def unadapted(self) -> Params:
        return dict(self.policy.named_parameters())

    def adapt_to(self, demo: Demo, task=None) -> Params:
        """Adapted policy parameters for one demonstration (detached: ready to cache)."""
        theta, psi = self.params()
        with torch.enable_grad():
            adapted = adapt(self.policy, self.adaptation_loss, theta, psi, demo, self.config.adapt, self.step_sizes())
        return {k: v.detach() for k, v in adapted.items()}

    def act(self, params: Params, image: torch.Tensor, state: torch.Tensor, privileged=None) -> torch.Tensor:
        """Actions (N, A) in [-1, 1] for images (N, 3, H, W) and states (N, S) under ``params``."""
        return act_with(self.policy, params, image, state)


def _key(name: str) -> str:
    return name.replace(".", "__")

"""The paper's LSTM baseline: a recurrent meta-learner in the manner of Duan et al. (2017).

Instead of a gradient step, an LSTM reads the demonstration's video (a conv encoder with
spatial soft-argmax per frame, as the policy's) and its last state becomes a task
embedding. The policy is DAML's network with the embedding in place of the learned
bias-transformation vector (``fc_bias``), so both learners share the architecture, the
meta-batches, the BC meta-objective and the evaluation harness: ``adapt_to`` returns the
policy's parameters with ``fc_bias`` set to the embedding.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn
from torch.nn import functional as F

from ohil.meta.adapt import Demo, Params, outer_loss
from ohil.models.policy import DAMLPolicy, PolicyConfig, act_with, conv_layers, spatial_soft_argmax


@dataclass
class LSTMLearnerConfig:
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    hidden: int = 128
    """LSTM width."""
    pose_weight: float = 0.1
    """Weight of the auxiliary pose loss (as DAML's)."""
    pose_target: str = "final"
    """What the pose head predicts (as DAML's): final or subgoal."""


class LSTMLearner(nn.Module):
    kind = "lstm"
    needs_actions = False  # reads the demo's frames only, from either embodiment
    reads = frozenset()

    def __init__(self, config: LSTMLearnerConfig):
        super().__init__()
        self.config = config
        c = config.policy
        self.policy = DAMLPolicy(c)
        self.convs, self.norms = conv_layers(c, 3)
        self.lstm = nn.LSTM(2 * c.filters, config.hidden, batch_first=True)
        self.embed = nn.Linear(config.hidden, c.bias_transform)

    def embedding(self, demo: Demo) -> torch.Tensor:
        """The task embedding (bias_transform,) of one demonstration's frames (T, 3, H, W)."""
        x = demo.images
        for conv, norm in zip(self.convs, self.norms, strict=True):
            x = F.relu(norm(conv(x)))
        _, (h, _) = self.lstm(spatial_soft_argmax(x)[None])
        return self.embed(h[-1, 0])

    def conditioned(self, demo: Demo) -> Params:
        params = dict(self.policy.named_parameters())
        params["fc_bias"] = self.embedding(demo)
        return params

    def forward(self, tasks: list[tuple[Demo, Demo]]):
        """Mean BC (+ pose) loss on each outer robot demo, conditioned on the inner demo."""
        total, bc_sum = 0.0, 0.0
        for inner, outer in tasks:
            bc, pose = outer_loss(
                self.policy, self.conditioned(inner), outer, self.config.pose_weight, self.config.pose_target
            )
            total = total + bc + pose
            bc_sum += float(bc.detach())
        return total / len(tasks), {"bc_post_adaptation": bc_sum / len(tasks)}

    @property
    def image_size(self) -> tuple[int, int]:
        return self.config.policy.image_size

    def adapt_to(self, demo: Demo, task=None) -> Params:
        with torch.no_grad():
            return {k: v.detach() for k, v in self.conditioned(demo).items()}

    def unadapted(self) -> Params:
        return dict(self.policy.named_parameters())

    def act(self, params: Params, image: torch.Tensor, state: torch.Tensor, privileged=None) -> torch.Tensor:
        return act_with(self.policy, params, image, state)

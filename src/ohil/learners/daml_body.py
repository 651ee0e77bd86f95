"""DAML on the perceive-then-act body (``daml-perception``): the paper's inner step, on the context.

The body (perception and controller: the conditioned rung's checkpoint) is told nothing; what
it needs from a demonstration is the context the told rung is handed. DAML learns an initial
context ``context0`` and adapts it with ``steps`` gradient steps on the demonstration, each of
a learned size per context entry (the gradient clipped elementwise to ``[-clip, clip]``):

- a **robot demo** (actions and states): behaviour cloning, the controller's actions on the
  perception's estimates against the demo's own actions (per dimension divided by the
  controller's action scale);
- a **demonstrator video** (frames only): the paper's learned loss L_psi, a linear map of the
  perception's outputs on each frame (the heat maps' image positions and the estimated
  positions), squared and averaged. The frames carry no robot state: the perception is given
  zeros for it.

Meta-training (``ohil train encoder --learner daml``) scores the adapted context on another
robot demo of the same subtask through the perception's loss; the gradient goes through the
inner step (second order unless ``--first-order``). The inner gradient runs through the whole
perception on the demo's frames; the context is 17 numbers, so the step itself is cheap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import torch
from torch import nn

from ohil.errors import UserError
from ohil.learners import Params, register
from ohil.learners.perception import OneShotOnBody, PerceiveActConfig
from ohil.models.perception import DM, HEATMAPS, POSITION_DIM


@dataclass
class DAMLBodyConfig:
    """The body and DAML's inner step on its context."""

    body: PerceiveActConfig = field(default_factory=PerceiveActConfig)
    demo_frames: int = 4
    """Frames of the demo the inner step reads, evenly spaced from first to last."""
    steps: int = 1
    """Inner gradient steps."""
    alpha: float = 0.1
    """Initial inner step size (each context entry learns its own)."""
    clip: float = 10.0
    """Elementwise clip of the inner gradient."""

    def __post_init__(self) -> None:
        if isinstance(self.body, dict):
            self.body = PerceiveActConfig(**self.body)
        if self.demo_frames < 2 or self.steps < 1 or self.alpha <= 0 or self.clip <= 0:
            raise UserError("daml-perception needs demo_frames >= 2, steps >= 1 and positive alpha and clip")


class DAMLBodyPolicy(OneShotOnBody):
    kind = "daml-perception"

    def __init__(self, config: DAMLBodyConfig):
        super().__init__(config.body)
        self.config = config
        d = config.body.perception.context_dim
        self.context0 = nn.Parameter(torch.zeros(d))
        self.log_alpha = nn.Parameter(torch.full((d,), math.log(config.alpha)))
        features = 2 * len(HEATMAPS) + POSITION_DIM
        self.psi = nn.Linear(features, features)  # L_psi: the learned loss for videos

    @property
    def frames_read(self) -> int:
        return self.config.demo_frames

    def inner_loss(self, context, frames, states, actions, robot) -> torch.Tensor:
        """The sum over demos of each one's mean inner loss (so that each demo's context gets
        the gradient of its own): BC for robot demos, L_psi for videos. ``context`` (B, D),
        ``frames`` (B, K, 3, H, W), ``states`` (B, K, S), ``actions`` (B, K, A), ``robot`` (B,)."""
        b, k = frames.shape[:2]
        images = frames.flatten(0, 1)
        robot_frame = robot.repeat_interleave(k).bool()
        flat_states = torch.where(robot_frame[:, None], states.flatten(0, 1), torch.zeros_like(states.flatten(0, 1)))
        out = self.body.perception(images, flat_states, context.repeat_interleave(k, 0))
        controller = self.body.controller
        bc = (((controller(flat_states, out["estimate"]) - actions.flatten(0, 1)) / controller.scale) ** 2).mean(-1)
        size = max(self.image_size)
        psi = self.psi(torch.cat([out["uv"].flatten(1) / size, out["estimate"][:, :POSITION_DIM] * DM], -1))
        per_frame = torch.where(robot_frame, bc, psi.pow(2).mean(-1))
        return per_frame.reshape(b, k).mean(1).sum()

    def contexts(self, frames, states, actions, robot, create_graph: bool = True) -> torch.Tensor:
        """(B, D) contexts adapted from each demo by the inner step."""
        c = self.config
        context = self.context0.expand(len(frames), -1)
        alpha = self.log_alpha.exp()
        for _ in range(c.steps):
            if not context.requires_grad:  # context0 frozen (e.g. under no_grad training of the rest)
                context = context.detach().requires_grad_(True)
            loss = self.inner_loss(context, frames, states, actions, robot)
            (grad,) = torch.autograd.grad(loss, context, create_graph=create_graph)
            context = context - alpha * grad.clamp(-c.clip, c.clip)
        return context

    def adapt_to(self, demo, task=None) -> Params:
        if task is not None:
            raise UserError("daml-perception is one-shot: it takes the demonstration alone (task=None)")
        idx = self.demo_indices(len(demo.images))
        frames = demo.images[idx][None]
        s = self.config.body.controller
        robot = demo.actions is not None and demo.states is not None
        states = demo.states[idx][None] if robot else torch.zeros(1, len(idx), s.state_dim)
        actions = demo.actions[idx][None] if robot else torch.zeros(1, len(idx), s.action_dim)
        with torch.enable_grad():
            context = self.contexts(frames, states, actions, torch.tensor([robot]), create_graph=False)
        return {"context": context[0].detach()}

    def unadapted(self) -> Params:
        """No demonstration: the learned initial context, before the inner step."""
        return {"context": self.context0.detach().clone()}


@register(DAMLBodyPolicy.kind)
def build(task: dict) -> DAMLBodyPolicy:
    return DAMLBodyPolicy(DAMLBodyConfig(**task["model"]))

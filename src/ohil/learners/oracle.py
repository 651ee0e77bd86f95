"""The ladder's first rung: behaviour cloning from privileged state (``oracle-state``).

An MLP maps the robot state and the privileged state of the primitive (the target object's
position, the receptacle's, where the receptacle must end, and whether it is a push: see
:meth:`ohil.sim.env.TabletopEnv.privileged_state`) to the action. It is trained by BC on
the robot demonstrations, not given the scripted expert, so it answers: can the actions,
the controller and behaviour cloning do the task at all, once perception and task
identification are solved? It reads privileged state at test time by design
(``reads = {"privileged_state"}``); no one-shot learner does.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from ohil.errors import UserError
from ohil.learners import Params, register

PRIVILEGED_DIM = 8


@dataclass
class OracleConfig:
    """Architecture of the oracle-state policy."""

    state_dim: int = 4
    """Robot-state size (read from the data)."""
    privileged_dim: int = PRIVILEGED_DIM
    """Privileged-state size (read from the data)."""
    action_dim: int = 4
    """Action size (read from the data)."""
    hidden: int = 256
    """Width of each hidden layer."""
    layers: int = 3
    """Hidden layers."""
    action_scale: tuple[float, ...] | None = None
    """Per-dimension scale dividing the BC errors (the data's action std); None: raw MSE."""
    relative: bool = True
    """Also feed the hand-relative offsets of the object, receptacle and goal (x 10): the
    quantities the actions follow, so the MLP need not learn the subtraction."""

    def __post_init__(self) -> None:
        if min(self.state_dim, self.privileged_dim, self.action_dim, self.hidden, self.layers) < 1:
            raise UserError("oracle sizes must be positive")
        if self.action_scale is not None:
            self.action_scale = tuple(float(v) for v in self.action_scale)


class OracleStatePolicy(nn.Module):
    """pi(state, privileged state) -> action, trained by BC."""

    kind = "oracle-state"
    needs_actions = False
    reads = frozenset({"privileged_state"})
    image_size = None

    def __init__(self, config: OracleConfig):
        super().__init__()
        self.config = c = config
        layers, width = [], c.state_dim + c.privileged_dim + (7 if c.relative else 0)
        for _ in range(c.layers):
            layers += [nn.Linear(width, c.hidden), nn.ReLU()]
            width = c.hidden
        layers.append(nn.Linear(width, c.action_dim))
        self.net = nn.Sequential(*layers)
        scale = torch.ones(c.action_dim) if c.action_scale is None else torch.tensor(c.action_scale)
        self.register_buffer("scale", scale.float(), persistent=False)

    def forward(self, state: torch.Tensor, privileged: torch.Tensor) -> torch.Tensor:
        parts = [state, privileged]
        if self.config.relative:
            hand = state[..., :3]
            parts += [
                (privileged[..., :3] - hand) * 10,
                (privileged[..., 3:5] - hand[..., :2]) * 10,
                (privileged[..., 5:7] - hand[..., :2]) * 10,
            ]
        return self.net(torch.cat(parts, dim=-1))

    def loss(self, state, privileged, actions) -> torch.Tensor:
        """Behaviour cloning: the MSE, per dimension divided by the action scale."""
        return (((self(state, privileged) - actions) / self.scale) ** 2).mean()

    # -- the learner contract: nothing to adapt; the privileged state says what to do.
    def adapt_to(self, demo=None, task=None) -> Params:
        return {}

    def unadapted(self) -> None:
        return None

    @torch.no_grad()
    def act(self, params: Params, image, state: torch.Tensor, privileged=None) -> torch.Tensor:
        if privileged is None:
            raise UserError("the oracle-state policy reads the privileged state; pass it")
        return self(state, torch.as_tensor(privileged).reshape(len(state), -1)).clamp(-1.0, 1.0)


@register(OracleStatePolicy.kind)
def build(task: dict) -> OracleStatePolicy:
    return OracleStatePolicy(OracleConfig(**task["model"]))

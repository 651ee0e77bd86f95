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

import numpy as np
import torch
from torch import nn

from ohil.errors import UserError
from ohil.learners import MEMORY, Params, register

PRIVILEGED_DIM = 8


def grip_runs(actions) -> np.ndarray:
    """(T,) the controller's grip clock before each frame of one episode, from its (T, A)
    actions: how many commands in a row, up to and including the previous frame's, kept the
    grip as that command set it (open or closed); 0 at the first frame, 1 just after a change.
    Only the grip (the last action column, closed when > 0) counts."""
    closed = np.asarray(actions)[:, -1] > 0
    runs = np.zeros(len(closed), np.int64)
    for t in range(1, len(closed)):
        runs[t] = runs[t - 1] + 1 if t >= 2 and closed[t - 1] == closed[t - 2] else 1
    return runs


class GripClock:
    """The grip clock of one rollout (see :func:`grip_runs`), kept in the episode memory."""

    KEY = "grip clock"

    @staticmethod
    def read(memory: dict | None) -> torch.Tensor | None:
        """(1,) the clock before this frame, or None without an episode memory."""
        if memory is None:
            return None
        return torch.tensor([float(memory.get(GripClock.KEY, (None, 0))[1])])

    @staticmethod
    def update(memory: dict | None, action: torch.Tensor) -> None:
        """After acting: count the command just given (``action``: (1, A))."""
        if memory is None:
            return
        closed = bool(action[-1, -1] > 0)
        last, run = memory.get(GripClock.KEY, (None, 0))
        memory[GripClock.KEY] = (closed, run + 1 if closed == last else 1)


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
    clock: int = 0
    """Also feed the grip clock (:func:`grip_runs`: the commands in a row that kept the grip
    as it is), capped at this many and scaled to [0, 1]; 0: no clock (as checkpoints made
    before it). From the state alone the controller cannot tell the frames of the expert's
    grasp hold, where the fingers have closed and the plan still waits, from the first frame
    of the lift: it averages "wait" and "lift" there, and a target estimated a few mm low
    keeps it waiting. The clock is the robot's own command history, no privileged input."""

    def __post_init__(self) -> None:
        if min(self.state_dim, self.privileged_dim, self.action_dim, self.hidden, self.layers) < 1:
            raise UserError("oracle sizes must be positive")
        if self.clock < 0:
            raise UserError(f"the grip clock's cap must be >= 0 steps (0: no clock), not {self.clock}")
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
        layers, width = [], c.state_dim + c.privileged_dim + (7 if c.relative else 0) + (1 if c.clock else 0)
        for _ in range(c.layers):
            layers += [nn.Linear(width, c.hidden), nn.ReLU()]
            width = c.hidden
        layers.append(nn.Linear(width, c.action_dim))
        self.net = nn.Sequential(*layers)
        scale = torch.ones(c.action_dim) if c.action_scale is None else torch.tensor(c.action_scale)
        self.register_buffer("scale", scale.float(), persistent=False)

    def forward(self, state: torch.Tensor, privileged: torch.Tensor, clock: torch.Tensor | None = None) -> torch.Tensor:
        """Actions (N, A) for states (N, S) and privileged states (N, P); with a clock
        controller, ``clock`` (N,) is each frame's grip clock (:func:`grip_runs`), else unused."""
        parts = [state, privileged]
        if self.config.relative:
            hand = state[..., :3]
            parts += [
                (privileged[..., :3] - hand) * 10,
                (privileged[..., 3:5] - hand[..., :2]) * 10,
                (privileged[..., 5:7] - hand[..., :2]) * 10,
            ]
        if self.config.clock:
            if clock is None:
                raise UserError(
                    "this controller reads the grip clock (its config's clock > 0) and was called without one: "
                    "pass each frame's grip_runs, or act through a rollout's parameters (begin_episode)"
                )
            clock = torch.as_tensor(clock, dtype=state.dtype).reshape(*state.shape[:-1], 1)
            parts.append(clock.clamp(max=self.config.clock) / self.config.clock)
        return self.net(torch.cat(parts, dim=-1))

    def loss(self, state, privileged, actions, clock=None) -> torch.Tensor:
        """Behaviour cloning: the MSE, per dimension divided by the action scale."""
        return (((self(state, privileged, clock) - actions) / self.scale) ** 2).mean()

    def control(self, state: torch.Tensor, privileged: torch.Tensor, memory: dict | None) -> torch.Tensor:
        """Actions in [-1, 1] as a rollout takes them. With an episode memory the grip clock
        is read from it and advanced by the action (one frame per call). Without one, a clock
        controller takes the N frames as one episode in order, each clock from its own
        earlier commands (an open-loop pass over a demo); a controller without a clock maps
        the frames in one batch."""
        if not self.config.clock:
            return self(state, privileged).clamp(-1.0, 1.0)
        if memory is not None:
            if len(state) != 1:
                raise UserError(
                    f"a rollout acts on one frame at a time; got {len(state)} frames with an episode memory"
                )
            action = self(state, privileged, GripClock.read(memory)).clamp(-1.0, 1.0)
            GripClock.update(memory, action)
            return action
        episode: dict = {}
        return torch.cat([self.control(state[t : t + 1], privileged[t : t + 1], episode) for t in range(len(state))])

    # -- the learner contract: nothing to adapt; the privileged state says what to do.
    def adapt_to(self, demo=None, task=None) -> Params:
        return {}

    def unadapted(self) -> None:
        return None

    def begin(self, params: Params) -> Params:
        """``params`` for a fresh episode, with an empty memory (the grip clock's)."""
        return {**params, MEMORY: {}}

    @torch.no_grad()
    def act(self, params: Params, image, state: torch.Tensor, privileged=None) -> torch.Tensor:
        if privileged is None:
            raise UserError("the oracle-state policy reads the privileged state; pass it")
        privileged = torch.as_tensor(privileged).reshape(len(state), -1)
        return self.control(state, privileged, (params or {}).get(MEMORY))


@register(OracleStatePolicy.kind)
def build(task: dict) -> OracleStatePolicy:
    return OracleStatePolicy(OracleConfig(**task["model"]))

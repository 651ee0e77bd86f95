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
from ohil.models.layers import run_layers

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
    def read(memory: dict) -> torch.Tensor:
        """(1,) the clock before this frame."""
        return torch.tensor([float(memory.get(GripClock.KEY, (None, 0))[1])])

    @staticmethod
    def update(memory: dict, action: torch.Tensor) -> None:
        """After acting: count the command just given (``action``: (1, A))."""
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
    release_point: bool = False
    """Read a pick's receptacle and goal as its release point (``privileged_state(release=True)``:
    the quadrant spot the expert drops the object on) instead of the receptacle's centre. From
    the centre alone the controller cannot tell which spot of the bin is free: it drops onto an
    object already there about one bin pick in ten. False in checkpoints made before it."""
    chunk: int = 1
    """Actions predicted per frame: the frame's own and the next ``chunk - 1`` of its demo
    (action chunking, as in ACT, Zhao et al. 2023). A rollout acts on the temporal ensemble: at
    each step the weighted mean of what the last ``chunk`` predictions said for that step,
    weight exp(-chunk_decay * i) with i = 0 the oldest. A prediction made when the expert's
    timed pause began (the grasp hold, the lowering before the release) already holds the move
    that follows it, so the robot is carried through the pause where a one-step controller
    averages "wait" and "go". 1: one action, as checkpoints made before it."""
    chunk_decay: float = 0.01
    """The temporal ensemble's weight decay per step of age (ACT's m)."""

    def __post_init__(self) -> None:
        if min(self.state_dim, self.privileged_dim, self.action_dim, self.hidden, self.layers) < 1:
            raise UserError("oracle sizes must be positive")
        if self.chunk < 1 or self.chunk_decay < 0:
            raise UserError(f"the action chunk must be >= 1 and its decay >= 0, not {self.chunk}, {self.chunk_decay}")
        if self.clock < 0:
            raise UserError(f"the grip clock's cap must be >= 0 steps (0: no clock), not {self.clock}")
        if self.action_scale is not None:
            self.action_scale = tuple(float(v) for v in self.action_scale)


class OracleStatePolicy(nn.Module):
    """pi(state, privileged state) -> action, trained by BC."""

    kind = "oracle-state"
    needs_actions = False
    reads = frozenset({"privileged_state"})

    @property
    def release_point(self) -> bool:
        """Whether it reads a pick's release point (:attr:`OracleConfig.release_point`)."""
        return self.config.release_point

    image_size = None

    def __init__(self, config: OracleConfig):
        super().__init__()
        self.config = c = config
        layers, width = [], c.state_dim + c.privileged_dim + (7 if c.relative else 0) + (1 if c.clock else 0)
        for _ in range(c.layers):
            layers += [nn.Linear(width, c.hidden), nn.ReLU()]
            width = c.hidden
        layers.append(nn.Linear(width, c.action_dim * c.chunk))
        self.net = nn.Sequential(*layers)
        scale = torch.ones(c.action_dim) if c.action_scale is None else torch.tensor(c.action_scale)
        self.register_buffer("scale", scale.float(), persistent=False)

    def forward(self, state: torch.Tensor, privileged: torch.Tensor, clock: torch.Tensor | None = None) -> torch.Tensor:
        """Actions (N, A) for states (N, S) and privileged states (N, P): each frame's own (the
        first of its chunk); with a clock controller, ``clock`` (N,) is each frame's grip clock
        (:func:`grip_runs`), else unused."""
        return self.predict(state, privileged, clock)[:, 0]

    def predict(self, state: torch.Tensor, privileged: torch.Tensor, clock: torch.Tensor | None = None) -> torch.Tensor:
        """(N, chunk, A): each frame's action and the next ``chunk - 1`` (see :attr:`OracleConfig.chunk`)."""
        return self.head(self.inputs(state, privileged, clock))

    def head(self, inputs: torch.Tensor) -> torch.Tensor:
        """(N, chunk, A) from the network's (N, width) :meth:`inputs`."""
        out = run_layers(self.net, inputs)
        return out.reshape(len(out), self.config.chunk, self.config.action_dim)

    def inputs(self, state: torch.Tensor, privileged: torch.Tensor, clock: torch.Tensor | None = None) -> torch.Tensor:
        """(N, width): what the network reads, the state and privileged state (and, as the
        config says, the positions relative to the hand and the grip clock)."""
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
        return torch.cat(parts, dim=-1)

    def loss(self, state, privileged, actions, clock=None, mask=None) -> torch.Tensor:
        """Behaviour cloning: the MSE, per dimension divided by the action scale. ``actions``
        (N, A) for a one-action controller; (N, chunk, A) targets with their (N, chunk) ``mask``
        (False past the demo's end) for a chunking one (:meth:`bc_loss` reads them from a batch)."""
        if self.config.chunk == 1:
            actions = actions.reshape(len(actions), 1, -1)
        elif actions.dim() != 3 or actions.shape[1] != self.config.chunk:
            raise UserError(
                f"this controller predicts chunks of {self.config.chunk} actions: train it on (N, "
                f"{self.config.chunk}, A) targets (Frames.chunk), not {tuple(actions.shape)}"
            )
        err = (((self.predict(state, privileged, clock) - actions) / self.scale) ** 2).mean(-1)
        if mask is None or self.config.chunk == 1:
            return err.mean()
        mask = torch.as_tensor(mask, dtype=err.dtype)
        return (err * mask).sum() / mask.sum().clamp(min=1.0)

    def bc_loss(self, state: torch.Tensor, privileged: torch.Tensor, batch: dict) -> torch.Tensor:
        """:meth:`loss` on a batch of :class:`ohil.train.bc.Frames`: its targets (the (N, chunk,
        A) action chunks and their mask when the frames were taken with a chunk, else the (N, A)
        actions) and its grip clocks, for the controller's inputs ``privileged`` (the true
        positions, or estimates of them)."""
        clock = torch.as_tensor(batch["grip_run"])
        if "action_chunk" in batch:
            actions, mask = torch.as_tensor(batch["action_chunk"]), torch.as_tensor(batch["chunk_mask"])
            return self.loss(state, privileged, actions, clock, mask)
        return self.loss(state, privileged, torch.as_tensor(batch["action"]), clock)

    def control(self, state: torch.Tensor, privileged: torch.Tensor, memory: dict | None) -> torch.Tensor:
        """Actions in [-1, 1] as a rollout takes them. With an episode memory (one frame per
        call) the grip clock is read from it and advanced by the action, and a chunking
        controller acts on the temporal ensemble of its recent chunks. Without one, such a
        controller takes the N frames as one episode in order (an open-loop pass over a demo);
        a controller with neither maps the frames in one batch."""
        if not self.config.clock and self.config.chunk == 1:
            return self(state, privileged).clamp(-1.0, 1.0)
        if memory is not None:
            if len(state) != 1:
                raise UserError(
                    f"a rollout acts on one frame at a time; got {len(state)} frames with an episode memory"
                )
            clock = GripClock.read(memory) if self.config.clock else None
            action = self._ensemble(self.predict(state, privileged, clock), memory).clamp(-1.0, 1.0)
            GripClock.update(memory, action)
            return action
        episode: dict = {}
        return torch.cat([self.control(state[t : t + 1], privileged[t : t + 1], episode) for t in range(len(state))])

    CHUNKS = "action chunks"

    def _ensemble(self, chunk: torch.Tensor, memory: dict) -> torch.Tensor:
        """(1, A): this step's action from the chunk just predicted (1, chunk, A) and the
        earlier ones kept in ``memory`` (the temporal ensemble of :attr:`OracleConfig.chunk`)."""
        k = self.config.chunk
        if k == 1:
            return chunk[:, 0]
        kept = [*memory.get(self.CHUNKS, []), chunk[0]][-k:]  # oldest first
        memory[self.CHUNKS] = kept
        ages = range(len(kept) - 1, -1, -1)
        preds = torch.stack([c[age] for c, age in zip(kept, ages, strict=True)])  # each one's word for now
        w = torch.exp(-self.config.chunk_decay * torch.arange(len(kept), dtype=preds.dtype))
        return ((w[:, None] * preds).sum(0) / w.sum())[None]

    # -- the learner contract: nothing to adapt; the privileged state says what to do.
    def adapt_to(self, demo=None, task=None) -> Params:
        return {}

    def unadapted(self) -> None:
        return None

    def begin(self, params: Params) -> Params:
        """``params`` for a fresh episode, with an empty memory (the grip clock's, the chunks')."""
        return {**params, MEMORY: {}}

    @torch.no_grad()
    def act(self, params: Params, image, state: torch.Tensor, privileged=None) -> torch.Tensor:
        if privileged is None:
            raise UserError("the oracle-state policy reads the privileged state; pass it")
        privileged = torch.as_tensor(privileged).reshape(len(state), -1)
        return self.control(state, privileged, (params or {}).get(MEMORY))


class ControllerEnsemble(nn.Module):
    """Several one-action controllers trained alike (other seeds) acting as one: the mean of
    their actions. What a controller does on a slightly wrong estimate varies much with its
    training seed; the mean does not follow any one member's quirks."""

    def __init__(self, members: list[OracleStatePolicy]):
        super().__init__()
        if not members:
            raise UserError("an ensemble needs at least one controller")
        if any(m.config.clock or m.config.chunk > 1 for m in members):
            raise UserError("ensemble one-action controllers only (no grip clock, no action chunks)")
        if len({m.config.release_point for m in members}) > 1:
            raise UserError("an ensemble's controllers must all read the release point (--release-point) or none")
        self.members = nn.ModuleList(members)
        self.config = members[0].config

    def forward(self, state: torch.Tensor, privileged: torch.Tensor, clock=None) -> torch.Tensor:
        if len({m.config.relative for m in self.members}) == 1:  # one input for all (the same numbers)
            x = self.members[0].inputs(state, privileged)
            if not torch.is_grad_enabled() and len({(m.config.layers, m.config.hidden) for m in self.members}) == 1:
                return self._batched(x)
            return torch.stack([m.head(x)[:, 0] for m in self.members]).mean(0)
        return torch.stack([m(state, privileged) for m in self.members]).mean(0)

    def _batched(self, x: torch.Tensor) -> torch.Tensor:
        """The members' mean action with their layers stacked (one batched matrix product a
        layer for all of them, in place of one per member: a rollout's step, without gradients).
        The stack is made again whenever a member's weights change."""
        layers = [[m for m in member.net if isinstance(m, nn.Linear)] for member in self.members]
        key = tuple((lin.weight.data_ptr(), lin.weight._version, lin.bias._version) for ls in layers for lin in ls)
        if getattr(self, "_stack_key", None) != key:
            self._stack = [
                (torch.stack([ls[i].weight.T for ls in layers]), torch.stack([ls[i].bias for ls in layers])[:, None])
                for i in range(len(layers[0]))
            ]  # (M, in, out) and (M, 1, out) per layer
            self._stack_key = key
        h = x.expand(len(self.members), -1, -1)
        for i, (weight, bias) in enumerate(self._stack):
            h = torch.baddbmm(bias, h, weight)
            if i < len(self._stack) - 1:
                h = torch.relu(h)
        return h.mean(0)

    def control(self, state: torch.Tensor, privileged: torch.Tensor, memory: dict | None) -> torch.Tensor:
        return self(state, privileged).clamp(-1.0, 1.0)


@register(OracleStatePolicy.kind)
def build(task: dict) -> OracleStatePolicy:
    return OracleStatePolicy(OracleConfig(**task["model"]))

"""The learner contract and its registry: what every primitive policy plugs into.

A *learner* turns one demonstration of a primitive into a policy for it and then acts. The
evaluations (``evaluate/primitives.py``, ``evaluate/compound.py``) see only this contract;
each kind of checkpoint names its learner, and :func:`load_learner` builds it from the
registry. A new policy is one :func:`register` call.

Kinds: ``daml`` (the paper's one-shot imitator), ``lstm`` (the LSTM meta-learner
baseline), and the two lower rungs of the competence ladder: ``oracle-state`` (behaviour
cloning from privileged state: positions and which object is the target) and
``conditioned`` (the DAML network told the target's and receptacle's appearance),
``perception`` (perceive then act, told the same), and two one-shot learners on the same body:
``demo-encoder`` (its context read from the demonstration by a network) and
``daml-perception`` (DAML's inner step adapts a learned context on the demonstration).

The privileged ones say so (``reads``); the evaluations give them what they declare and
nothing else, and the one-shot learners read only the demonstration and the robot's own
observations.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Protocol

import torch

Params = dict[str, torch.Tensor]


class Learner(Protocol):
    """A primitive policy that adapts to (or is conditioned on) one demonstration."""

    kind: str
    """The checkpoint kind that loads it (a key of :data:`REGISTRY`)."""
    needs_actions: bool
    """Whether adaptation reads the demo's actions (so robot demos only)."""
    reads: frozenset[str]
    """Privileged inputs it is given, beyond the demo and the robot's own observations:
    ``"task"`` (the task spec, to be told the target), ``"privileged_state"`` (the env's
    privileged state at every step). Empty for a one-shot learner."""
    image_size: tuple[int, int]
    """Observation size it was trained on."""

    def adapt_to(self, demo: Any, task: Any = None) -> Params:
        """Policy parameters for one demonstration (``task`` only if ``"task"`` in reads)."""

    def unadapted(self) -> Params | None:
        """The parameters before adaptation (the "no adaptation" row), or None if meaningless."""

    def act(self, params: Params, image: torch.Tensor, state: torch.Tensor, privileged=None) -> torch.Tensor:
        """Actions (N, A) in [-1, 1] for images (N, 3, H, W) and states (N, S)."""


MEMORY = "episode memory"
"""The key of the per-episode memory in a rollout's parameters (see :func:`begin_episode`)."""


def begin_episode(learner, params: Params | None) -> Params | None:
    """The parameters for one fresh episode (a rollout, or one primitive of a composition).

    A learner with memory across the frames of an episode defines ``begin(params)``, which
    returns the parameters with that memory emptied; for the others ``params`` are returned
    as they are. Call it once per episode, never share its result between episodes.
    """
    begin = getattr(learner, "begin", None)
    return params if begin is None or params is None else begin(params)


REGISTRY: dict[str, Callable[[dict], Any]] = {}
"""Checkpoint kind -> builder from the checkpoint's ``config["task"]`` (weights loaded after)."""


def register(kind: str):
    """Decorator: ``builder(task_config) -> learner`` for checkpoints of ``kind``."""

    def deco(fn):
        REGISTRY[kind] = fn
        return fn

    return deco


def _ensure_registered() -> None:
    # The modules register themselves on import; imported here to keep the layering one-way.
    import ohil.learners.conditioned  # noqa: F401
    import ohil.learners.daml_body  # noqa: F401
    import ohil.learners.encoder  # noqa: F401
    import ohil.learners.meta  # noqa: F401
    import ohil.learners.oracle  # noqa: F401
    import ohil.learners.perception  # noqa: F401


def load_learner(path):
    """A trained learner from a run folder or checkpoint, in eval mode, with its checkpoint."""
    from ohil.checkpoints import CheckpointError, load_checkpoint, load_weights

    _ensure_registered()
    ckpt = load_checkpoint(path)
    builder = REGISTRY.get(ckpt["kind"])
    if builder is None:
        raise CheckpointError(
            f"{ckpt['path']}: a {ckpt['kind']!r} checkpoint, but a primitive policy is needed: pass a run of "
            f"`ohil train daml`, `train lstm`, `train oracle` or `train conditioned` (kinds {sorted(REGISTRY)})"
        )
    learner = builder(ckpt["config"]["task"])
    load_weights(learner, ckpt)
    learner.eval()
    learner.checkpoint_path = ckpt["path"]
    return learner, ckpt


def env_config_of(ckpt: dict) -> dict:
    """The env config a checkpoint's training data was made with (never the defaults)."""
    from ohil.checkpoints import CheckpointError

    env = ckpt["config"]["task"].get("env_config")
    if env is None:
        raise CheckpointError(
            f"{ckpt['path']}: records no env config (trained before runs recorded the camera and image size of "
            "their data); retrain it on data made by this version"
        )
    return env

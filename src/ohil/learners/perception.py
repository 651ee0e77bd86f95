"""The ladder's conditioned rung as perceive-then-act (``perception``): the default body.

A :class:`~ohil.models.perception.Perception` network, given the image, the robot state and
the context (the told task's appearance descriptor, :func:`~ohil.learners.conditioned.task_descriptor`),
estimates the primitive's task positions; a controller, the oracle-state MLP
(:class:`~ohil.learners.oracle.OracleStatePolicy`), turns the robot state and those
estimates into the action. The controller was trained on true positions (DART data) and can
be fine-tuned on the perception's own estimates (``ohil train conditioned --controller-mode``).

It is told the task (``reads = {"task"}``) and reads nothing else: the evaluator hands it
``task_descriptor(spec)`` and it never looks at the spec's positions or texture ids, nor at the
privileged state. The end-to-end network (``conditioned``) stays as its own kind, for data
with no positions to supervise a perception with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn
from torch.func import functional_call

from ohil.errors import UserError
from ohil.learners import Params, register
from ohil.learners.conditioned import DESCRIPTOR_DIM, told_descriptor
from ohil.learners.oracle import OracleConfig, OracleStatePolicy
from ohil.models.perception import Perception, PerceptionConfig


@dataclass
class PerceiveActConfig:
    """Perception plus controller."""

    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    controller: OracleConfig = field(default_factory=OracleConfig)

    def __post_init__(self) -> None:
        if isinstance(self.perception, dict):
            self.perception = PerceptionConfig(**self.perception)
        if isinstance(self.controller, dict):
            self.controller = OracleConfig(**self.controller)
        if self.perception.context_dim != DESCRIPTOR_DIM:
            raise UserError(f"the conditioned rung's context is the {DESCRIPTOR_DIM}-d descriptor")


class PerceiveActPolicy(nn.Module):
    kind = "perception"
    needs_actions = False
    reads = frozenset({"task"})

    def __init__(self, config: PerceiveActConfig):
        super().__init__()
        self.config = config
        self.perception = Perception(config.perception)
        self.controller = OracleStatePolicy(config.controller)

    @property
    def image_size(self) -> tuple[int, int]:
        return self.config.perception.image_size

    # -- the learner contract: "adapting" is being told the demo's task.
    def adapt_to(self, demo=None, task=None) -> Params:
        return {"context": told_descriptor(task)}

    def unadapted(self) -> Params:
        """No task told: a zero descriptor (shows how much the perception relies on it)."""
        return {"context": torch.zeros(DESCRIPTOR_DIM)}

    @torch.no_grad()
    def explain(self, params: Params, image, state) -> dict[str, torch.Tensor]:
        """The actions and what led to them: ``estimate`` (N, 8), heat-map ``logits`` and ``uv``."""
        context = params["context"]
        perception = {k[len("perception.") :]: v for k, v in params.items() if k.startswith("perception.")}
        if perception:
            out = functional_call(self.perception, perception, (image, state, context))
        else:
            out = self.perception(image, state, context)
        out["action"] = self.controller(state, out["estimate"]).clamp(-1.0, 1.0)
        return out

    def act(self, params: Params, image, state, privileged=None) -> torch.Tensor:
        return self.explain(params, image, state)["action"]


class OneShotOnBody(nn.Module):
    """What the one-shot learners on this body share: the body (perception and controller,
    whose ``explain`` acts on a context in ``params``), the mean training context and the
    learner contract's ``act``. A subclass says how a demonstration becomes the context."""

    needs_actions = False
    reads = frozenset()

    def __init__(self, body: PerceiveActConfig):
        super().__init__()
        self.body = PerceiveActPolicy(body)
        self.register_buffer("mean_context", torch.zeros(body.perception.context_dim))

    @property
    def image_size(self) -> tuple[int, int]:
        return self.body.image_size

    @property
    def perception(self) -> Perception:
        """The body's perception (what :mod:`ohil.evaluate.perception_video` draws)."""
        return self.body.perception

    @property
    def frames_read(self) -> int:
        """How many frames of a demo the learner reads (each subclass's config says)."""
        raise NotImplementedError

    def demo_indices(self, length: int) -> torch.Tensor:
        """The frames of a demo of ``length`` frames that it reads: evenly spaced, first to last."""
        from ohil.models.demo_encoder import frame_indices

        return torch.as_tensor(frame_indices(length, self.frames_read))

    @torch.no_grad()
    def explain(self, params: Params, image, state) -> dict[str, torch.Tensor]:
        return self.body.explain(params, image, state)

    def act(self, params: Params, image, state, privileged=None) -> torch.Tensor:
        return self.explain(params, image, state)["action"]


@register(PerceiveActPolicy.kind)
def build(task: dict) -> PerceiveActPolicy:
    return PerceiveActPolicy(PerceiveActConfig(**task["model"]))

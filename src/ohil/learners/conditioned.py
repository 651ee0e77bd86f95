"""The ladder's second rung: the DAML network *told* the task (``conditioned``).

The same visual network as DAML's policy (:class:`~ohil.models.policy.DAMLPolicy`) trained by
behaviour cloning, with a descriptor of the task entering at the input (``context_dim``: a
linear map of it is added to the learned constant image channels, before the first conv).
The descriptor says what the target object and the receptacle look like, in a form that
carries over to held-out textures and does not depend on the placement: the mean and
standard deviation of each one's texture colours, the object's shape and size, and whether
the primitive is a push (:func:`task_descriptor`). It never holds a position. This is the
ceiling of a one-shot learner with this encoder: a demonstration can at best tell the policy
what the descriptor tells it.

It is told the task (``reads = {"task"}``), so it is a rung of the ladder, not a one-shot
method; the evaluations mark its rows as such.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn
from torch.func import functional_call

from ohil.errors import UserError
from ohil.learners import Params, register
from ohil.meta.adapt import bc_loss
from ohil.models.policy import DAMLPolicy, PolicyConfig

DESCRIPTOR_DIM = 17
AUX_DIM = 5
"""The auxiliary head's target: the told object's xyz and the receptacle's xy."""
_RECEPTACLE_SLOT = {"bin": 0, "container0": 1, "container1": 2}


def colour_stats(texture_id: int) -> np.ndarray:
    from ohil.sim.textures import texture

    img = texture(texture_id).reshape(-1, 3).astype(np.float64) / 255.0
    return np.r_[img.mean(0), img.std(0)]


def task_descriptor(task, k: int = 0) -> np.ndarray:
    """(17,) float32 appearance descriptor of primitive ``k`` of a :class:`~ohil.sim.tasks.TaskSpec`.

    ``[object colour mean (3), std (3), is cylinder, half size xyz (3) (zeros for a push);
    receptacle colour mean (3), std (3); is push]``.
    """
    p = task.primitives[k]
    obj = np.zeros(10) if p.obj is None else object_descriptor(task.objects[p.obj])
    rec = receptacle_descriptor(task, p.receptacle)
    return np.r_[obj, rec, float(p.kind == "push")].astype(np.float32)


def object_descriptor(obj) -> np.ndarray:
    """(10,) the object part of :func:`task_descriptor` for one of a task's objects: colour mean
    and std, is cylinder, half size xyz x 10."""
    return np.r_[colour_stats(obj.texture), float(obj.shape == "cylinder"), np.asarray(obj.half_size) * 10]


def receptacle_descriptor(task, receptacle: str) -> np.ndarray:
    """(6,) the receptacle part of :func:`task_descriptor` for one of a task's receptacles
    (``bin``, ``container0`` or ``container1``): its colour mean and std."""
    return colour_stats(task.receptacle_textures[_RECEPTACLE_SLOT[receptacle]])


def told_descriptor(task) -> torch.Tensor:
    """The descriptor a told learner is handed (``task``: what :func:`task_descriptor` gave the
    evaluator); the learners never see the task spec itself."""
    if task is None:
        raise UserError("this policy is told the task: pass task_descriptor(spec) of the demo's task")
    try:
        d = torch.as_tensor(np.asarray(task, dtype=np.float32))
    except (TypeError, ValueError):
        d = None
    if d is None or d.shape != (DESCRIPTOR_DIM,):
        shape = "a " + type(task).__name__ if d is None else f"shape {tuple(d.shape)}"
        raise UserError(f"a told policy takes the {DESCRIPTOR_DIM}-d task_descriptor(spec), got {shape}")
    return d


@dataclass
class ConditionedConfig:
    """The task-conditioned policy: DAML's network with the descriptor as its input context."""

    policy: PolicyConfig = field(
        default_factory=lambda: PolicyConfig(context_dim=DESCRIPTOR_DIM, bias_channels=8, pose_dim=AUX_DIM)
    )
    aux_weight: float = 1.0
    """Weight of the auxiliary loss: the pose head predicts, from each frame, where the told
    object and receptacle are (privileged positions, in decimetres; a training signal only,
    never an input). BC alone did not make the network localise the target in a pilot."""

    def __post_init__(self) -> None:
        if isinstance(self.policy, dict):
            self.policy = PolicyConfig(**self.policy)
        if self.policy.context_dim != DESCRIPTOR_DIM:
            raise UserError(f"the conditioned policy needs context_dim {DESCRIPTOR_DIM}, got {self.policy.context_dim}")


class ConditionedPolicy(nn.Module):
    kind = "conditioned"
    needs_actions = False
    reads = frozenset({"task"})

    def __init__(self, config: ConditionedConfig):
        super().__init__()
        self.config = config
        self.policy = DAMLPolicy(config.policy)

    @property
    def image_size(self) -> tuple[int, int]:
        return self.config.policy.image_size

    def forward(self, images, states, context):
        """(action output, auxiliary output: the told object's xyz and receptacle's xy in dm)."""
        return self.policy(images, states, context=context)

    def loss(self, images, states, context, actions, privileged=None) -> tuple[torch.Tensor, dict]:
        """Standardised BC, plus the auxiliary position loss when ``privileged`` is given."""
        out, aux = self(images, states, context)
        bc = bc_loss(self.policy, out, actions)  # divided by the policy's action_scale, as DAML's
        if privileged is None or not self.config.aux_weight:
            return bc, {"bc": float(bc)}
        where = ((aux - privileged[:, :AUX_DIM] * 10) ** 2).mean()
        return bc + self.config.aux_weight * where, {"bc": float(bc), "aux_position": float(where)}

    # -- the learner contract: "adapting" is being told the demo's task.
    def adapt_to(self, demo=None, task=None) -> Params:
        params = dict(self.policy.named_parameters())
        params["context"] = told_descriptor(task)
        return params

    def unadapted(self) -> Params:
        """No task told: a zero descriptor (shows how much the policy relies on it)."""
        params = dict(self.policy.named_parameters())
        params["context"] = torch.zeros(DESCRIPTOR_DIM)
        return params

    @torch.no_grad()
    def act(self, params: Params, image, state, privileged=None) -> torch.Tensor:
        params = dict(params)
        context = params.pop("context")
        out, _ = functional_call(self.policy, params, (image, state), {"context": context})
        return out.clamp(-1.0, 1.0)


@register(ConditionedPolicy.kind)
def build(task: dict) -> ConditionedPolicy:
    return ConditionedPolicy(ConditionedConfig(**task["model"]))

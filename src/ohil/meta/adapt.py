"""DAML's inner step and meta-objective: pure functions over parameter dicts.

``adapt(policy, loss, params, psi, demo) -> params'`` is the one inner loop, used by
meta-training and by evaluation alike: ``steps`` gradient steps of size ``alpha`` on the
adaptation objective, each gradient clipped elementwise to ``[-clip, clip]``. With
``first_order`` the step's gradient is treated as a constant (no second derivatives).
Nothing is mutated: new tensors come out, the meta-parameters stay as they were.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import torch
from torch.func import functional_call
from torch.nn import functional as F

from ohil.config import POSE_TARGETS
from ohil.errors import UserError
from ohil.models.policy import AdaptationLoss, DAMLPolicy

Params = dict[str, torch.Tensor]


@dataclass
class AdaptConfig:
    """The inner step."""

    alpha: float = 0.05
    """Step size (the paper's sim value)."""
    steps: int = 1
    """Gradient steps."""
    clip: float = 10.0
    """Elementwise gradient clip (0: none)."""
    first_order: bool = False
    """Drop second derivatives (about 3x cheaper on a CPU)."""
    learn_alpha: bool = False
    """Meta-learn one step size per parameter tensor (Meta-SGD per layer), starting at
    ``alpha``; off in the paper. The learned sizes are meta-parameters like theta and psi."""
    only: tuple[str, ...] | None = None
    """Names of the parameters the step adapts (a name or a module prefix); None: every
    one (the paper's). ``("context",)`` adapts the input-level context vector alone (CAVIA)."""

    def __post_init__(self) -> None:
        if self.only is not None:
            self.only = tuple(self.only)
        if self.steps < 0 or self.alpha < 0 or self.clip < 0:
            raise UserError("steps, alpha and clip must be non-negative")
        if self.learn_alpha and self.alpha <= 0:
            raise UserError("learn_alpha starts from alpha, which must then be positive")


@dataclass
class Demo:
    """One demonstration as tensors: images (T, 3, H, W) float; states / actions (T, .) or None."""

    images: torch.Tensor
    states: torch.Tensor | None = None
    actions: torch.Tensor | None = None


def adaptation_objective(
    policy: DAMLPolicy, loss: AdaptationLoss, params: Params, psi: Params, demo: Demo
) -> torch.Tensor:
    """L_psi(theta, d): the learned loss of the inner pass (or BC with ``kind == "bc"``)."""
    if loss.config.kind == "bc":
        if demo.actions is None:
            raise UserError("the bc adaptation loss needs a robot demo with actions; use linear or temporal")
        out, _ = functional_call(policy, params, (demo.images, demo.states))
        return bc_loss(policy, out, demo.actions)
    hidden, action, pose = functional_call(policy, params, (demo.images, None), {"inner": True})
    return functional_call(loss, psi, (hidden, action, pose))


def bc_loss(policy: DAMLPolicy, action_output: torch.Tensor, actions: torch.Tensor) -> torch.Tensor:
    """Behaviour cloning: MSE (of errors divided by ``action_scale`` when set), or
    cross-entropy over ``action_bins`` bins per dimension."""
    bins = policy.config.action_bins
    if not bins:
        scale = policy.config.action_scale
        if scale is None:
            return F.mse_loss(action_output, actions)
        scale = torch.as_tensor(scale, dtype=action_output.dtype, device=action_output.device)
        return F.mse_loss(action_output / scale, actions / scale)
    logits = action_output.reshape(-1, policy.config.action_dim, bins)
    target = ((actions.clamp(-1, 1) + 1) / 2 * (bins - 1)).round().long().reshape(-1, policy.config.action_dim)
    return F.cross_entropy(logits.reshape(-1, bins), target.reshape(-1))


def inner_step(
    objective: Callable[[Params], torch.Tensor],
    params: Params,
    cfg: AdaptConfig,
    alphas: dict[str, torch.Tensor] | None = None,
) -> Params:
    """``cfg.steps`` clipped gradient steps of size ``alpha`` on ``objective(params)``.

    ``alphas`` maps a parameter's name to its own (learned) step size; the others use
    ``cfg.alpha``. A learned step size gets its meta-gradient in first order too: only the
    step's direction is treated as a constant there.
    """
    alphas = alphas or {}
    names = [k for k, v in params.items() if v.requires_grad and _adapted(k, cfg.only)]
    for _ in range(cfg.steps):
        value = objective(params)
        grads = torch.autograd.grad(
            value, [params[k] for k in names], create_graph=not cfg.first_order, allow_unused=True
        )
        new = dict(params)
        for k, g in zip(names, grads, strict=True):
            if g is None:
                continue
            if cfg.first_order:
                g = g.detach()
            if cfg.clip:
                g = g.clamp(-cfg.clip, cfg.clip)
            new[k] = params[k] - alphas.get(k, cfg.alpha) * g
        params = new
    return params


def _adapted(name: str, only: tuple[str, ...] | None) -> bool:
    return only is None or any(name == o or name.startswith(o + ".") for o in only)


def adapt(
    policy: DAMLPolicy,
    loss: AdaptationLoss,
    params: Params,
    psi: Params,
    demo: Demo,
    cfg: AdaptConfig,
    alphas: dict[str, torch.Tensor] | None = None,
) -> Params:
    """theta' = theta - alpha * clip(grad_theta L_psi(theta, demo)): the one inner loop."""
    return inner_step(lambda p: adaptation_objective(policy, loss, p, psi, demo), params, cfg, alphas)


def gripper_events(actions: torch.Tensor) -> torch.Tensor:
    """Frames where the gripper command (the last action dimension) changes sign: a grasp
    or a release. Each is the first frame with the new sign."""
    grip = torch.sign(actions[:, -1])
    return torch.nonzero(grip[1:] != grip[:-1]).flatten() + 1


def pose_targets(demo: Demo, dim: int, kind: str = "final") -> torch.Tensor:
    """(T, dim) targets of the auxiliary pose head for a robot demo with states and actions.

    ``final``: the end-effector pose at the END of the primitive, for every frame (the
    authors' ``learn_final_eept``). ``subgoal``: the pose at the next gripper event (the
    frame where the gripper command changes sign: a grasp or a release) or, after the last
    one, at the end: for a pick that is first where the target object is, then where it
    goes. Both read only the demo's own states and actions.
    """
    states = demo.states[:, :dim]
    if kind == "final":
        return states[-1:].expand_as(states)
    if kind != "subgoal":
        raise UserError(f"unknown pose target {kind!r}; choose from {POSE_TARGETS}")
    t = len(states)
    events = gripper_events(demo.actions)
    events = torch.cat([events, events.new_tensor([t - 1])])
    nxt = torch.searchsorted(events, torch.arange(t, device=events.device), right=True).clamp(max=len(events) - 1)
    return states[events[nxt]]


def outer_loss(
    policy: DAMLPolicy, params: Params, demo: Demo, pose_weight: float = 0.1, pose_target: str = "final"
) -> tuple[torch.Tensor, torch.Tensor]:
    """(BC loss on the robot demo, auxiliary pose loss) with the given parameters.

    The pose head predicts, from every frame, the end-effector pose that
    :func:`pose_targets` names: where this primitive is going.
    """
    action_out, pose_out = functional_call(policy, params, (demo.images, demo.states))
    target = pose_targets(demo, pose_out.shape[-1], pose_target)
    return bc_loss(policy, action_out, demo.actions), F.mse_loss(pose_out, target) * pose_weight


def meta_objective(
    policy: DAMLPolicy,
    loss: AdaptationLoss,
    params: Params,
    psi: Params,
    tasks: list[tuple[Demo, Demo]],
    cfg: AdaptConfig,
    pose_weight: float = 0.1,
    pose_target: str = "final",
    alphas: dict[str, torch.Tensor] | None = None,
) -> tuple[torch.Tensor, dict[str, float]]:
    """Mean over tasks of BC(adapt(theta, inner demo), outer robot demo) (+ pose loss)."""
    total, bc_post = 0.0, 0.0
    for inner, outer in tasks:
        adapted = adapt(policy, loss, params, psi, inner, cfg, alphas)
        bc, pose = outer_loss(policy, adapted, outer, pose_weight, pose_target)
        total = total + bc + pose
        bc_post += float(bc.detach())
    n = len(tasks)
    return total / n, {"bc_post_adaptation": bc_post / n}

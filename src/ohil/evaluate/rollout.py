"""Rolling a policy out in an env, watching where a primitive fails, and confidence intervals."""

from __future__ import annotations

import math
from collections.abc import Collection
from dataclasses import dataclass, field

import numpy as np
import torch

from ohil.errors import UserError
from ohil.models.images import images_to_tensor

ENV_KEYS = ("image_size", "camera", "frame_skip", "action_scale")
"""What a model and the data it is evaluated on must share: what the camera shows and how
an action moves the arm (a phase predictor may read a larger render, area-resized:
:func:`matching_env_options`)."""


def matching_env_options(
    data_env: dict, models: dict[str, dict | None], where: str, resized: Collection[str] = ()
) -> dict:
    """The env options of ``data_env`` (a data file's recorded env config), after checking
    that every model (name -> the env config its checkpoint records) was trained on the same
    camera, image size and control; a one-line ValueError names the first difference.

    The models named in ``resized`` (the phase predictors, which area-resize what they read)
    may have been trained at a smaller image size of the same aspect: the env renders once,
    at the data's size, and they read it resized."""
    for name, env in models.items():
        if env is None:
            raise UserError(
                f"{name} records no env config (trained before runs recorded their data's camera); retrain it"
            )
        for key in ENV_KEYS:
            a, b = _norm(env.get(key)), _norm(data_env.get(key))
            if key == "image_size" and name in resized and _downsizes(b, a):
                continue
            if a != b:
                raise UserError(
                    f"{name} was trained with {key} = {a} but {where} was made with {key} = {b}; evaluate it on "
                    "data made with the same preset and camera (or retrain it on such data)"
                )
    return {k: data_env[k] for k in ENV_KEYS if k in data_env}


def _downsizes(render, model) -> bool:
    """Whether frames of size ``render`` (h, w) area-resize to ``model`` without a crop."""
    if render is None or model is None:
        return False
    (rh, rw), (mh, mw) = render, model
    return rh >= mh and rw >= mw and rh * mw == rw * mh


def _norm(v):
    return list(v) if isinstance(v, (list, tuple)) else v


def wilson(successes: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95% Wilson score interval of a success rate."""
    if n == 0:
        return (0.0, 1.0)
    p = successes / n
    denom = 1 + z * z / n
    centre = (p + z * z / (2 * n)) / denom
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / denom
    return (max(0.0, centre - half), min(1.0, centre + half))


@dataclass
class StageWatch:
    """Privileged bookkeeping during a rollout of one primitive, to name where it failed."""

    near: bool = False
    lifted: bool = False
    above_receptacle: bool = False
    others_lifted: bool = False
    moved: float = 0.0
    _start: dict = field(default_factory=dict)
    _rest: dict = field(default_factory=dict)
    """Each other object's lowest height since this primitive began."""

    def update(self, env, primitive) -> None:
        if primitive.kind == "push":
            if not self._start:
                self._start["xy"] = env.receptacle_xy(primitive.receptacle)
            self.moved = max(
                self.moved, float(np.linalg.norm(env.receptacle_xy(primitive.receptacle) - self._start["xy"]))
            )
            return
        hand = env.robot_state()[:3]
        obj = env.object_pos(primitive.obj)
        spec = env.task.objects[primitive.obj]
        if np.linalg.norm(hand[:2] - obj[:2]) < 0.03 and hand[2] < 0.09:
            self.near = True
        if obj[2] > spec.half_size[2] + 0.03:
            self.lifted = True
            r = env.receptacle_xy(primitive.receptacle)
            if np.all(np.abs(obj[:2] - r) < 0.07):
                self.above_receptacle = True
        # Another object lifted: 3 cm above where it was when this primitive began (the
        # previous primitive's object may still be falling into the receptacle then, 5 cm up:
        # measured from its resting height it would count as lifted, and every later failure
        # would read "wrong object").
        for i in range(len(env.task.objects)):
            if i == primitive.obj:
                continue
            z = float(env.object_pos(i)[2])
            self._rest[i] = min(self._rest.get(i, z), z)  # where it came to rest, if it was still falling
            if z > self._rest[i] + 0.03:
                self.others_lifted = True

    def failure(self, env, primitive, done: bool) -> str | None:
        """None on success, else one of reach, grasp, carry, release, wrong object, push."""
        if done:
            return None
        if primitive.kind == "push":
            return "reach" if self.moved < 0.01 else "push"
        if self.others_lifted or env.wrong_objects():
            return "wrong object"
        if not self.near:
            return "reach"
        if not self.lifted:
            return "grasp"
        return "release" if self.above_receptacle else "carry"


def policy_action(learner, params, obs, privileged=None) -> np.ndarray:
    """One action for one observation; ``privileged`` only for learners that read it."""
    image = images_to_tensor(obs["image"])[None]
    state = torch.as_tensor(obs["state"])[None]
    if privileged is not None:
        privileged = torch.as_tensor(privileged)[None]
    return learner.act(params, image, state, privileged)[0].numpy()


def open_loop_error(learner, params, demo, frames: int | None = None, privileged=None) -> torch.Tensor:
    """Mean squared error (A,) per action dimension of ``params``' actions on a robot demo's
    frames (its first ``frames`` only, if given); ``privileged`` (T, P) for learners that read it."""
    images, states, actions = demo.images[:frames], demo.states[:frames], demo.actions[:frames]
    if privileged is not None:
        privileged = privileged[:frames]
    return ((learner.act(params, images, states, privileged) - actions) ** 2).mean(0)


def reach_length(actions: torch.Tensor) -> int:
    """Frames before a robot demo's first gripper event (the last action dimension changing
    sign: for a pick, the grasp): the reach, where the demo shows which object is the target."""
    from ohil.meta.adapt import gripper_events

    events = gripper_events(actions)
    return int(events[0]) if len(events) else len(actions)


def action_names(dims: int) -> list[str]:
    """Names of the action dimensions: ours (dx, dy, dz, gripper), else a0, a1, ..."""
    return ["dx", "dy", "dz", "gripper"] if dims == 4 else [f"a{k}" for k in range(dims)]


def demo_from_arrays(images, states=None, actions=None):
    """uint8 frames (T, H, W, 3) and optional states / actions as a :class:`~ohil.meta.adapt.Demo`."""
    from ohil.meta.adapt import Demo

    if actions is None:
        return Demo(images_to_tensor(images))
    return Demo(images_to_tensor(images), torch.as_tensor(states), torch.as_tensor(actions))


def demo_tensors(episode, with_actions: bool):
    """An expert :class:`~ohil.experts.Episode` as a :class:`~ohil.meta.adapt.Demo`."""
    if not with_actions:
        return demo_from_arrays(episode.images)
    return demo_from_arrays(episode.images, episode.states, episode.actions)

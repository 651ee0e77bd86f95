"""Scripted experts with privileged state, one continuous episode per task.

>>> env = sim.make("order-fulfillment-2"); obs, info = env.reset(seed=3)
>>> expert = Expert(env, seed=3)
>>> while not expert.done:
...     action, step = expert.act()
...     obs, reward, terminated, truncated, info = env.step(action)

:class:`Expert` chains one plan per primitive of the env's task; each plan is made when its
primitive starts, from the state the previous one left. ``step.phase`` is the ground-truth
phase t/T within the current primitive and ``step.primitive`` its index.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ohil.experts.plan import Plan, smooth_noise
from ohil.experts.primitives import pick_place_stages, push_stages
from ohil.experts.style import Style, sample_style
from ohil.sim.env import TabletopEnv


@dataclass(frozen=True)
class ExpertStep:
    """What the expert knows about the step it just chose."""

    primitive: int
    """Index of the primitive being performed."""
    phase: float
    """Ground-truth phase (t + 1) / T of this step within its primitive."""
    stage: str
    """Name of the phase-machine state (reach, descend, grasp, ...)."""


class Expert:
    """The scripted expert for ``env``'s current task and embodiment."""

    def __init__(self, env: TabletopEnv, seed: int | np.random.Generator | None = None):
        if env.task is None:
            raise RuntimeError("reset the env before making its expert")
        self.env = env
        self.rng = np.random.default_rng(seed)
        self.style: Style = sample_style(env.config.embodiment, self.rng)
        self.primitive = 0
        self.plan: Plan | None = None
        self.lengths: list[int] = []
        """T of each primitive's plan made so far."""

    @property
    def done(self) -> bool:
        return self.primitive >= len(self.env.task.primitives)

    def _new_plan(self) -> Plan:
        p = self.env.task.primitives[self.primitive]
        if p.kind == "pick-place":
            stages = pick_place_stages(self.env, p.obj, p.receptacle, self.style, self.rng)
        else:
            stages = push_stages(self.env, p.receptacle, self.style, self.rng)
        length = sum(s.steps for s in stages)
        noise = smooth_noise(self.rng, length, self.style.noise) if self.style.noise else None
        plan = Plan(stages, self.env.config.action_scale, noise)
        self.lengths.append(plan.length)
        return plan

    def act(self) -> tuple[np.ndarray, ExpertStep]:
        """The next action (4,) float32 and what the expert knows of it."""
        if self.done:
            raise RuntimeError("the expert has finished every primitive of the task")
        if self.plan is None:
            self.plan = self._new_plan()
        action, phase, stage = self.plan.act(self.env.hand_target())
        step = ExpertStep(self.primitive, phase, stage)
        if self.plan.done:
            self.primitive += 1
            self.plan = None
        return action, step


@dataclass
class Episode:
    """One expert episode, as arrays over its T frames."""

    images: np.ndarray
    """(T, H, W, 3) uint8: the observation before each action."""
    states: np.ndarray
    """(T, 4) float32."""
    actions: np.ndarray
    """(T, 4) float32."""
    phases: np.ndarray
    """(T,) float32 ground-truth phase within the frame's primitive."""
    primitives: np.ndarray
    """(T,) int16 index of the frame's primitive."""
    privileged: np.ndarray
    """(T, 8) float32 privileged state of the frame's primitive (:meth:`TabletopEnv.privileged_state`)."""
    success: bool
    info: dict

    @property
    def boundaries(self) -> list[tuple[int, int]]:
        """(start, end) frame ranges of each primitive, end exclusive."""
        from ohil.segment import label_runs

        return label_runs(self.primitives.tolist())


PERTURB_CORRELATION = 0.8
"""Step-to-step correlation of the perturbation :func:`run_expert` adds (AR(1))."""


def run_expert(
    env: TabletopEnv,
    seed: int,
    options: dict | None = None,
    render: bool = True,
    perturb: float = 0.0,
    release: bool = False,
) -> Episode:
    """Reset ``env`` with ``seed`` and run its expert to the end of the task's plan.

    The expert's own generator is seeded from ``seed`` too, so an episode is a pure function
    of (env config, seed, options, perturb). With ``render=False`` no images are made (fast
    checks). ``perturb`` > 0 (DART, Laskey et al. 2017): the env executes the expert's
    reach action plus smooth noise of that standard deviation (action units, x/y/z, AR(1)),
    while the episode records the expert's own action, which steers back to its plan from
    wherever the noise put the hand: the corrective labels behaviour cloning lacks.
    ``release``: the episode's privileged states give a pick's release point
    (:meth:`TabletopEnv.privileged_state`).
    """
    obs, info = env.reset(seed=seed, options=options)
    expert = Expert(env, seed=np.random.SeedSequence([seed, 7]))
    noise_rng = np.random.default_rng([seed, 13])
    noise = np.zeros(3)
    images, states, actions, phases, prims, privileged = [], [], [], [], [], []
    while not expert.done:
        action, step = expert.act()
        executed = action
        if perturb > 0:
            innovation = noise_rng.normal(size=3) * np.sqrt(1 - PERTURB_CORRELATION**2)
            noise = PERTURB_CORRELATION * noise + innovation
            executed = action.copy()
            executed[:3] = np.clip(action[:3] + perturb * noise, -1.0, 1.0)
        if render:
            images.append(obs["image"])
        states.append(obs["state"])
        privileged.append(env.privileged_state(step.primitive, release=release))
        actions.append(action)
        phases.append(step.phase)
        prims.append(step.primitive)
        obs, _, _, truncated, info = env.step(executed, render=render)
        if info.get("unstable"):
            break
    h, w = env.config.image_size
    return Episode(
        images=np.asarray(images, np.uint8) if render else np.zeros((0, h, w, 3), np.uint8),
        states=np.asarray(states, np.float32),
        actions=np.asarray(actions, np.float32),
        phases=np.asarray(phases, np.float32),
        primitives=np.asarray(prims, np.int16),
        privileged=np.asarray(privileged, np.float32).reshape(-1, 8),
        success=bool(info["success"]),
        info=info,
    )


__all__ = ["Expert", "ExpertStep", "Episode", "run_expert", "Style", "sample_style"]

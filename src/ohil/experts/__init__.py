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
        """T of each primitive's plan made so far (with a :meth:`replan`, the steps before it plus
        the new plan's)."""
        self._before = 0
        """Steps of the current primitive taken before its current plan (:meth:`replan`, :meth:`hold`)."""
        self._from = 0.0
        """The phase the current plan starts from (0, or where a :meth:`replan` left it)."""
        self._phase = 0.0
        """The phase of the last step taken."""
        self.held = 0
        """Steps of :meth:`hold` since the last plan step."""

    @property
    def done(self) -> bool:
        return self.primitive >= len(self.env.task.primitives)

    def _new_plan(self, record: bool = True) -> Plan:
        p = self.env.task.primitives[self.primitive]
        if p.kind == "pick-place":
            stages = pick_place_stages(self.env, p.obj, p.receptacle, self.style, self.rng)
        else:
            stages = push_stages(self.env, p.receptacle, self.style, self.rng)
        length = sum(s.steps for s in stages)
        noise = smooth_noise(self.rng, length, self.style.noise) if self.style.noise else None
        plan = Plan(stages, self.env.config.action_scale, noise)
        if record:
            self.lengths.append(plan.length)
        return plan

    def replan(self) -> None:
        """Plan the current primitive again from the scene as it is now (after a drop, the
        object where it fell). Its phase goes on from where it was to 1 over the new plan's
        steps, so that it still rises monotonically, though no longer as exactly (t + 1) / T."""
        if self.plan is None:
            raise RuntimeError("no primitive is under way to plan again")
        self._before += self.plan.t
        self._from = self._phase
        self.lengths.pop()
        self.plan = self._new_plan()
        self.lengths[-1] += self._before
        self.held = 0

    def hold(self) -> tuple[np.ndarray, ExpertStep]:
        """A step of waiting within the current primitive (for a dropped object to come to rest
        before a :meth:`replan`), the phase where it was. The action is what the expert would do
        were it to plan now (the first step of a fresh plan of the primitive), for the episode to
        record; the caller executes a still hand in its place."""
        if self.plan is None:
            raise RuntimeError("no primitive is under way to wait in")
        self._before += 1
        self.held += 1
        action, _, _ = self._new_plan(record=False).act(self.env.hand_target())
        return action, ExpertStep(self.primitive, self._phase, "wait")

    def act(self) -> tuple[np.ndarray, ExpertStep]:
        """The next action (4,) float32 and what the expert knows of it."""
        if self.done:
            raise RuntimeError("the expert has finished every primitive of the task")
        if self.plan is None:
            self.plan = self._new_plan()
        plan = self.plan
        action, phase, stage = plan.act(self.env.hand_target())
        if self._from:
            phase = self._from + (1 - self._from) * phase
        self._phase = phase
        step = ExpertStep(self.primitive, phase, stage)
        if plan.done:
            self.primitive += 1
            self.plan = None
            self._before, self._from, self._phase = 0, 0.0, 0.0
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
DROP_OPEN_STEPS = 6
"""Steps the grip is forced open for a drop (:func:`run_expert`'s ``drop``): the fingers part
and the object falls; the expert then plans its pick again."""
DROP_STILL_M = 0.002
"""After a drop the expert waits until the object moves less than this per step (two steps in a
row), then plans the pick again from where it lies."""
DROP_WAIT_STEPS = 25
"""... or until it has waited this many steps."""
DROP_GRIPS = ("open", "closed")
"""What the fingers do while the expert waits after a drop (:func:`run_expert`'s ``drop_grip``)."""
DROP_CARRY_SHARE = 0.5
"""A drop comes within this first share of the carry: far from the receptacle, so that the
object falls onto the table, not into it."""


def run_expert(
    env: TabletopEnv,
    seed: int,
    options: dict | None = None,
    render: bool = True,
    perturb: float = 0.0,
    release: bool = False,
    drop: float = 0.0,
    drop_grip: str = "open",
) -> Episode:
    """Reset ``env`` with ``seed`` and run its expert to the end of the task's plan.

    The expert's own generator is seeded from ``seed`` too, so an episode is a pure function
    of (env config, seed, options, perturb). With ``render=False`` no images are made (fast
    checks). ``perturb`` > 0 (DART, Laskey et al. 2017): the env executes the expert's
    reach action plus smooth noise of that standard deviation (action units, x/y/z, AR(1)),
    while the episode records the expert's own action, which steers back to its plan from
    wherever the noise put the hand: the corrective labels behaviour cloning lacks.
    ``release``: the episode's privileged states give a pick's release point
    (:meth:`TabletopEnv.privileged_state`). ``drop`` > 0: each pick is, with this
    probability, made to drop its object once, early in the carry (within
    :data:`DROP_CARRY_SHARE` of it): the env executes an open grip for
    :data:`DROP_OPEN_STEPS` steps while the episode records the expert's own actions (hold
    on), waits with its hand still and open until the object lies still (recording what it
    would do were it to plan then), and then plans the pick again from where it fell (rise,
    reach, grasp, carry on): frames of an object leaving the hand and of the expert going back for
    it, which no clean demonstration shows. ``info["dropped"]`` counts the drops.
    ``drop_grip``: what the fingers do while the expert waits: ``"open"`` (they stay parted) or
    ``"closed"`` (they close again on nothing once the object has left, as after a slip, so that
    the frames show an empty closed hand beside the object; the labels are the same).
    """
    if drop_grip not in DROP_GRIPS:
        raise ValueError(f"drop_grip must be one of {DROP_GRIPS}, got {drop_grip!r}")
    wait_grip = -1.0 if drop_grip == "open" else 1.0
    obs, info = env.reset(seed=seed, options=options)
    expert = Expert(env, seed=np.random.SeedSequence([seed, 7]))
    noise_rng = np.random.default_rng([seed, 13])
    drop_rng = np.random.default_rng([seed, 17])
    noise = np.zeros(3)
    images, states, actions, phases, prims, privileged = [], [], [], [], [], []
    drop_at: dict[int, int | None] = {}  # primitive -> the carry step it drops at (None: no drop)
    carried = forced = drops = 0
    waiting, still, last_obj = False, 0, None
    while not expert.done:
        if waiting:  # the object falls and comes to rest; the hand stays, open
            action, step = expert.hold()
            executed = np.r_[0.0, 0.0, 0.0, wait_grip].astype(np.float32)
        else:
            plan = expert.plan
            action, step = expert.act()
            executed = action
            if perturb > 0:
                innovation = noise_rng.normal(size=3) * np.sqrt(1 - PERTURB_CORRELATION**2)
                noise = PERTURB_CORRELATION * noise + innovation
                executed = action.copy()
                executed[:3] = np.clip(action[:3] + perturb * noise, -1.0, 1.0)
            if drop > 0 and step.stage == "carry" and step.primitive not in drop_at:
                carry = next(s.steps for s in (plan or expert.plan).stages if s.name == "carry")
                chosen = drop_rng.random() < drop
                last = max(1, int(carry * DROP_CARRY_SHARE))
                drop_at[step.primitive] = int(drop_rng.integers(0, last)) if chosen else None
                carried = 0
            if drop_at.get(step.primitive) is not None and step.stage == "carry":
                if carried == drop_at[step.primitive]:
                    forced, drops = DROP_OPEN_STEPS, drops + 1
                    drop_at[step.primitive] = None  # once per pick
                carried += 1
        if forced:
            executed = executed.copy()
            executed[3] = -1.0  # the fingers part; the label stays the expert's (hold on)
            forced -= 1
            waiting, still, last_obj = not forced, 0, None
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
        if waiting:
            obj = env.object_pos(env.task.primitives[step.primitive].obj)
            moving = last_obj is None or np.linalg.norm(obj - last_obj) > DROP_STILL_M
            still, last_obj = (0 if moving else still + 1), obj.copy()
            if still >= 2 or expert.held >= DROP_WAIT_STEPS:
                waiting = False
                expert.replan()
    if drop > 0:
        info = {**info, "dropped": drops}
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

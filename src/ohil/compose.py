"""One-shot composition of primitives (Algorithm 1, whole) and the sliding-window baseline.

:func:`compose` watches one unsegmented demonstration, cuts it with the phase predictor
of the demonstration's embodiment, adapts one policy per segment (once, cached), and runs
them in order in the env: the robot phase predictor reads the robot's frames since the
last switch (o_t' .. o_t), is reset at every switch, and the next policy takes over when
it passes 1 - eps. A per-segment step budget stops a stuck policy; budget hits are kept
in the returned :class:`Composition` beside every decision (segments, switch times, phase
traces), so a user can inspect what the composer did with their own models and envs.

Budgets come from what the robot knows at test time only (:class:`BudgetRule`): a
multiple of the *predicted* segment's length in demo frames, times the ratio of the two
embodiments' typical primitive lengths measured on the training data. The sliding-window
baseline gets the same total, over the whole demo.

The components are plain interfaces: a streaming phase predictor (``reset``, ``step``),
an ``adapt(segment) -> policy`` function and a ``policy(obs) -> action`` callable, so any
models can be plugged in.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ohil.errors import UserError
from ohil.segment import StreamingPhase, segment

Policy = Callable[[dict], np.ndarray]
Adapter = Callable[[int, int], Policy]
"""``adapt(start, end)`` -> a policy for demo frames [start, end)."""


@dataclass(frozen=True)
class BudgetRule:
    """Robot steps a policy may take for a demo segment of ``length`` frames.

    ``ceil(multiple * speed_ratio * length)``, with ``speed_ratio`` the robot's mean
    training primitive length over the demonstrating embodiment's (1 for a robot demo);
    both lengths are recorded in the phase predictors' checkpoints, so the rule reads
    nothing a robot would not know when it watches a new video.
    """

    multiple: float = 3.0
    """Slack over the expected duration."""
    speed_ratio: float = 1.0
    """Robot primitive length / demo embodiment's primitive length (training data)."""

    def __post_init__(self) -> None:
        if not (self.multiple > 0 and self.speed_ratio > 0):
            raise UserError(
                f"budget multiple and speed ratio must be positive, got {self.multiple}, {self.speed_ratio}"
            )

    @classmethod
    def of_phases(cls, robot_phase, demo_phase, multiple: float = 3.0) -> BudgetRule:
        """The rule for a demo cut by ``demo_phase``: its speed ratio is the robot's mean training
        primitive length over the demo embodiment's (both recorded in the phase checkpoints)."""
        return cls(multiple, robot_phase.mean_train_length / demo_phase.mean_train_length)

    def __call__(self, length: int) -> int:
        return max(1, math.ceil(self.multiple * self.speed_ratio * length - 1e-9))  # 3 * 0.8 * 10 is 24.000...04


@dataclass
class Composition:
    """What the composer decided and what happened."""

    segments: list[tuple[int, int]]
    """Demo frame ranges of the primitives found in the demonstration."""
    demo_phases: np.ndarray
    switch_steps: list[int] = field(default_factory=list)
    """Robot step at which each policy handed over (or ran out of budget)."""
    switched_by_phase: list[bool] = field(default_factory=list)
    """Per segment: True if the robot phase predictor switched, False if the budget did."""
    robot_phases: list[list[float]] = field(default_factory=list)
    """Per segment, the robot phase predictor's output at every step."""
    frames: list[np.ndarray] = field(default_factory=list, repr=False)
    infos: list[dict] = field(default_factory=list, repr=False)
    success: bool = False

    @property
    def budget_hits(self) -> int:
        return sum(not s for s in self.switched_by_phase)


def _step(env, out: Composition, obs: dict, policy: Policy, record: bool):
    """One env step under ``policy``, kept in ``out``; returns (obs, truncated, info)."""
    if record:
        out.frames.append(obs["image"])
    obs, _, _, truncated, info = env.step(policy(obs))
    out.infos.append(info)
    return obs, truncated, info


def _finish(out: Composition, obs: dict, info: dict, record: bool) -> Composition:
    """Keep the last frame and the env's verdict on the whole task."""
    if record:
        out.frames.append(obs["image"])
    out.success = bool(info.get("success", False))
    return out


def compose(
    env,
    obs: dict,
    demo_frames: Sequence[np.ndarray],
    demo_phase: StreamingPhase,
    robot_phase: StreamingPhase,
    adapt: Adapter,
    eps: float = 0.03,
    budget: BudgetRule | int = BudgetRule(),
    record: bool = True,
    robot_eps: float | None = None,
    min_tail: int | None = None,
) -> Composition:
    """Run Algorithm 1 from ``obs`` (the env's current observation) to the end of the demo.

    ``budget``: a :class:`BudgetRule` (steps from each predicted segment's length) or a
    fixed number of steps per segment. ``eps`` thresholds the demo's phases,
    ``robot_eps`` (default: ``eps``) the robot's. ``min_tail``: a last segment shorter than
    this joins the one before (None: the demo predictor's calibrated ``min_tail``, as the
    segmentation table uses it, else 1). The composer never looks at the env's success;
    only the returned record does.
    """
    robot_eps = eps if robot_eps is None else robot_eps
    min_tail = int(getattr(demo_phase, "min_tail", 1)) if min_tail is None else min_tail
    seg = segment(demo_phase, demo_frames, eps, min_tail=min_tail)
    policies = [adapt(s, e) for s, e in seg.segments]  # adapt once per segment, cached
    budgets = [budget(e - s) if callable(budget) else int(budget) for s, e in seg.segments]
    out = Composition(seg.segments, seg.phases)
    step, info, truncated = 0, {}, False
    for policy, budget in zip(policies, budgets, strict=True):
        robot_phase.reset()
        phases = [robot_phase.step(obs["image"])]
        n = 0
        while phases[-1] <= 1 - robot_eps and n < budget:
            obs, truncated, info = _step(env, out, obs, policy, record)
            phases.append(robot_phase.step(obs["image"]))
            n += 1
            step += 1
            if truncated:
                break
        out.switch_steps.append(step)
        out.switched_by_phase.append(phases[-1] > 1 - robot_eps)
        out.robot_phases.append([float(p) for p in phases])
        if truncated:
            break
    return _finish(out, obs, info, record)


def sliding_window(
    env,
    obs: dict,
    demo_length: int,
    window: int,
    adapt: Adapter,
    record: bool = True,
    budget: BudgetRule | None = None,
) -> Composition:
    """The paper's baseline: at robot step t run the policy adapted on demo frames
    [d, d + window) (clipped at the end), d the demo time that robot step t maps to.

    Without ``budget`` demo time equals robot time and it runs ``demo_length`` steps (the
    paper's). With a :class:`BudgetRule` it gets the composition's total,
    ``budget(demo_length)`` steps, demo time advances ``1 / speed_ratio`` frames per step
    (the robot's typical pace), and the last window's policy runs until the total is spent.
    """
    total = demo_length if budget is None else budget(demo_length)
    ratio = 1.0 if budget is None else budget.speed_ratio
    last = max(0, demo_length - window)
    starts = [min(int(t / ratio), last) for t in range(total)]
    cache: dict[int, Policy] = {}
    out = Composition([(d, min(d + window, demo_length)) for d in sorted(set(starts))], np.zeros(0))
    info = {}
    for start in starts:
        if start not in cache:
            cache[start] = adapt(start, min(start + window, demo_length))
        obs, truncated, info = _step(env, out, obs, cache[start], record)
        if truncated:
            break
    return _finish(out, obs, info, record)


class Composer:
    """A trained learner and the phase predictors it composes with: what runs Algorithm 1 on a
    robot, ours or a user's.

    ``phases`` maps an embodiment (``robot``, ``demonstrator``) to its phase predictor (see
    :func:`ohil.models.phase.load_phase_predictor`: its ``eps``, ``embodiment`` and
    ``mean_train_length`` come from its checkpoint). :meth:`run` composes on any env whose
    ``step(action)`` returns Gymnasium's 5-tuple with observation dicts holding ``image``
    (H, W, 3) uint8 and ``state``, as the learner was trained on.
    """

    def __init__(self, learner, phases: dict):
        if "robot" not in phases:
            raise UserError("a composer needs the robot's phase predictor (it decides when to switch)")
        self.learner, self.phases = learner, dict(phases)

    @classmethod
    def load(cls, policy, robot_phase, demonstrator_phase=None) -> Composer:
        """From checkpoints or run folders: a learner (``ohil train daml`` and the like), the
        robot's phase predictor and, to compose from demonstrator videos, the demonstrator's."""
        from ohil.learners import load_learner
        from ohil.models.phase import load_phase_predictor

        learner, _ = load_learner(policy)
        phases = {"robot": load_phase_predictor(robot_phase)}
        if demonstrator_phase is not None:
            phases["demonstrator"] = load_phase_predictor(demonstrator_phase)
        for embodiment, p in phases.items():
            if p.embodiment != embodiment:
                raise UserError(
                    f"{p.checkpoint_path}: a phase predictor of the {p.embodiment}'s videos, passed as the "
                    f"{embodiment}'s; train one with `ohil train phase --embodiment {embodiment}`"
                )
        return cls(learner, phases)

    def _phase(self, embodiment: str):
        if embodiment not in self.phases:
            raise UserError(
                f"no phase predictor for {embodiment} demonstrations; load one (demonstrator_phase=...) or pass "
                f"a demo by one of {sorted(self.phases)}"
            )
        return self.phases[embodiment]

    def budget(self, demo_embodiment: str, multiple: float = 3.0) -> BudgetRule:
        """The budget rule for a demo by ``demo_embodiment`` (:meth:`BudgetRule.of_phases`)."""
        return BudgetRule.of_phases(self.phases["robot"], self._phase(demo_embodiment), multiple)

    def adapter(self, demo: dict, cache: dict | None = None, key: tuple = ()) -> Adapter:
        """``adapt(start, end)`` -> a policy for ``demo``'s frames [start, end).

        ``demo``: ``image`` (T, H, W, 3) uint8 and, for a learner that adapts on actions (a robot
        demo), ``state`` and ``action``. Adapted parameters are kept in ``cache`` (under ``key``
        and the range) so that trials on one demo adapt once; each policy starts with a fresh
        episode memory."""
        from ohil.evaluate.rollout import demo_from_arrays, policy_action
        from ohil.learners import begin_episode

        learner = self.learner
        if learner.needs_actions and not {"state", "action"} <= set(demo):
            raise UserError("this policy adapts with BC on actions: give a robot demo with state and action")
        cache = {} if cache is None else cache

        def adapt(start: int, end: int) -> Policy:
            k = (*key, start, end)
            if k not in cache:
                arrays = [demo["image"][start:end]]
                if learner.needs_actions:
                    arrays += [demo["state"][start:end], demo["action"][start:end]]
                cache[k] = learner.adapt_to(demo_from_arrays(*arrays))
            params = begin_episode(learner, cache[k])  # a fresh memory for this policy's run
            return lambda obs: policy_action(learner, params, obs)

        return adapt

    def run(
        self,
        env,
        obs: dict,
        demo: dict,
        demo_embodiment: str = "robot",
        eps: float | None = None,
        budget_multiple: float = 3.0,
        record: bool = True,
    ) -> Composition:
        """Algorithm 1 on ``env`` from ``obs``, imitating ``demo`` (see :meth:`adapter`) by
        ``demo_embodiment``. ``eps`` thresholds both phase predictors; None: each one's own
        (calibrated, else the paper's)."""
        import torch

        demo_phase, robot_phase = self._phase(demo_embodiment), self.phases["robot"]
        with torch.no_grad():
            return compose(
                env,
                obs,
                demo["image"],
                demo_phase,
                robot_phase,
                self.adapter(demo),
                demo_phase.eps if eps is None else eps,
                self.budget(demo_embodiment, budget_multiple),
                record,
                robot_phase.eps if eps is None else eps,
            )

"""Time-parameterised waypoint plans: the phase machine every scripted expert runs.

A plan is a list of :class:`Stage` s, each moving the end-effector target in a straight line
with a trapezoidal speed profile over a fixed number of control steps while holding the
gripper command. Because the mocap target moves exactly as commanded, the plan's length T
is known when it is made, and the ground-truth phase of step t is exactly (t + 1) / T.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ohil.errors import UserError

RAMP = 0.25
"""Fraction of a move spent accelerating (and again decelerating)."""


@dataclass(frozen=True)
class Stage:
    """Move from ``start`` to ``end`` in ``steps`` control steps with the gripper at ``grip``."""

    name: str
    start: np.ndarray
    end: np.ndarray
    steps: int
    grip: float
    """+1 closes the fingers, -1 opens them."""


def _profile(u: float) -> float:
    """Trapezoidal-velocity progress in [0, 1] at time fraction ``u`` in [0, 1]."""
    r = RAMP
    if u < r:
        return u * u / (2 * r * (1 - r))
    if u > 1 - r:
        return 1 - (1 - u) ** 2 / (2 * r * (1 - r))
    return (u - r / 2) / (1 - r)


def move_steps(distance: float, speed: float, action_scale: float) -> int:
    """Steps for a move of ``distance`` metres whose peak speed is ``speed`` action units."""
    peak_per_step = speed * action_scale
    return max(1, math.ceil(distance / peak_per_step / (1 - RAMP)))


class Plan:
    """A sequence of stages, followed one control step at a time."""

    def __init__(self, stages: list[Stage], action_scale: float, noise: np.ndarray | None = None):
        if not stages:
            raise UserError("a plan needs at least one stage")
        self.stages = stages
        self.action_scale = action_scale
        self.length = sum(s.steps for s in stages)
        """T: the number of control steps (and frames) of the plan."""
        self._noise = noise
        self.t = 0

    @property
    def done(self) -> bool:
        return self.t >= self.length

    @property
    def phase(self) -> float:
        """Ground-truth phase (t + 1) / T of the step about to be taken."""
        return min(self.t + 1, self.length) / self.length

    def stage_at(self, t: int) -> tuple[Stage, int]:
        for s in self.stages:
            if t < s.steps:
                return s, t
            t -= s.steps
        return self.stages[-1], self.stages[-1].steps - 1

    def setpoint(self, t: int) -> tuple[np.ndarray, Stage]:
        """Where the end-effector target should be after step ``t``."""
        stage, k = self.stage_at(t)
        p = stage.start + (stage.end - stage.start) * _profile((k + 1) / stage.steps)
        if self._noise is not None:
            p = p + self._noise[min(t, len(self._noise) - 1)]
        return p, stage

    def act(self, hand_target: np.ndarray) -> tuple[np.ndarray, float, str]:
        """The action for this step, its phase and stage name; advances the plan.

        Args:
            hand_target: the current mocap target position (3,).
        """
        if self.done:
            raise RuntimeError("the plan is finished")
        phase = self.phase
        p, stage = self.setpoint(self.t)
        delta = (p - hand_target) / self.action_scale
        action = np.r_[np.clip(delta, -1.0, 1.0), stage.grip].astype(np.float32)
        self.t += 1
        return action, phase, stage.name


def smooth_noise(rng: np.random.Generator, length: int, amplitude: float, correlation: int = 8) -> np.ndarray:
    """(length, 3) low-pass random offsets of about ``amplitude`` metres (zero mean)."""
    if amplitude <= 0:
        return np.zeros((length, 3))
    white = rng.normal(size=(length + 4 * correlation, 3))
    kernel = np.exp(-0.5 * (np.arange(-2 * correlation, 2 * correlation + 1) / correlation) ** 2)
    smooth = np.stack([np.convolve(white[:, k], kernel, mode="valid")[:length] for k in range(3)], axis=1)
    smooth /= smooth.std() + 1e-9
    return smooth * amplitude

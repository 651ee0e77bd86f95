"""How each embodiment moves: speeds, heights, dwell times and motion noise.

The robot expert (a teleoperator driving the Sawyer) is brisk and precise, at a pace that
varies from one demonstration to the next. The demonstrator (the paper's "human") follows its
own waypoints at its own, randomly slower or faster speed with small motion noise, so its
videos differ from the robot's in look and in length, as a person's do.

The robot's pace spread was fixed once, before anything was compared with it, so that the
spread of its primitive durations matches the demonstrator's (coefficient of variation of
the durations over 60 placements, measured with ``render=False``: demonstrator 0.172
pick & place, 0.183 push; robot 0.163 and 0.210 with the range below, against 0.110 and
0.141 with the earlier steady pace). Without it, time alone segments a robot video.
``ohil bench experts`` reports the spread per env (``cv_length``) and a test holds it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ohil.errors import UserError

ROBOT_PACE = (0.6, 1.0)
"""Range of the robot's per-demonstration pace factor (on peak speeds 0.95 and 0.6)."""


@dataclass(frozen=True)
class Style:
    """One episode's motion parameters (sampled per episode from the expert's generator)."""

    speed: float
    """Peak speed of free moves, in action units (<= 1)."""
    fine_speed: float
    """Peak speed near objects (descend, lift, push)."""
    hover_z: float
    """Height of the hand while moving above the table, metres."""
    carry_z: float
    """Height of the hand while carrying an object, metres."""
    close_steps: int
    """Steps spent closing the fingers on an object."""
    open_steps: int
    """Steps spent opening them to release it."""
    noise: float
    """Standard deviation of the smooth positional noise, metres."""
    jitter: float
    """Per-stage random speed factor spread (0: none)."""


def sample_style(embodiment: str, rng: np.random.Generator) -> Style:
    if embodiment == "robot":
        pace = float(rng.uniform(*ROBOT_PACE))
        return Style(
            speed=0.95 * pace,
            fine_speed=0.6 * pace,
            hover_z=0.13,
            carry_z=0.15,
            close_steps=6,
            open_steps=4,
            noise=0.0,
            jitter=0.1,
        )
    if embodiment == "demonstrator":
        pace = float(rng.uniform(0.5, 1.0))
        return Style(
            speed=pace,
            fine_speed=min(pace, 0.6) * float(rng.uniform(0.7, 1.0)),
            hover_z=float(rng.uniform(0.12, 0.18)),
            carry_z=float(rng.uniform(0.15, 0.2)),
            close_steps=int(rng.integers(5, 9)),
            open_steps=int(rng.integers(3, 7)),
            noise=0.0025,
            jitter=0.2,
        )
    raise UserError(f"unknown embodiment {embodiment!r}; choose from ('robot', 'demonstrator')")

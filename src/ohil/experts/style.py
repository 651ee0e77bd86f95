"""How each embodiment moves: speeds, heights, dwell times and motion noise.

The robot expert is brisk and steady. The demonstrator (the paper's "human") follows its
own waypoints at its own, randomly slower or faster speed with small motion noise, so its
videos differ from the robot's in look and in length, as a person's do.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
        return Style(
            speed=float(rng.uniform(0.75, 0.95)),
            fine_speed=0.6,
            hover_z=0.13,
            carry_z=0.15,
            close_steps=6,
            open_steps=4,
            noise=0.0,
            jitter=0.05,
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
    raise ValueError(f"unknown embodiment {embodiment!r}; choose from ('robot', 'demonstrator')")

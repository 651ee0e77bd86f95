"""Plans for the two primitives, from privileged state: pick & place, and push.

Each function reads the scene as it is when the primitive starts and returns the stages
of a :class:`~ohil.experts.plan.Plan`. Stage names are the phase machine's states.
"""

from __future__ import annotations

import numpy as np

from ohil.experts.plan import Stage, move_steps
from ohil.experts.style import Style
from ohil.sim import scene
from ohil.sim.env import TabletopEnv
from ohil.sim.tasks import CONTAINER_PUSH

GRASP_Z = 0.05
"""Hand height for a grasp: the 9 cm finger pads then reach 5 mm above the table."""
PUSH_Z = 0.055
RELEASE_Z = 0.11
PAD_HALF_WIDTH = 0.015
OPEN, CLOSE = -1.0, 1.0


def _speed(style: Style, base: float, rng: np.random.Generator) -> float:
    return float(np.clip(base * (1 + style.jitter * rng.uniform(-1, 1)), 0.15, 1.0))


def _move(name, a, b, speed, grip, scale) -> Stage:
    return Stage(name, a.copy(), b.copy(), move_steps(float(np.linalg.norm(b - a)), speed, scale), grip)


def _hold(name, p, steps, grip) -> Stage:
    return Stage(name, p.copy(), p.copy(), max(1, int(steps)), grip)


def pick_place_stages(env: TabletopEnv, obj: int, receptacle: str, style: Style, rng) -> list[Stage]:
    scale = env.config.action_scale
    p0 = env.hand_target()
    o = env.object_pos(obj)
    grasp = np.array([o[0] - 0.004, o[1], max(GRASP_Z, o[2] + 0.02)])
    above = np.r_[grasp[:2], style.hover_z]
    drop = env.release_point(receptacle)
    carry = np.r_[drop, style.carry_z]
    release = np.r_[drop, RELEASE_Z]
    lift = np.r_[grasp[:2], style.carry_z]
    fast, fine = _speed(style, style.speed, rng), _speed(style, style.fine_speed, rng)
    stages = []
    if p0[2] < style.hover_z - 0.02:
        up = np.r_[p0[:2], style.hover_z]
        stages.append(_move("rise", p0, up, fine, OPEN, scale))
        p0 = up
    stages += [
        _move("reach", p0, above, fast, OPEN, scale),
        _move("descend", above, grasp, fine, OPEN, scale),
        _hold("grasp", grasp, style.close_steps, CLOSE),
        _move("lift", grasp, lift, fine, CLOSE, scale),
        _move("carry", lift, carry, _speed(style, style.speed, rng), CLOSE, scale),
        _move("lower", carry, release, fine, CLOSE, scale),
        _hold("release", release, style.open_steps, OPEN),
        _move("retreat", release, np.r_[drop, style.carry_z + 0.03], fine, OPEN, scale),
    ]
    return stages


def push_direction(env: TabletopEnv, receptacle: str) -> tuple[np.ndarray, float]:
    """Unit push direction in the table plane and the distance to push."""
    start = env.receptacle_xy(receptacle)
    if receptacle == "bin":
        delta = env.bin_target() - start
        return delta / np.linalg.norm(delta), float(np.linalg.norm(delta))
    return np.array([-1.0, 0.0]), CONTAINER_PUSH


def push_stages(env: TabletopEnv, receptacle: str, style: Style, rng) -> list[Stage]:
    scale = env.config.action_scale
    r = scene.BIN if receptacle == "bin" else scene.CONTAINER
    p0 = env.hand_target()
    centre = env.receptacle_xy(receptacle)
    direction, distance = push_direction(env, receptacle)
    contact = r.half_inner + r.wall_thickness + PAD_HALF_WIDTH
    behind = centre - direction * (contact + 0.02)
    end = centre + direction * (distance - contact + 0.002)
    fast, fine = _speed(style, style.speed, rng), _speed(style, style.fine_speed, rng)
    start_top = np.r_[behind, style.hover_z]
    stages = []
    if p0[2] < style.hover_z - 0.02:
        up = np.r_[p0[:2], style.hover_z]
        stages.append(_move("rise", p0, up, fine, CLOSE, scale))
        p0 = up
    low = np.r_[behind, PUSH_Z]
    push_end = np.r_[end, PUSH_Z]
    stages += [
        _move("reach", p0, start_top, fast, CLOSE, scale),
        _move("descend", start_top, low, fine, CLOSE, scale),
        _move("push", low, push_end, _speed(style, style.fine_speed * 0.6, rng), CLOSE, scale),
        _move("retreat", push_end, push_end + np.r_[-direction * 0.02, 0.07], fine, CLOSE, scale),
    ]
    return stages

"""The simulated benchmark: primitive and compound tabletop tasks for a Sawyer in MuJoCo.

>>> from ohil import sim
>>> env = sim.make("order-fulfillment-2", embodiment="demonstrator", image_size=(64, 64))
>>> obs, info = env.reset(seed=0)

The GL backend is chosen before MuJoCo is imported (see :mod:`ohil.sim.rendering`).
"""

from __future__ import annotations

from ohil.sim.rendering import select_gl_backend

select_gl_backend()

import json  # noqa: E402
from functools import partial  # noqa: E402

from ohil.config import EnvConfig  # noqa: E402
from ohil.errors import UserError  # noqa: E402
from ohil.sim import tasks  # noqa: E402
from ohil.sim.env import TabletopEnv, TaskSampler  # noqa: E402

ENVS: dict[str, TaskSampler] = {
    "pick-place": tasks.pick_place_primitive,
    "push": tasks.push_primitive,
    "order-fulfillment-1": partial(tasks.order_fulfillment, k=1, num_objects=3),
    "order-fulfillment-2": partial(tasks.order_fulfillment, k=2, num_objects=4),
    "order-fulfillment-3": partial(tasks.order_fulfillment, k=3, num_objects=4),
    "serving-same": partial(tasks.serving, same=True),
    "serving-different": partial(tasks.serving, same=False),
}
"""Env name -> task sampler ``(rng, texture_split) -> TaskSpec``."""

PRIMITIVE_ENVS = ("pick-place", "push")
COMPOUND_ENVS = tuple(n for n in ENVS if n not in PRIMITIVE_ENVS)


def make(name: str, render_mode: str | None = "rgb_array", **options) -> TabletopEnv:
    """Make the env ``name`` (a key of :data:`ENVS`) with :class:`EnvConfig` fields as options."""
    if name not in ENVS:
        raise UserError(f"unknown env {name!r}; choose from {sorted(ENVS)}")
    try:
        config = EnvConfig(**options)
    except TypeError as err:
        fields = sorted(EnvConfig.__dataclass_fields__)
        raise UserError(f"bad option for env {name!r}: {err}; options are {fields}") from err
    return TabletopEnv(ENVS[name], config, render_mode=render_mode)


_CACHE: dict[str, TabletopEnv] = {}


def cached_make(name: str, **options) -> TabletopEnv:
    """:func:`make`, but one env per (name, options) and process, kept for reuse.

    For worker processes that run many episodes: making an env compiles the scene and opens
    a renderer, which costs far more than a reset. Callers reset before every use.
    """
    key = json.dumps([name, options], sort_keys=True, default=list)
    if key not in _CACHE:
        _CACHE[key] = make(name, **options)
    return _CACHE[key]


__all__ = ["ENVS", "PRIMITIVE_ENVS", "COMPOUND_ENVS", "TabletopEnv", "make", "cached_make", "EnvConfig"]

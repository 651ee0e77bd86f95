"""What the camera shows of the objects: their size in pixels and how much the arm hides.

Measured from the simulator's own segmentation renders: an object's *full* mask is the set of
pixels where it is the nearest geom with the arm (or the demonstrator's hand) left out of the
scene; its *visible* mask is the same with the arm in. An object is *hidden* by the fraction
of its full mask that the arm covers. Extents are the larger side of the full mask's bounding
box. ``ohil`` uses this to choose and to hold the default camera (``tests/test_env.py``).

>>> env = sim.make("pick-place"); env.reset(seed=0)
>>> [o.hidden for o in object_views(env)]
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ohil.sim.env import TabletopEnv


@dataclass(frozen=True)
class ObjectView:
    """One graspable object as the fixed camera sees it now."""

    index: int
    """The object's index in the task."""
    target: bool
    """Whether it is the target of the task's first pick & place."""
    full_pixels: int
    """Pixels the object covers with the arm left out."""
    visible_pixels: int
    """Pixels where it is seen with the arm in."""
    extent: int
    """Larger side of the full mask's bounding box, in pixels."""

    @property
    def hidden(self) -> float:
        """Fraction of the object the arm hides (1.0 for an object outside the frame)."""
        return 1.0 - self.visible_pixels / self.full_pixels if self.full_pixels else 1.0


def object_views(env: TabletopEnv, size: tuple[int, int] | None = None) -> list[ObjectView]:
    """Every object of the env's current task that is not already inside a receptacle."""
    size = tuple(size or env.config.image_size)
    full = env.segmentation(size, hide_embodiment=True)
    seen = env.segmentation(size)
    task = env.task
    target = next((p.obj for p in task.primitives if p.kind == "pick-place"), None)
    views = []
    for i in range(len(task.objects)):
        if i in task.preplaced:
            continue
        g = env.object_geom(i)
        mask = full == g
        rows, cols = np.nonzero(mask)
        extent = int(max(np.ptp(rows), np.ptp(cols)) + 1) if rows.size else 0
        views.append(ObjectView(i, i == target, int(mask.sum()), int((seen == g).sum()), extent))
    return views

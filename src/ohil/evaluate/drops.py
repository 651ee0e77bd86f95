"""What counts as a drop, for the probes that look at one (``scripts/drop_probe.py`` in rollouts,
``scripts/state_probe.py --which after-drop`` on stored demos): one set of thresholds, so that the
two score the same frames. Truth (the object's and the hand's positions) is read to choose and
score frames only, never to act.
"""

from __future__ import annotations

import numpy as np

LIFTED_M = 0.03
"""The object is up (carried) while its centre is this far above its resting height."""
DOWN_M = 0.012
"""The object is down (dropped) once its centre is this close to its resting height (the bin's
floor is 6 mm up)."""
AWAY_M = 0.04
"""The hand is away from the dropped object when farther than this from it in the table plane."""
CLOSED_BELOW = 0.6
"""The fingers count as closed while the robot state's grip opening (1: open) is below this."""


def after_drop_frames(arr: dict) -> np.ndarray:
    """Indices of a store's pick frames after a drop, before the object is lifted again, with
    the hand away from it. ``arr`` holds per-frame ``demo`` ids, ``privileged`` states (object
    xyz first, the push flag last) and robot ``state`` (hand xyz first). A drop: the object up
    :data:`LIFTED_M` above where its demo began, then back within :data:`DOWN_M`, then lifted
    again (a place, never lifted again, is not one)."""
    out = []
    pick = arr["privileged"][:, 7] < 0.5
    for d in np.unique(arr["demo"][pick]):
        rows = np.nonzero((arr["demo"] == d) & pick)[0]
        z = arr["privileged"][rows, 2]
        up = np.nonzero(z > z[0] + LIFTED_M)[0]
        if not len(up):
            continue
        down = up[0] + np.nonzero(z[up[0] :] < z[0] + DOWN_M)[0]
        again = np.nonzero(z > z[0] + LIFTED_M)[0]
        if not len(down) or not (again > down[0]).any():
            continue  # no drop (a place), or never lifted again
        window = np.arange(down[0], again[again > down[0]][0])
        hand = arr["state"][rows[window], :2]
        away = np.linalg.norm(hand - arr["privileged"][rows[window], :2], axis=1) > AWAY_M
        out.append(rows[window[away]])
    return np.concatenate(out) if out else np.zeros(0, int)

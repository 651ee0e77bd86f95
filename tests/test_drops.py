"""The probes' drop frames (``ohil.evaluate.drops``) on made-up traces."""

import numpy as np

from ohil.evaluate.drops import AWAY_M, after_drop_frames


def _demo(z: list[float], hand_x: list[float], push: bool = False) -> dict:
    n = len(z)
    privileged = np.zeros((n, 8), np.float32)
    privileged[:, 2] = z
    privileged[:, 7] = float(push)
    state = np.zeros((n, 4), np.float32)
    state[:, 0] = hand_x
    return {"privileged": privileged, "state": state}


def _store(*demos: dict) -> dict:
    out = {k: np.concatenate([d[k] for d in demos]) for k in ("privileged", "state")}
    out["demo"] = np.concatenate([np.full(len(d["state"]), i) for i, d in enumerate(demos)])
    return out


def test_after_drop_frames_are_the_waits_with_the_hand_away_and_nothing_else():
    """A drop (lifted, back down, lifted again): the frames from its landing until the next lift
    while the hand is more than AWAY_M off. A place (lifted, down, never lifted again), a demo
    never lifted, and a push's frames give none; indices are the store's own."""
    far, near = 2 * AWAY_M, AWAY_M / 2
    rest, up = 0.02, 0.06
    drop = _demo(
        z=[rest, rest, up, up, rest, rest, rest, rest, up, up],
        hand_x=[0, 0, 0, 0, far, far, near, far, 0, 0],
    )
    place = _demo(z=[rest, up, up, rest + 0.006, rest + 0.006], hand_x=[0, 0, far, far, far])
    still = _demo(z=[rest] * 4, hand_x=[far] * 4)
    push = _demo(z=[rest, up, rest, rest, up], hand_x=[far] * 5, push=True)
    store = _store(place, drop, still, push)
    offset = len(place["state"])
    np.testing.assert_array_equal(after_drop_frames(store), offset + np.array([4, 5, 7]))
    assert after_drop_frames(_store(place, still, push)).size == 0

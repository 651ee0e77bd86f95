"""How much does a perception's target estimate follow the robot state rather than the image?
On every frame before the first grasp of a store's robot pick demos (the reach: the object on
the table, the hand away from it), the target's estimate with the frame's own robot state
against the same frame with the state changed and the image not: the hand moved ``--shift-cm``
along x or y, or the fingers closed (the grip opening a closed, empty hand reads). An estimate
read from the image alone would not move. Per change: the median shift of the estimate per
coordinate (signed and absolute, cm) and, for the hand moves, the median gain (the estimate's
shift along the move over the move). With ``--which after-drop`` (a store made with ``--drop``)
the frames are instead those after a drop, before the object is lifted again, while the hand is
more than 4 cm from it (the demo's view of what the drop probe scores in a rollout), and the
estimate's own error there is reported too (truth used to score only).

    .venv/bin/python scripts/state_probe.py checkpoints/perception_slot.pt data/validation_dart_128.h5 \\
        --out results/state_probe_slot.json
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ohil.data.dataset import PrimitiveDataset
from ohil.evaluate.drops import after_drop_frames
from ohil.learners import load_learner
from ohil.provenance import script_provenance, write_result
from ohil.train.perception import frame_estimates, perception_frames, tensors

CLOSED_OPENING = 0.3
"""The robot state's grip opening (1: open) of fingers closed on nothing (measured in the sim)."""


def changes(shift_m: float) -> dict:
    """name -> a function that changes a batch's (N, 4) states (hand xyz, grip opening)."""

    def move(axis: int):
        def change(s):
            s = s.copy()
            s[:, axis] += shift_m
            return s

        return change

    def close(s):
        s = s.copy()
        s[:, 3] = CLOSED_OPENING
        return s

    return {"hand +x": move(0), "hand +y": move(1), "fingers closed": close}


@torch.no_grad()
def changed_estimates(perception, frames, idx: np.ndarray, change, chunk: int = 256) -> np.ndarray:
    """(len(idx), 3) the target's estimates with the frames' states changed by ``change``, in the
    chunks of :func:`~ohil.train.perception.frame_estimates` (the unchanged ones)."""
    out = []
    for part in np.array_split(idx, max(1, len(idx) // chunk)):
        batch = frames.take(part)
        images, _, desc, _, _ = tensors(batch)
        out.append(perception(images, torch.as_tensor(change(batch["state"])), desc)["estimate"][:, :3].numpy())
    return np.concatenate(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", help="a told perception checkpoint or run")
    ap.add_argument("store", type=Path, help="a primitive store (validation textures)")
    ap.add_argument("--shift-cm", type=float, default=5.0)
    ap.add_argument("--frames", type=int, default=2000, help="frames drawn (evenly spaced)")
    ap.add_argument("--which", choices=("reach", "after-drop"), default="reach", help="which frames (see above)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    learner, _ = load_learner(a.policy)
    frames = perception_frames(PrimitiveDataset(a.store), ("train", "valid"))
    arr = frames.arrays
    if a.which == "reach":
        keep = np.nonzero((arr["privileged"][:, 7] < 0.5) & arr["pre_grasp"])[0]
    else:
        keep = after_drop_frames(arr)
        if not len(keep):
            raise SystemExit(f"{a.store}: no frames after a drop (make the store with --drop)")
    keep = keep[np.linspace(0, len(keep) - 1, min(a.frames, len(keep))).astype(int)]
    with torch.no_grad():
        base = frame_estimates(learner.perception, frames, keep)[:, :3]
    rows = {}
    for name, change in changes(a.shift_cm / 100).items():
        s = (changed_estimates(learner.perception, frames, keep, change) - base) * 100
        row = {
            "median_shift_cm": np.median(s, 0).round(2).tolist(),
            "median_abs_shift_cm": np.median(np.abs(s), 0).round(2).tolist(),
        }
        if name.startswith("hand"):
            axis = "xy".index(name[-1])
            row["median_gain"] = round(float(np.median(s[:, axis]) / a.shift_cm), 3)
        rows[name] = row
    out = {
        **script_provenance(None, None),
        "checkpoint": a.policy,
        "store": str(a.store),
        "frames": len(keep),
        "shift_cm": a.shift_cm,
        "which": a.which,
        "changes": rows,
    }
    if a.which == "after-drop":  # the estimate's own error on those frames, in the table plane
        miss = np.linalg.norm(base[:, :2] - arr["privileged"][keep, :2], axis=1)
        near = np.linalg.norm(base[:, :2] - arr["state"][keep, :2], axis=1) < miss
        out["estimate_error_cm_median"] = round(float(np.median(miss * 100)), 2)
        out["estimate_nearer_the_hand"] = round(float(np.mean(near)), 3)
    table = "| change | shift x / y / z (median, cm) | abs shift x / y / z (median, cm) | gain along the move |\n"
    table += "| --- | --- | --- | --- |\n"
    for name, r in rows.items():
        cells = [
            " / ".join(f"{v:+.2f}" for v in r["median_shift_cm"]),
            " / ".join(f"{v:.2f}" for v in r["median_abs_shift_cm"]),
        ]
        table += f"| {name} | {cells[0]} | {cells[1]} | {r.get('median_gain', '-')} |\n"
    where = (
        "reach frames (before the first grasp)"
        if a.which == "reach"
        else "frames after a drop (before the object is lifted again, the hand away)"
    )
    if a.which == "after-drop":
        table += (
            f"\nOn those frames as they are, the target's estimate is {out['estimate_error_cm_median']} cm off (median, "
            f"table plane), nearer the hand than the object on {out['estimate_nearer_the_hand']:.0%} of them.\n"
        )
    note = (
        f"{a.policy} on {len(keep)} {where} of {a.store}'s robot pick demos: the "
        f"target's estimate with the frame's robot state changed (the hand {a.shift_cm:g} cm on, or the fingers "
        f"closed: grip opening {CLOSED_OPENING}) and its image not. An estimate read from the image alone would not move."
    )
    print(write_result(a.out, out, table, note))


if __name__ == "__main__":
    main()

"""Where does the target's depth error come from? On every frame before the first grasp of
every robot pick & place demo of a store (expert trajectories; the target stands on the table),
the target's estimate at each step of the perception against the truth:

- the first look's heat-map position, back-projected onto the target's plane;
- the second look's (the crop's expected position), back-projected alike;
- the final estimate (after the correction MLP).

Per step: the frames' median error and the median and 90th percentile of the per-demo |bias|,
per coordinate, in cm; and, in image pixels, how the second look's error depends on where the
true point lies in its crop (``slope``: the least-squares slope of the error on the true
point's offset from the crop's centre; -1 means the second look returns its crop's centre
whatever the crop shows, 0 that it follows the point). Truth is used to score only.

    .venv/bin/python scripts/second_look_probe.py checkpoints/perception.pt data/validation_dart.h5 \
        --out results/second_look_probe.json

Several ``POLICY=STORE`` pairs may be given (a 128x128 body reads a 128x128 store); a training
store shows whether the error is the textures' (``--max-frames`` keeps the first demos).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ohil.data.dataset import PrimitiveDataset
from ohil.learners import load_learner
from ohil.provenance import script_provenance, write_result
from ohil.train.perception import perception_frames, tensors

STEPS = ("first look", "second look", "final")


@torch.no_grad()
def probe(policy: str, store: Path, max_frames: int = 0) -> dict:
    learner, _ = load_learner(policy)
    p = getattr(learner, "perception", None)
    if p is None or not p.config.refine:
        raise SystemExit(f"{policy}: a perception body with a second look (--refine) is needed")
    frames = perception_frames(PrimitiveDataset(store), ("train", "valid"))
    a = frames.arrays
    keep = np.nonzero((a["privileged"][:, 7] < 0.5) & a["pre_grasp"])[0]
    if max_frames and len(keep) > max_frames:  # whole demos, in the store's order
        keep = keep[a["demo"][keep] <= a["demo"][keep[max_frames]]]
    if not len(keep):
        raise SystemExit(f"{store}: no pick & place frames before a grasp")
    est = {s: [] for s in STEPS}
    centre, crop_uv, true_uv = [], [], []
    for part in np.array_split(keep, max(1, len(keep) // 256)):
        images, states, desc, priv, _ = tensors(frames.take(part))
        out = p(images, states, desc)
        z = p.plane_heights(desc)
        k = p.config.refine_points
        est["first look"].append(p.back_project(out["uv"], z)[:, 0].numpy())
        point = torch.cat([out["crop_uv"], out["uv"][:, k:]], 1)
        est["second look"].append(p.back_project(point, z)[:, 0].numpy())
        est["final"].append(out["estimate"][:, :3].numpy())
        centre.append(out["crop_centres"][:, 0].numpy())
        crop_uv.append(out["crop_uv"][:, 0].numpy())
        true_uv.append(p.project(p.label_points(priv, desc))[:, 0].numpy())
    truth, demo = a["privileged"][keep, :3], a["demo"][keep]
    demos = np.unique(demo)
    row = {"policy": policy, "store": str(store), "texture_split": PrimitiveDataset(store).attrs.get("texture_split")}
    row["demos"], row["frames"] = len(demos), len(keep)
    for s in STEPS:
        err = (np.concatenate(est[s]) - truth) * 100
        bias = np.abs(np.array([err[demo == d].mean(0) for d in demos]))
        row[s] = {
            "median_cm": np.median(np.abs(err), 0).round(3).tolist(),
            "bias_median_cm": np.median(bias, 0).round(3).tolist(),
            "bias_p90_cm": np.percentile(bias, 90, 0).round(3).tolist(),
        }
    centre, crop_uv, true_uv = (np.concatenate(v) for v in (centre, crop_uv, true_uv))
    offset, err_px = true_uv - centre, crop_uv - true_uv
    row["second_look_px"] = {
        "median_px": np.median(np.abs(err_px), 0).round(3).tolist(),
        "crop_centre_median_px": np.median(np.abs(offset), 0).round(3).tolist(),
        "slope": [round(float(np.polyfit(offset[:, i], err_px[:, i], 1)[0]), 3) for i in range(2)],
    }
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("pairs", nargs="+", help="POLICY=STORE, or POLICY STORE for one pair")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument(
        "--max-frames", type=int, default=0, help="about this many frames of each store, whole demos (0: all)"
    )
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    pairs = [tuple(x.split("=", 1)) for x in a.pairs] if all("=" in x for x in a.pairs) else [tuple(a.pairs)]
    if any(len(pair) != 2 for pair in pairs):
        raise SystemExit("give POLICY STORE, or POLICY=STORE pairs")
    rows = [probe(policy, Path(store), a.max_frames) for policy, store in pairs]
    lines = [
        "| policy | store | step | frames: x/y/z median cm | per-demo |bias| x/y/z median (p90) cm |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        for s in STEPS:
            med = "/".join(f"{v:.2f}" for v in r[s]["median_cm"])
            bias = " / ".join(
                f"{m:.2f} ({q:.2f})" for m, q in zip(r[s]["bias_median_cm"], r[s]["bias_p90_cm"], strict=True)
            )
            lines.append(f"| {Path(r['policy']).name} | {Path(r['store']).name} | {s} | {med} | {bias} |")
    lines += [
        "",
        "| policy | store | second look's error u/v median px | its crop centre's | slope on the offset in the crop u/v |",
        "| --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        s = r["second_look_px"]
        lines.append(
            f"| {Path(r['policy']).name} | {Path(r['store']).name} | {'/'.join(f'{v:.2f}' for v in s['median_px'])} | "
            f"{'/'.join(f'{v:.2f}' for v in s['crop_centre_median_px'])} | {'/'.join(f'{v:.2f}' for v in s['slope'])} |"
        )  # fmt: skip
    note = (
        "Frames before the first grasp of the stores' robot pick & place demos; each step's target position "
        "back-projected onto the target's plane (the final one is the body's estimate). Slope -1: the second look "
        "returns its crop's centre whatever the crop shows; 0: it follows the point."
    )
    result = {**script_provenance(None, None), "rows": rows}
    print(write_result(Path(a.out), result, "\n".join(lines) + "\n", note))


if __name__ == "__main__":
    main()

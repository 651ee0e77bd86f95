"""Does the perception keep the target through the reach? Every frame before the first grasp
of every robot pick & place demo of some stores (expert trajectories, so the arm moves and
covers the scene as it does in a trial, but the perception does not steer it), the target's
estimate against the truth. Per store: the share of frames more than ``--miss-cm`` off on the
table, the demos with any such frame, and those with one among the last ``--last`` frames
before the grasp (where a wrong estimate becomes a wrong grasp). Truth is used to score only.

    .venv/bin/python scripts/reach_probe.py checkpoints/perception.pt data/validation_dart.h5 \
        data/test_dart.h5 --out results/reach_probe.json

``data/test_dart.h5``: ``ohil generate primitives --preset quickstart --split test --perturb 0.3
--out data/test_dart.h5`` (the validation store's counts on test textures). The validation
store also chose the perception's ``best.pt``, so its row is slightly in the perception's favour.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from ohil.data.dataset import PrimitiveDataset
from ohil.learners import load_learner
from ohil.provenance import script_provenance, write_result
from ohil.train.perception import frame_estimates, perception_frames, tensors


@torch.no_grad()
def reach_errors(learner, store: Path, track: float = 0.0) -> list[np.ndarray]:
    """Per pick demo, (T_reach, 3) the target's signed error in cm on its frames before the
    grasp; with ``track`` > 0 each demo's frames are read in order by one episode that follows
    its points (``--track``), else all at once."""
    from ohil.learners import begin_episode

    frames = perception_frames(PrimitiveDataset(store), ("train", "valid"))
    a = frames.arrays
    keep = np.nonzero((a["privileged"][:, 7] < 0.5) & a["pre_grasp"])[0]
    demo = a["demo"][keep]
    est = []
    if track:
        learner.track_sd = track
        for d in np.unique(demo):
            rows = keep[demo == d]
            images, states, desc, _, _ = tensors(frames.take(rows))
            episode = begin_episode(learner, learner.adapt_to(None, desc[0].numpy()))
            est += [learner.explain(episode, images[i : i + 1], states[i : i + 1])["estimate"][:, :3].numpy()
                    for i in range(len(rows))]  # fmt: skip
    else:
        est = [frame_estimates(learner.perception, frames, keep)[:, :3]]
    err = (np.concatenate(est) - a["privileged"][keep, :3]) * 100
    return [err[demo == d] for d in np.unique(demo)]


def summary(per_demo: list[np.ndarray], miss_cm: float, last: int) -> dict:
    miss = [np.linalg.norm(e[:, :2], axis=1) > miss_cm for e in per_demo]
    frames = np.concatenate(miss)
    bias = np.abs(np.array([e.mean(0) for e in per_demo]))
    return {
        "demos": len(per_demo),
        "frames": int(len(frames)),
        "frames_missed": int(frames.sum()),
        "demos_with_a_miss": int(sum(m.any() for m in miss)),
        "demos_missed_near_the_grasp": int(sum(m[-last:].any() for m in miss)),
        "demo_bias_median_cm": np.median(bias, 0).round(3).tolist(),
        "demo_bias_p90_cm": np.percentile(bias, 90, 0).round(3).tolist(),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", help="a told perception checkpoint or run")
    ap.add_argument("stores", nargs="+", type=Path, help="primitive stores (one per texture split)")
    ap.add_argument("--miss-cm", type=float, default=3.0)
    ap.add_argument("--last", type=int, default=5, help="frames before the grasp that count as near it")
    ap.add_argument("--track", type=float, default=0.0, help="follow the points within each demo (image pixels)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    learner, _ = load_learner(a.policy)
    rows, lines = {}, []
    for store in a.stores:
        ds = PrimitiveDataset(store)
        split = ds.attrs.get("texture_split", "?")
        s = {"texture_split": split, **summary(reach_errors(learner, store, a.track), a.miss_cm, a.last)}
        rows[str(store)] = s
        bias = " / ".join(
            f"{m:.2f} ({p:.2f})" for m, p in zip(s["demo_bias_median_cm"], s["demo_bias_p90_cm"], strict=True)
        )
        lines.append(
            f"| {store.name} | {split} | {s['demos']} | {s['frames_missed']} / {s['frames']} "
            f"({100 * s['frames_missed'] / s['frames']:.1f}%) | {s['demos_with_a_miss']} | "
            f"{s['demos_missed_near_the_grasp']} | {bias} |"
        )  # fmt: skip
    result = {
        **script_provenance(None, None), "policy": a.policy, "track_sd": a.track, "miss_cm": a.miss_cm,
        "last": a.last, "stores": rows,
    }  # fmt: skip
    head = (
        f"| store | textures | pick demos | reach frames more than {a.miss_cm:g} cm off | demos with such a frame | "
        f"of them in the last {a.last} frames before the grasp | per-demo target |bias| x/y/z median (p90) cm |\n"
        "| --- | --- | --- | --- | --- | --- | --- |\n"
    )
    tracked = f", following its points (--track {a.track:g})" if a.track else ""
    note = (
        f"`{a.policy}`{tracked} on the frames before the first grasp of every robot pick & place demo (expert trajectories, "
        "DART noise), its target estimate against the truth."
    )
    print(write_result(Path(a.out), result, head + "\n".join(lines) + "\n", note))


if __name__ == "__main__":
    main()

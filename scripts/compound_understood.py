"""What the one-shot learner took from each segment of a compound demonstration.

    .venv/bin/python scripts/compound_understood.py data/order-fulfillment-3_test.h5 task_000002 \
        --embodiment robot --out results/compound_one_shot/understood

For each true segment of the task's demo (the segmentation table scores the predicted ones;
here the true boundaries isolate the learner), the learner adapts on the segment's frames and
a PNG puts the frames its encoder reads beside the heat maps that the adapted perception gives
on the segment's own first frame, with its estimates (crosses) and the stored true positions
(circles, read for the picture only). Prints each segment's target error there (cm).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main() -> None:
    import h5py
    import torch

    from ohil.evaluate.perception_video import write_understanding_png
    from ohil.evaluate.primitives import _seen, observation_tensors
    from ohil.evaluate.rollout import demo_from_arrays
    from ohil.learners import begin_episode, load_learner

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("data", type=Path)
    ap.add_argument("task")
    ap.add_argument("--embodiment", default="robot", choices=("robot", "demonstrator"))
    ap.add_argument("--policy", default="checkpoints/one_shot_encoder.pt")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    learner, _ = load_learner(a.policy)
    a.out.mkdir(parents=True, exist_ok=True)
    with h5py.File(a.data, "r") as f:
        g = f[f"data/{a.task}/{a.embodiment}"]
        images, states, truth = g["obs/image"][:], g["obs/state"][:], g["obs/privileged"][:]
        bounds = json.loads(g.attrs["boundaries"])
    for k, (start, end) in enumerate(bounds):
        episode = begin_episode(learner, learner.adapt_to(demo_from_arrays(images[start:end])))
        with torch.no_grad():
            out = learner.explain(episode, *observation_tensors({"image": images[start], "state": states[start]}))
        seen = _seen(out, truth[start], out["action"][0].numpy())
        error = (seen["estimate"][:3] - truth[start][:3]) * 100
        path = a.out / f"{a.data.stem}_{a.task}_{a.embodiment}_p{k + 1}_understood.png"
        write_understanding_png(path, images[start:end], images[start], seen, learner)
        print(f"{path}: segment [{start}, {end}), target error x y z {np.round(error, 1)} cm")


if __name__ == "__main__":
    main()

"""How the receptacle verifier's rule settings choose, on first frames of two-container scenes.

For a body with a verifier (``ohil train verifier``) and a two-container scene store (``ohil
generate scenes --layout containers``, validation textures: a store other than the one that
chose the verifier's ``best.pt``), every first frame's receptacle map peaks are scored as a
rollout scores them (:func:`ohil.models.verifier.choose`), for each setting of the rule: how
many peaks compete (``candidates``), how far apart they must be (``separation``, map pixels)
and the weight of the map's own logit (``beta``). A choice is right when it lies within
:data:`ohil.train.verifier.NEAR_PX` of the named container's true centre (truth scores only).
The map's own peak is the baseline.

    .venv/bin/python scripts/verifier_probe.py checkpoints/perception_verifier.pt \
        data/container_scenes_validation_seed3_128.h5 --out results/verifier_probe.json
"""

from __future__ import annotations

import argparse
import itertools
from pathlib import Path

import torch

SEPARATIONS = (2, 3, 4, 6)
CANDIDATES = (3, 5)
BETAS = (0.0, 0.5, 1.0, 2.0)


@torch.no_grad()
def probe(policy: str, store: str) -> dict:
    from ohil.data.scenes import read_scenes
    from ohil.learners import load_learner
    from ohil.models.images import images_to_tensor
    from ohil.models.verifier import map_peaks
    from ohil.train.verifier import NEAR_PX

    learner, _ = load_learner(policy)
    if getattr(learner, "verifier", None) is None:
        raise SystemExit(f"{policy}: a body without a receptacle verifier (`ohil train verifier` adds one)")
    scenes = read_scenes(store)
    if scenes["layout"] != "containers":
        raise SystemExit(f"{store}: {scenes['layout']} scenes; the probe reads two-container scenes")
    body, verifier = learner.perception.eval(), learner.verifier.eval()
    size = body.config.image_size
    near = NEAR_PX * size[0] / 128
    n = len(scenes["centre"])
    rows = {key: 0 for key in itertools.product(SEPARATIONS, CANDIDATES, BETAS)}
    top = 0
    for j in range(0, n, 64):
        images = images_to_tensor(scenes["image"][j : j + 64])
        context = torch.as_tensor(scenes["descriptor"][j : j + 64])
        maps = body.heatmap_logits(images, context)[:, 1]
        xy = torch.as_tensor(scenes["centre"][j : j + 64]).float()
        named = body.project(torch.cat([xy, torch.full((len(xy), 1), body.config.receptacle_z)], -1))
        for sep, count in itertools.product(SEPARATIONS, CANDIDATES):
            points, values = map_peaks(maps, size, count, sep)
            scores = verifier.score(images, points, context)
            right = (points - named[:, None]).norm(dim=-1) < near  # (N, count)
            if sep == SEPARATIONS[0] and count == CANDIDATES[0]:
                top += int(right[:, 0].sum())
            for beta in BETAS:
                chosen = (scores + beta * values).argmax(-1)
                rows[(sep, count, beta)] += int(right[torch.arange(len(chosen)), chosen].sum())
    return {
        "scenes": n,
        "map_peak_right": top,
        "settings": [{"separation": s, "candidates": c, "beta": b, "right": r} for (s, c, b), r in rows.items()],
    }


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("policy")
    ap.add_argument("store")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    result = probe(a.policy, a.store)
    n = result["scenes"]
    head = [
        "| separation (map pixels) | candidates | beta | choice right | share |",
        "| --- | --- | --- | --- | --- |",
    ]
    for row in result["settings"]:
        head.append(
            f"| {row['separation']} | {row['candidates']} | {row['beta']:g} | {row['right']} | {row['right'] / n:.1%} |"
        )
    note = (
        f"{n} first frames of `{a.store}`; the map's own peak is on the named container in "
        f"{result['map_peak_right']} ({result['map_peak_right'] / n:.1%}). A choice is right within 8 pixels "
        "(of a 128-pixel frame) of the named container's true centre."
    )
    out = {**script_provenance(None), "policy": a.policy, "store": a.store, **result}
    write_result(a.out, out, "\n".join(head), note)


if __name__ == "__main__":
    main()

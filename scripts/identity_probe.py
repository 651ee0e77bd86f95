"""Does the perception find the right object? The first frame of many fresh pick & place
scenes (no rollout: a reset, one image), each scored by how far the target estimate lies
from the true target. An estimate more than ``--miss-cm`` off on the table is counted as
a *miss* (the heat map on another object, or on none): the wrong-object failures of the
closed loop start here, and a first frame costs a render instead of an episode, so many
more scenes can be scored than closed-loop trials. Truth is used to score only.

    .venv/bin/python scripts/identity_probe.py checkpoints/perception.pt --split validation --seed 1 \
        --scenes 600 --out results/identity_probe_validation.json

``--episode`` perceives the frame as a rollout's first (``begin``: an episode memory), so that a
body's verifiers and locators run and the estimate is what its controller acts on (a target
locator's held point); without it, the body's own per-frame estimate.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ohil import sim
from ohil.evaluate.primitives import env_options, observation_tensors, release_point
from ohil.learners import load_learner
from ohil.learners.conditioned import colour_stats, task_descriptor
from ohil.provenance import script_provenance, write_result
from ohil.seeds import derive_seed
from ohil.sim.visibility import object_views

PROBE_STREAM = 9041
"""Seed stream of the probes' scenes, apart from the evaluation's subtasks (scripts/slot_probe.py
reads the same stream at a seed of its own)."""

ON_OBJECT_M = 0.03
"""A release point this near an object already inside lands on it."""
COLOUR_BINS = ((0.0, 0.2), (0.2, 0.3), (0.3, 0.4), (0.4, 10.0))


def probe(policy: str, split: str, seed: int, scenes: int, miss_cm: float, episode: bool = False) -> list[dict]:
    learner, ckpt = load_learner(policy)
    if "task" not in learner.reads or not hasattr(learner, "explain"):
        raise SystemExit(f"{policy}: a told perception body is needed (kind {learner.kind!r})")
    env = sim.make("pick-place", embodiment="robot", **env_options(ckpt, split))
    releases = release_point(learner)
    out = []
    for i in tqdm(range(scenes), desc="identity probe", unit="scene"):
        rng = np.random.default_rng(derive_seed(seed, PROBE_STREAM, i))
        spec = sim.ENVS["pick-place"](rng, split)
        obs, _ = env.reset(seed=derive_seed(seed, PROBE_STREAM, i, 1), options={"task": spec})
        params = learner.adapt_to(None, task_descriptor(spec))
        if episode:
            params = learner.begin(params)
        image, state = observation_tensors(obs)
        with torch.no_grad():
            full = learner.explain(params, image, state)["estimate"][0].numpy()
        privileged = env.privileged_state(release=releases)
        est, truth = full[:3], privileged[:3]
        # the receptacle, in a two-container scene (the other container its distractor)
        rec_err = (full[3:5] - privileged[3:5]) * 100 if spec.layout == "containers" else None
        # a bin's release point (a body that estimates it), with what is already in the bin
        release_err = (full[3:5] - privileged[3:5]) * 100 if spec.layout == "bin" and releases else None
        target = spec.primitives[0].obj
        colour = np.array([colour_stats(o.texture) for o in spec.objects])
        others = [j for j in range(len(spec.objects)) if j != target]
        xy = env.placement.objects[:, :2]
        nearest = int(others[np.argmin(np.linalg.norm(xy[others] - est[:2], axis=1))]) if others else None
        err = (est - truth) * 100
        miss = bool(np.linalg.norm(err[:2]) > miss_cm)
        hidden = next(v.hidden for v in object_views(env) if v.target)
        out.append({
            "scene": i,
            "objects": len(spec.objects),
            "error_cm": err.round(3).tolist(),
            "miss": miss,
            "target_hidden": round(float(hidden), 3),
            "on_other_object": bool(miss and nearest is not None and np.linalg.norm(xy[nearest] - est[:2]) < 0.03),
            "colour_distance": float(np.min(np.linalg.norm(colour[others] - colour[target], axis=1))) if others else None,
            "family": int(spec.objects[target].texture // 150),
            "receptacle_error_cm": None if rec_err is None else rec_err.round(3).tolist(),
            "receptacle_miss": None if rec_err is None else bool(np.linalg.norm(rec_err) > miss_cm),
            "objects_in_bin": len(spec.preplaced) if spec.layout == "bin" else None,
            "release_error_cm": None if release_err is None else release_err.round(3).tolist(),
            "release_miss": None if release_err is None else bool(np.linalg.norm(release_err) > miss_cm),
            # what a miss costs: a release onto an object already in the bin (a free spot is as good as the rule's)
            "release_on_object": None if release_err is None else bool(any(
                np.linalg.norm(full[3:5] - env.object_pos(j)[:2]) < ON_OBJECT_M for j in spec.preplaced)),
        })  # fmt: skip
    return out


HIDDEN = 0.25
"""A target the arm hides by more than this share is counted apart: the first frame cannot show it."""


def summary(records: list[dict]) -> dict:
    seen = [r for r in records if r["target_hidden"] <= HIDDEN]
    containers = [r for r in records if r.get("receptacle_miss") is not None]
    bins = [r for r in records if r.get("release_miss") is not None]
    return {**_summary(seen), "hidden_scenes": len(records) - len(seen),
            "hidden_misses": sum(r["miss"] for r in records if r["target_hidden"] > HIDDEN),
            "container_scenes": len(containers),
            "receptacle_misses": sum(r["receptacle_miss"] for r in containers),
            "release_by_objects_in_bin": {
                str(n): {"scenes": sum(r["objects_in_bin"] == n for r in bins),
                         "misses": sum(r["release_miss"] for r in bins if r["objects_in_bin"] == n),
                         "on_object": sum(r["release_on_object"] for r in bins if r["objects_in_bin"] == n)}
                for n in sorted({r["objects_in_bin"] for r in bins})}}  # fmt: skip


def _summary(records: list[dict]) -> dict:
    err = np.abs(np.array([r["error_cm"] for r in records]))
    hit = ~np.array([r["miss"] for r in records])
    by_colour = {}
    for lo, hi in COLOUR_BINS:
        sel = [r for r in records if r["colour_distance"] is not None and lo <= r["colour_distance"] < hi]
        by_colour[f"{lo}-{hi}"] = {"scenes": len(sel), "misses": sum(r["miss"] for r in sel)}
    return {
        "scenes": len(records),
        "misses": int((~hit).sum()),
        "miss_rate": float((~hit).mean()),
        "on_other_object": sum(r["on_other_object"] for r in records),
        "hit_median_abs_cm": np.median(err[hit], 0).round(3).tolist() if hit.any() else None,
        "by_colour_distance": by_colour,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", nargs="+", help="told perception checkpoints or runs")
    ap.add_argument("--split", default="validation", choices=("validation", "test"))
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--scenes", type=int, default=600)
    ap.add_argument("--miss-cm", type=float, default=3.0)
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--episode", action="store_true", help="the frame as a rollout's first (verifiers, locators)")
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    rows, lines = {}, []
    for policy in a.policy:
        records = probe(policy, a.split, a.seed, a.scenes, a.miss_cm, a.episode)
        rows[policy] = {"summary": summary(records), "scenes": records}
        s = rows[policy]["summary"]
        bins = ", ".join(f"{v['misses']}/{v['scenes']}" for v in s["by_colour_distance"].values())
        med = "/".join(f"{v:.2f}" for v in s["hit_median_abs_cm"]) if s["hit_median_abs_cm"] else "-"
        lines.append(
            f"| {policy} | {a.split} | {a.seed} | {s['hidden_misses']}/{s['hidden_scenes']} | {s['scenes']} | {s['misses']} ({100 * s['miss_rate']:.1f}%) | "
            f"{s['on_other_object']} | {bins} | {med} | {s['receptacle_misses']}/{s['container_scenes']} | "
            + (
                ", ".join(
                    f"{v['misses']} ({v['on_object']} on an object)/{v['scenes']}"
                    for v in s["release_by_objects_in_bin"].values()
                )
                or "-"
            )
            + " |"
        )
    result = {
        **script_provenance(a.seed, None), "split": a.split, "miss_cm": a.miss_cm, "episode": a.episode, "policies": rows
    }  # fmt: skip
    head = (
        f"| policy | split | seed | hidden by the arm: missed / scenes | target seen: scenes | target missed (> {a.miss_cm:g} cm on the table) | of them on another object | "
        "missed by colour distance to the most alike object 0-0.2, 0.2-0.3, 0.3-0.4, > 0.4 | "
        f"x/y/z median error of the rest (cm) | two-container scenes: receptacle missed (> {a.miss_cm:g} cm) | "
        "bin scenes: release point missed (of them on an object already inside) / scenes, with 0, 1, 2 objects "
        "inside (a release-point body; two inside leave two free spots, and the other one counts as a miss) |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    note = (
        "First frames of fresh pick & place scenes (a reset, no rollout), the target's estimate against the truth. "
        f"Scenes whose target the arm hides by more than {HIDDEN:.0%} are counted apart; the rest of the columns "
        "are the scenes whose target is seen."
        + (
            " Each frame perceived as a rollout's first (`--episode`): the body's verifiers and locators run, and the "
            "estimate is what its controller acts on."
            if a.episode
            else ""
        )
    )
    print(write_result(Path(a.out), result, head + "\n".join(lines) + "\n", note))


if __name__ == "__main__":
    main()

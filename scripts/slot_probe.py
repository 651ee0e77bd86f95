"""Where does a release-point body put a bin pick's object? The first frame of fresh pick &
place scenes whose bin already holds objects (a reset, one image), the perception's slot head
against the spots the placement filled: an occupied spot called free (a missed object), a free
spot called full, and whether the release point lands on an object already inside; then the
same release rule on the estimated centre with the true occupancy, which separates the slot
head's part in those releases from the centre's. Truth is used to score only.

    .venv/bin/python scripts/slot_probe.py checkpoints/perception_release.pt --split validation --seed 3 \
        --scenes 250 --out results/slot_probe_release.json

``--split train`` scores new scenes on the textures the body trained on: the gap to validation's
is what the slot head has not learnt to carry to new textures.
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from identity_probe import ON_OBJECT_M, PROBE_STREAM  # the same scenes at a seed, scored alike
from tqdm import tqdm

from ohil import sim
from ohil.data import store
from ohil.evaluate.primitives import env_options, observation_tensors
from ohil.learners import load_learner
from ohil.learners.conditioned import task_descriptor
from ohil.models.perception import release_rule
from ohil.provenance import script_provenance, write_result
from ohil.seeds import derive_seed
from ohil.train.bc import occupied_slots


def probe(policy: str, split: str, seed: int, scenes: int) -> list[dict]:
    learner, ckpt = load_learner(policy)
    perception = getattr(learner, "perception", None)
    if perception is None or not perception.config.release_slots:
        raise SystemExit(f"{policy}: a release-point perception body is needed (`train conditioned --release-point`)")
    env = sim.make("pick-place", embodiment="robot", **env_options(ckpt, split))
    out, i = [], 0
    bar = tqdm(total=scenes, desc="slot probe", unit="scene")
    while len(out) < scenes:
        spec = sim.ENVS["pick-place"](np.random.default_rng(derive_seed(seed, PROBE_STREAM, i)), split)
        i += 1
        if spec.layout != "bin" or not spec.preplaced:
            continue
        obs, _ = env.reset(seed=derive_seed(seed, PROBE_STREAM, i - 1, 1), options={"task": spec})
        params = learner.adapt_to(None, task_descriptor(spec))
        image, state = observation_tensors(obs)
        with torch.no_grad():
            est = perception(image, state, params["context"])
        truth = occupied_slots(spec, store.placement_to_json(env.placement))
        called = (est["slot_logits"][0] > 0).numpy()
        inside = [env.object_pos(j)[:2] for j in spec.preplaced]
        release = est["estimate"][0, 3:5].numpy()
        with torch.no_grad():
            ruled = release_rule(
                est["centre"][:, 3:5], torch.as_tensor(truth)[None], state[:, :2], perception.config.release_slots
            )[0].numpy()
        centre = env.receptacle_xy(spec.primitives[0].receptacle)
        out.append({
            "scene": i - 1,
            "objects_in_bin": len(spec.preplaced),
            "occupied": truth.tolist(),
            "slot_logits": est["slot_logits"][0].numpy().round(2).tolist(),
            "bin_said": bool(est["bin_logit"][0] > 0),
            "missed_objects": int((truth & ~called).sum()),
            "free_called_full": int((~truth & called).sum()),
            "centre_error_cm": round(float(np.linalg.norm(est["centre"][0, 3:5].numpy() - centre) * 100), 3),
            "on_object": bool(any(np.linalg.norm(release - p) < ON_OBJECT_M for p in inside)),
            "on_object_with_true_occupancy": bool(any(np.linalg.norm(ruled - p) < ON_OBJECT_M for p in inside)),
        })  # fmt: skip
        bar.update()
    bar.close()
    return out


def summary(records: list[dict]) -> dict:
    by = {}
    for n in sorted({r["objects_in_bin"] for r in records}):
        rs = [r for r in records if r["objects_in_bin"] == n]
        on = [r for r in rs if r["on_object"]]
        by[str(n)] = {
            "scenes": len(rs),
            "a_missed_object": sum(r["missed_objects"] > 0 for r in rs),
            "a_free_spot_called_full": sum(r["free_called_full"] > 0 for r in rs),
            "on_object": len(on),
            "on_object_with_a_missed_object": sum(r["missed_objects"] > 0 for r in on),
            "on_object_bin_not_said": sum(not r["bin_said"] for r in on),
            "on_object_with_true_occupancy": sum(r["on_object_with_true_occupancy"] for r in rs),
        }
    return by


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("policy", help="a release-point perception checkpoint or run")
    ap.add_argument(
        "--split", default="validation", choices=("train", "validation", "test"),
        help="the scenes' textures (train: new scenes, on the textures the body trained on)",
    )  # fmt: skip
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--scenes", type=int, default=250, help="bin scenes with objects inside")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(a.threads)
    records = probe(a.policy, a.split, a.seed, a.scenes)
    s = summary(records)
    lines = [
        f"| {a.policy} | {a.split} | {a.seed} | {n} | {v['scenes']} | {v['a_missed_object']} | "
        f"{v['a_free_spot_called_full']} | {v['on_object']} | {v['on_object_with_a_missed_object']} | "
        f"{v['on_object_bin_not_said']} | {v['on_object_with_true_occupancy']} |"
        for n, v in s.items()
    ]
    head = (
        "| policy | split | seed | objects in the bin | scenes | slot head missed an object | called a free spot full | "
        "release point on an object | of them with a missed object | of them with the bin not said | "
        "the rule on the estimated centre with the true occupancy: on an object |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    note = (
        "First frames of fresh pick & place scenes whose bin holds objects already (a reset, no rollout). A release "
        f"point within {ON_OBJECT_M * 100:g} cm of an object inside lands on it. The last column applies the release "
        "rule to the perception's estimated centre with the placement's true occupancy: what is left when the slot "
        "head is right."
    )
    result = {**script_provenance(a.seed, None), "split": a.split, "policy": a.policy, "summary": s, "scenes": records}
    print(write_result(Path(a.out), result, head + "\n".join(lines) + "\n", note))


if __name__ == "__main__":
    main()

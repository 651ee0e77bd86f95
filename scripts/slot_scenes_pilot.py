"""Pilot: does the slot head learn from many fresh scenes what it does not from the demos? The
slot head decides on an episode's first frame alone (the body holds the release point), and which
spots hold objects is a property of the scene, not of the demo; so its training frames need no
expert episode: a reset and a render each. This pilot renders the first frames of many fresh bin
scenes on the *training* textures, caches what a frozen release-point body's slot window reads of
each spot there (its trunk's maps, detached, around each spot's object middle, at the body's own
estimate of the bin's centre), trains a fresh window head on the cache, and writes the body with
that head (runs/, not a kept checkpoint) for ``scripts/slot_probe.py`` to score on validation.

    .venv/bin/python scripts/slot_scenes_pilot.py render --body checkpoints/perception_release.pt \
        --scenes 3000 --shard 0 --num-shards 2 --out runs/slot_scenes
    .venv/bin/python scripts/slot_scenes_pilot.py train --body checkpoints/perception_release.pt \
        --cache runs/slot_scenes --out runs/slot_scenes/body.pt
"""

from __future__ import annotations

import argparse
import dataclasses
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F
from tqdm import tqdm

from ohil import sim
from ohil.checkpoints import atomic_save
from ohil.config import to_dict
from ohil.data import store
from ohil.evaluate.primitives import env_options, observation_tensors
from ohil.learners import load_learner
from ohil.learners.conditioned import task_descriptor
from ohil.learners.perception import PerceiveActPolicy
from ohil.provenance import provenance
from ohil.seeds import derive_seed
from ohil.train.bc import occupied_slots

SCENE_STREAM = 9077
"""Seed stream of the pilot's training scenes (apart from the probes' and the data's)."""


def windowed(perception, window: int):
    """A copy of ``perception``'s config with a slot window of ``window`` (and no other slot head)."""
    return dataclasses.replace(perception.config, slot_window=window, slot_crop=0)


def render(a) -> None:
    learner, ckpt = load_learner(a.body)
    body = learner.perception
    probe = type(body)(windowed(body, a.window))  # the same trunk; only its slot features are read
    probe.load_state_dict({k: v for k, v in body.state_dict().items() if not k.startswith("slot_head.")}, strict=False)
    probe.eval()
    env = sim.make("pick-place", embodiment="robot", **env_options(ckpt, "train"))
    feats, occupied, i, kept = [], [], a.shard, 0
    bar = tqdm(total=a.scenes // a.num_shards, desc=f"slot scenes {a.shard}", unit="scene")
    while kept < a.scenes // a.num_shards:
        rng = np.random.default_rng(derive_seed(a.seed, SCENE_STREAM, i))
        spec = sim.ENVS["pick-place"](rng, "train")
        seed = derive_seed(a.seed, SCENE_STREAM, i, 1)
        i += a.num_shards
        if spec.layout != "bin":
            continue
        obs, _ = env.reset(seed=seed, options={"task": spec})
        params = learner.adapt_to(None, task_descriptor(spec))
        image, state = observation_tensors(obs)
        context = params["context"].reshape(1, -1)
        with torch.no_grad():
            out = body(image, state, context)
            x = probe.trunk(image, context)
            feats.append(probe.slot_features(x, out["centre"][:, 3:5], context, image)[0].numpy())
        occupied.append(occupied_slots(spec, store.placement_to_json(env.placement)))
        kept += 1
        bar.update()
    bar.close()
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"shard{a.shard}.npz"
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, feats=np.stack(feats), occupied=np.stack(occupied))
    tmp.rename(path)
    print(f"{kept} scenes -> {path}")


def train(a) -> None:
    learner, ckpt = load_learner(a.body)
    parts = [np.load(p) for p in sorted(Path(a.cache).glob("shard*.npz"))]
    feats = torch.as_tensor(np.concatenate([p["feats"] for p in parts]))
    occupied = torch.as_tensor(np.concatenate([p["occupied"] for p in parts])).float()
    n_val = len(feats) // 10  # the last tenth of the training scenes, to see overfitting
    torch.manual_seed(a.seed)
    model = PerceiveActPolicy(dataclasses.replace(learner.config, perception=windowed(learner.perception, a.window)))
    own = learner.state_dict()
    model.load_state_dict({k: v for k, v in own.items() if not k.startswith("perception.slot_head.")}, strict=False)
    head = model.perception.slot_window_head
    opt = torch.optim.Adam(head.parameters(), lr=a.lr, weight_decay=a.weight_decay)
    rng = np.random.default_rng(a.seed)
    train_n = len(feats) - n_val
    for _ in tqdm(range(a.steps), desc="slot window head", unit="step"):
        idx = torch.as_tensor(rng.integers(0, train_n, a.batch))
        loss = F.binary_cross_entropy_with_logits(head(feats[idx])[..., 0], occupied[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        for name, sl in (("train", slice(0, train_n)), ("held-out scenes", slice(train_n, None))):
            called = head(feats[sl])[..., 0] > 0
            occ = occupied[sl].bool()
            print(
                f"{name}: missed {int((occ & ~called).sum())}/{int(occ.sum())} occupied spots, "
                f"called full {int((~occ & called).sum())}/{int((~occ).sum())} free"
            )
    config = {**ckpt["config"], "provenance": provenance(a.seed)}
    config["task"] = {**config["task"], "model": to_dict(model.config), "slot_scenes_pilot": vars(a)}
    atomic_save(
        {"kind": ckpt["kind"], "config": config, "step": ckpt["step"], "model": model.state_dict()}, Path(a.out)
    )
    print(f"-> {a.out}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="what", required=True)
    r = sub.add_parser("render")
    r.add_argument("--scenes", type=int, default=3000, help="bin scenes in all shards")
    r.add_argument("--shard", type=int, default=0)
    r.add_argument("--num-shards", type=int, default=1)
    t = sub.add_parser("train")
    t.add_argument("--cache", required=True)
    t.add_argument("--steps", type=int, default=3000)
    t.add_argument("--batch", type=int, default=256)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--weight-decay", type=float, default=0.0)
    for p in (r, t):
        p.add_argument("--body", required=True, help="a release-point perception checkpoint")
        p.add_argument("--window", type=int, default=3)
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    render(a) if a.what == "render" else train(a)


if __name__ == "__main__":
    main()

"""Pilot: does the slot head learn from many fresh scenes what it does not from the demos? The
slot head decides on an episode's first frame alone (the body holds the release point), and which
spots hold objects is a property of the scene, not of the demo; so its training frames need no
expert episode: a reset and a render each. This pilot renders the first frames of many fresh bin
scenes on the *training* textures with a frozen release-point body's own estimate of the bin's
centre (as at test time), trains a fresh slot head on them (``--head look``: the slot look's
convs on crops around each spot's object middle; ``window``: a window of the body's trunk maps,
detached), and writes the body with that head (runs/, not a kept checkpoint) for
``scripts/slot_probe.py`` to score on validation.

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
from ohil.train.perception import _load_init

SCENE_STREAM = 9077
"""Seed stream of the pilot's training scenes (apart from the probes' and the data's)."""


def slot_config(perception, head: str, size: int):
    """A copy of ``perception``'s config whose slot head is ``head`` (``window``: a ``size`` x
    ``size`` window of the detached trunk maps; ``look``: crops ``size`` pixels each side)."""
    if head == "window":
        return dataclasses.replace(perception.config, slot_window=size, slot_crop=0)
    return dataclasses.replace(perception.config, slot_window=0, slot_crop=size)


def render(a) -> None:
    learner, ckpt = load_learner(a.body)
    body = learner.perception.eval()
    env = sim.make("pick-place", embodiment="robot", **env_options(ckpt, "train"))
    keep = {"image": [], "state": [], "context": [], "centre": [], "occupied": []}
    i, kept = a.shard, 0
    bar = tqdm(total=a.scenes // a.num_shards, desc=f"slot scenes {a.shard}", unit="scene")
    while kept < a.scenes // a.num_shards:
        rng = np.random.default_rng(derive_seed(a.seed, SCENE_STREAM, i))
        spec = sim.ENVS["pick-place"](rng, "train")
        seed = derive_seed(a.seed, SCENE_STREAM, i, 1)
        i += a.num_shards
        if spec.layout != "bin":
            continue
        obs, _ = env.reset(seed=seed, options={"task": spec})
        context = learner.adapt_to(None, task_descriptor(spec))["context"].reshape(1, -1)
        image, state = observation_tensors(obs)
        with torch.no_grad():
            centre = body(image, state, context)["centre"][0, 3:5]  # the body's own estimate, as at test time
        for k, v in (("image", obs["image"]), ("state", obs["state"]), ("context", context[0].numpy()),
                     ("centre", centre.numpy()),
                     ("occupied", occupied_slots(spec, store.placement_to_json(env.placement)))):  # fmt: skip
            keep[k].append(v)
        kept += 1
        bar.update()
    bar.close()
    out_dir = Path(a.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / f"shard{a.shard}.npz"
    tmp = path.with_suffix(".tmp.npz")
    np.savez(tmp, **{k: np.stack(v) for k, v in keep.items()})
    tmp.rename(path)
    print(f"{kept} scenes -> {path}")


def train(a) -> None:
    from ohil.models.images import images_to_tensor

    learner, ckpt = load_learner(a.body)
    parts = [np.load(p) for p in sorted(Path(a.cache).glob("shard*.npz"))]
    cache = {k: np.concatenate([p[k] for p in parts]) for k in parts[0].files}
    occupied = torch.as_tensor(cache["occupied"]).float()
    torch.manual_seed(a.seed)
    model = PerceiveActPolicy(
        dataclasses.replace(learner.config, perception=slot_config(learner.perception, a.head, a.size))
    )
    # the body's weights but its one-sample slot head, as `train conditioned --init` loads them
    new = _load_init(model, {**ckpt, "model": learner.state_dict()})
    perception = model.perception
    head = perception.slot_head_layers()
    trained = [p for name in new for p in getattr(perception, name).parameters()]
    context, centre = torch.as_tensor(cache["context"]), torch.as_tensor(cache["centre"])

    cached = None

    def features(idx):
        if cached is not None:
            return cached[idx]
        images = images_to_tensor(cache["image"][idx])
        with torch.no_grad():  # the slot look reads the image alone; a window, the frozen trunk's maps
            x = torch.zeros(len(idx), 1, 1, 1) if a.head == "look" else perception.trunk(images, context[idx])
        return perception.slot_features(x, centre[idx], context[idx], images)

    if a.head == "window":  # the trunk is frozen: its features once
        with torch.no_grad():
            cached = torch.cat(
                [features(np.arange(j, min(j + 256, len(occupied)))) for j in range(0, len(occupied), 256)]
            )
    n_val = len(occupied) // 10  # the last tenth of the training scenes, to see overfitting
    train_n = len(occupied) - n_val
    opt = torch.optim.Adam(trained, lr=a.lr, weight_decay=a.weight_decay)
    rng = np.random.default_rng(a.seed)
    for _ in tqdm(range(a.steps), desc=f"slot {a.head}", unit="step"):
        idx = rng.integers(0, train_n, a.batch)
        loss = F.binary_cross_entropy_with_logits(head(features(idx))[..., 0], occupied[idx])
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        for name, idx in (("train", np.arange(train_n)), ("held-out scenes", np.arange(train_n, len(occupied)))):
            called = torch.cat([head(features(idx[j : j + 256]))[..., 0] > 0 for j in range(0, len(idx), 256)])
            occ = occupied[idx].bool()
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
    t.add_argument("--head", choices=("window", "look"), default="look")
    t.add_argument("--size", type=int, default=6, help="the window's side in trunk cells, or the crop's half in pixels")
    for p in (r, t):
        p.add_argument("--body", required=True, help="a release-point perception checkpoint")
        p.add_argument("--seed", type=int, default=0)
        p.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    render(a) if a.what == "render" else train(a)


if __name__ == "__main__":
    main()

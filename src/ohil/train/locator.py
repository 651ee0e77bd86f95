"""A perception body's locator of a point, trained on fresh scenes (`ohil train locator`).

The locator (:mod:`ohil.models.locator`) looks at a crop of a first frame around a point near
the receptacle and says where, from the crop's centre, the receptacle's centre lies. This
trainer takes a perception body and scene stores made by ``ohil generate scenes`` (bin scenes,
two-container scenes, or both: :mod:`ohil.data.scenes` records where the named receptacle
stands) and trains it on crops centred at two kinds of point per scene: the true centre moved by
:data:`JITTER_PX` of noise, so that it cannot learn to return its crop's centre, and the frozen
body's own estimate of the receptacle on that frame moved by a little noise, as the locator meets
it in a rollout. The loss is the absolute error of the located point, put back on the table,
in cm, so that a pixel of depth counts for what it costs. Every weight of the body stays bit
for bit; the written checkpoint is the body with the locator, ready to evaluate. The same holds
for a pick's target (``--point target``: the stores' picks, at the object's half height) and for
a push's receptacle (``--point pushed``: the stores' pushes, best from within them, ``ohil
generate scenes --layout pushes``).

It runs through the shared loop (:func:`ohil.train.loop.train`: progress, resume, time budget,
config beside the run, best.pt by validation loss). One process: the locator is small.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ohil.checkpoints import CheckpointError
from ohil.config import to_dict
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.models.locator import LocatorConfig
from ohil.seeds import derive_seed

JITTER_PX = 3.0
"""The noise (sd, pixels of a 128-pixel frame, scaled with the frame) on the true centres' crops."""
OWN_JITTER_PX = 1.0
"""The same on the body's own estimates' crops."""
NEAR_PX = 8.0
"""A body estimate farther than this from the truth (the other container, a 128-pixel frame's
pixels) is not a crop the locator can mend: such scenes train on true-centre crops only and are
left out of the located errors."""
_CHUNK = 256
LOCATORS = {"receptacle": "locator", "target": "target_locator", "pushed": "push_locator"}
"""Each point's locator, as the body names it (:class:`~ohil.learners.perception.PerceiveActConfig`)."""


@dataclass
class LocatorTrainConfig:
    """What `ohil train locator` trains, and on what."""

    body: str
    """A perception checkpoint or run."""
    scenes: list[str]
    """Scene stores on the training textures (``ohil generate scenes``, either layout)."""
    val_scenes: list[str] | None = None
    """The same on the validation textures, which choose ``best.pt``; none: the last
    :data:`ohil.train.slot.VAL_SHARE` of ``scenes``."""
    locator: LocatorConfig = field(default_factory=LocatorConfig)
    batch_size: int = 64
    """Scenes per step (each gives a true-centre crop and an own-estimate crop)."""

    def __post_init__(self) -> None:
        if isinstance(self.locator, dict):
            self.locator = LocatorConfig(**self.locator)
        from ohil.train.slot import store_paths

        self.scenes = store_paths(self.scenes)
        if self.val_scenes is not None:
            self.val_scenes = store_paths(self.val_scenes) or None


class LocatorTrainable:
    """:class:`~ohil.train.loop.Trainable` of a locator (of :data:`LOCATORS`' points) beside a frozen perception body."""

    def __init__(self, cfg: LocatorTrainConfig, seed: int = 0):
        from ohil.checkpoints import load_weights
        from ohil.learners import env_config_of, load_learner
        from ohil.learners.perception import PerceiveActPolicy
        from ohil.train.slot import check_rendered_like, concat_stores, read_stores, split_off_validation

        if cfg.batch_size < 1:
            raise UserError(f"--batch-size must be at least 1, got {cfg.batch_size}")
        if not cfg.scenes:
            raise UserError("--scenes: give at least one scene store (`ohil generate scenes`)")
        learner, ckpt = load_learner(cfg.body)
        if not isinstance(learner, PerceiveActPolicy):
            raise CheckpointError(
                f"{cfg.body}: a {ckpt['kind']!r} checkpoint; `ohil train locator` needs a told perception body "
                "(`ohil train conditioned`)"
            )
        self.cfg, self.seed, self.kind = cfg, seed, ckpt["kind"]
        self.body_task = ckpt["config"]["task"]
        self.body_source = {"path": str(ckpt["path"]), "sha256": ckpt.get("sha256"), "step": ckpt.get("step")}
        env = env_config_of(ckpt)
        train = read_stores(cfg.scenes, "train", "--scenes")
        val = read_stores(cfg.val_scenes, "validation", "--val-scenes") if cfg.val_scenes else []
        check_rendered_like(train + val, env, cfg.body)
        torch.manual_seed(seed)  # the locator's initialisation
        self.attr = LOCATORS[cfg.locator.point]
        pushed = {"locate_push": True} if cfg.locator.point == "pushed" else {}  # a push locator is for use
        self.model = PerceiveActPolicy(dataclasses.replace(learner.config, **{self.attr: cfg.locator}, **pushed))
        new = load_weights(self.model, {**ckpt, "model": learner.state_dict()}, new_ok=True)
        if any(not k.startswith(f"{self.attr}.") for k in new):  # pragma: no cover - the body's own config
            raise CheckpointError(f"{cfg.body}: weights {sorted(new)} did not load")
        self.model.requires_grad_(False)
        getattr(self.model, self.attr).requires_grad_(True)
        body = self.model.perception.eval()
        self.scale = body.config.image_size[0] / 128
        self.train_data = concat_stores([self._prepare(s, body) for s in train])
        if val:
            self.val_data = concat_stores([self._prepare(s, body) for s in val])
        else:
            self.train_data, self.val_data = split_off_validation(self.train_data, "truth")
        if not len(self.val_data["truth"]):
            raise DataError(f"{cfg.val_scenes or cfg.scenes}: no scene with a {cfg.locator.point} to validate on")
        if not len(self.train_data["truth"]):
            raise DataError(f"{cfg.scenes}: too few scenes to train on; generate more")
        self.scene_counts = {"train": len(self.train_data["truth"]), "validation": len(self.val_data["truth"])}

    @torch.no_grad()
    def _prepare(self, scenes: dict, body) -> dict:
        """A store's tensors: the point's true image point and position on its plane (the table
        top for a receptacle, its half height for a target), and the frozen body's own estimate of
        it on each frame (a receptacle's before the release rule). A target's store keeps only
        its picks, a pushed receptacle's only its pushes."""
        from ohil.data.scenes import scene_targets
        from ohil.models.images import images_to_tensor

        target = self.cfg.locator.point == "target"
        if target:
            where = scene_targets(scenes["path"])
            rows = np.nonzero(np.isfinite(where[:, 0]))[0]
            xyz = torch.as_tensor(where[rows])
        else:
            rows = np.arange(len(scenes["image"]))
            if self.cfg.locator.point == "pushed":
                rows = rows[scenes["descriptor"][:, -1] > 0.5]  # the push flag
            xyz = torch.cat(
                [
                    torch.as_tensor(scenes["centre"][rows], dtype=torch.float32),
                    torch.full((len(rows), 1), body.config.receptacle_z),
                ],
                -1,
            )
        images = scenes["image"][rows]
        context = torch.as_tensor(scenes["descriptor"][rows], dtype=torch.float32)
        states = torch.as_tensor(scenes["state"][rows], dtype=torch.float32)
        own = []
        for j in range(0, len(context), _CHUNK):
            out = body(images_to_tensor(images[j : j + _CHUNK]), states[j : j + _CHUNK], context[j : j + _CHUNK])
            own.append(out["estimate"][:, :2] if target else out.get("centre", out["estimate"])[:, 3:5])
        z = xyz[:, 2:]
        truth = body.project(xyz)
        own_uv = body.project(torch.cat([torch.cat(own) if own else torch.zeros(0, 2), z], -1))
        return {
            "image": images,
            "context": context,
            "xy": xyz[:, :2].contiguous(),
            "z": z[:, 0].contiguous(),
            "truth": truth,
            "own": own_uv,
            "near": (own_uv - truth).norm(dim=-1) < NEAR_PX * self.scale,
        }

    def _points(self, data: dict, idx: np.ndarray, rng: np.random.Generator) -> torch.Tensor:
        """(B, 2, 2) crop centres: each scene's truth with :data:`JITTER_PX` of noise, then its own
        estimate with :data:`OWN_JITTER_PX` (the truth's, again, where the estimate is not near)."""
        truth, own, near = data["truth"][idx], data["own"][idx], data["near"][idx]
        noise = torch.as_tensor(rng.normal(0, 1, (len(idx), 2, 2)), dtype=torch.float32) * self.scale
        second = torch.where(near[:, None], own + OWN_JITTER_PX * noise[:, 1], truth + JITTER_PX * noise[:, 1])
        return torch.stack([truth + JITTER_PX * noise[:, 0], second], 1)

    def _batch(self, data: dict, idx: np.ndarray, points: torch.Tensor) -> dict:
        from ohil.models.images import images_to_tensor

        return {
            "images": images_to_tensor(data["image"][idx]),
            "context": data["context"][idx],
            "points": points,
            "xy": data["xy"][idx],
            "z": data["z"][idx],
        }

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng(derive_seed(self.seed, step))
        idx = np.sort(rng.integers(0, len(self.train_data["truth"]), self.cfg.batch_size))
        return self._batch(self.train_data, idx, self._points(self.train_data, idx, rng))

    def _located_xy(self, model, images, points, context, z, passes: int = 1) -> torch.Tensor:
        """(N, K, 2) crop centres -> (N, K, 2) positions on each row's plane (at height ``z``,
        (N,)) of what the locator finds from them."""
        n, k = points.shape[:2]
        imgs, ctx = images.repeat_interleave(k, 0), context.repeat_interleave(k, 0)
        flat = getattr(model, self.attr).locate(imgs, points.reshape(n * k, 2), ctx, passes)
        return model.perception.back_project(flat, z.repeat_interleave(k, 0))[:, :2].reshape(n, k, 2)

    def loss(self, model, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        found = self._located_xy(model, batch["images"], batch["points"], batch["context"], batch["z"])
        err_cm = (found - batch["xy"][:, None]) * 100
        return F.smooth_l1_loss(err_cm, torch.zeros_like(err_cm), beta=0.1), {}

    @torch.no_grad()
    def validate(self, model) -> dict[str, float]:
        data, n = self.val_data, len(self.val_data["truth"])
        rng = np.random.default_rng(derive_seed(self.seed, 1 << 20))  # the same crops at every validation
        losses, located = [], []
        for j in range(0, n, _CHUNK):
            idx = np.arange(j, min(j + _CHUNK, n))
            batch = self._batch(data, idx, self._points(data, idx, rng))
            losses.append(self.loss(model, batch)[0] * len(idx))
            own = data["own"][idx][:, None]
            passes = self.cfg.locator.passes
            located.append(self._located_xy(model, batch["images"], own, batch["context"], batch["z"], passes)[:, 0])
        located = torch.cat(located)
        before = (model.perception.back_project(data["own"], data["z"])[:, :2] - data["xy"]).abs() * 100
        after = (located - data["xy"]).abs() * 100
        near = data["near"]
        out = {"val_loss": float(sum(losses) / n), "val_near": float(near.float().mean())}
        for i, axis in enumerate("xy"):  # NaN where no estimate is near (a body that knows nothing yet)
            seen = near.any()
            out[f"val_{axis}_before_cm"] = float(before[near, i].median()) if seen else float("nan")
            out[f"val_{axis}_after_cm"] = float(after[near, i].median()) if seen else float("nan")
            out[f"val_{axis}_after_p90_cm"] = float(after[near, i].quantile(0.9)) if seen else float("nan")
        return out

    def config(self) -> dict:
        """The body's own task config with the locator, and what trained it (under its name)."""
        return {
            **self.body_task,
            "model": to_dict(self.model.config),
            self.attr: {**to_dict(self.cfg), "body_source": self.body_source, "scene_counts": self.scene_counts},
        }


def train_locator(
    cfg: LocatorTrainConfig, loop, out: str | Path, resume: bool = False, max_minutes: float | None = None
) -> dict:
    """Train the receptacle locator of ``cfg`` through the shared loop into the run folder ``out``."""
    import os

    from ohil.train.loop import train

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise UserError("`ohil train locator` runs in one process (a small network); run it without torchrun")
    task = LocatorTrainable(cfg, loop.seed)
    return train(task, loop, out, resume=resume, max_minutes=max_minutes)

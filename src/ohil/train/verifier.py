"""A perception body's verifiers, trained on fresh scenes' first frames (`ohil train verifier`).

The verifier (:mod:`ohil.models.verifier`) looks at a crop of a first frame around a candidate
point and the told descriptor's part for that point and says whether the crop shows what the
descriptor names. The receptacle's (the default) trains on a two-container scene store made by
``ohil generate scenes --layout containers`` (:mod:`ohil.data.scenes`: the first frames of push
and pick & place scenes with two containers, and where both stand); the target's (``--point
target``) on the picks of any bin or two-container stores, where the scene's other objects on
the table are its distractors. Each scene gives crops at three kinds of point: the named one
(label 1) and another (0: the other container, or one of the other objects at random), each
moved by a little noise, and the body's *own* map peaks on that frame, as the verifier meets
them at test time (label 1 within :data:`NEAR_PX` of the named point). Every weight of the body
stays bit for bit; the written checkpoint is the body with the verifier, ready to evaluate.

It runs through the shared loop (:func:`ohil.train.loop.train`: progress, resume, time budget,
config beside the run, best.pt by validation loss). One process: the verifier is small (a few
minutes on 2 cores), so it has no DistributedDataParallel path.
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
from ohil.models.verifier import MAPS, VerifierConfig, map_peaks
from ohil.seeds import derive_seed

NEAR_PX = {"receptacle": 8.0, "target": 5.0}
"""A map peak this near the named container's (object's) centre, in image pixels of a
128-pixel frame, scaled with the frame, shows it: within a container, or within about 3 cm of an
object (the target locator's start; two objects stand farther apart)."""
VERIFIERS = {"receptacle": "verifier", "target": "target_verifier"}
"""Each point's verifier: its attribute of the body and its config."""
TRUE_JITTER_PX = 2.5
PEAK_JITTER_PX = 1.5
"""The noise (sd, 128-pixel frame pixels) on the true centres' and the peaks' crops in training."""
_CHUNK = 256


@dataclass
class VerifierTrainConfig:
    """What `ohil train verifier` trains, and on what."""

    body: str
    """A perception checkpoint or run: with a second look on the receptacle for the receptacle's
    verifier, with a target locator for the target's."""
    scenes: list[str]
    """Scene stores on the training textures: two-container ones (``ohil generate scenes --layout
    containers``) for the receptacle, bin or two-container ones for the target (their picks)."""
    val_scenes: list[str] | None = None
    """The same on the validation textures, which choose ``best.pt``; none: the last
    :data:`ohil.train.slot.VAL_SHARE` of ``scenes``."""
    verifier: VerifierConfig = field(default_factory=VerifierConfig)
    batch_size: int = 64
    """Scenes per step (each gives two true crops and one crop per candidate)."""

    def __post_init__(self) -> None:
        if isinstance(self.verifier, dict):
            self.verifier = VerifierConfig(**self.verifier)
        from ohil.train.slot import store_paths

        self.scenes = store_paths(self.scenes)
        if self.val_scenes is not None:
            self.val_scenes = store_paths(self.val_scenes) or None


def _check_layout(store: dict, point: str) -> None:
    if point == "receptacle" and store["layout"] != "containers":
        raise DataError(
            f"{store['path']}: {store['layout']} scenes; the verifier trains on two-container scenes "
            "(`ohil generate scenes --layout containers`)"
        )
    if point == "target" and store["layout"] not in ("bin", "containers"):
        raise DataError(
            f"{store['path']}: {store['layout']} scenes; the target verifier trains on the picks of first frames "
            "(`ohil generate scenes --layout bin` or `--layout containers`)"
        )


class VerifierTrainable:
    """:class:`~ohil.train.loop.Trainable` of a verifier (of :data:`VERIFIERS`' points) beside a frozen perception body."""

    def __init__(self, cfg: VerifierTrainConfig, seed: int = 0):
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
                f"{cfg.body}: a {ckpt['kind']!r} checkpoint; `ohil train verifier` needs a told perception body "
                "(`ohil train conditioned`)"
            )
        self.cfg, self.seed, self.kind = cfg, seed, ckpt["kind"]
        self.body_task = ckpt["config"]["task"]
        self.body_source = {"path": str(ckpt["path"]), "sha256": ckpt.get("sha256"), "step": ckpt.get("step")}
        env = env_config_of(ckpt)
        self.point = cfg.verifier.point
        if self.point == "target" and learner.config.target_locator is None:
            raise CheckpointError(
                f"{cfg.body}: no target locator; the target verifier starts it, so train one first "
                "(`ohil train locator --point target`)"
            )
        train = read_stores(cfg.scenes, "train", "--scenes")
        val = read_stores(cfg.val_scenes, "validation", "--val-scenes") if cfg.val_scenes else []
        for s in train + val:
            _check_layout(s, self.point)
        check_rendered_like(train + val, env, cfg.body)
        torch.manual_seed(seed)  # the verifier's initialisation
        self.attr = VERIFIERS[self.point]
        self.model = PerceiveActPolicy(dataclasses.replace(learner.config, **{self.attr: cfg.verifier}))
        new = load_weights(self.model, {**ckpt, "model": learner.state_dict()}, new_ok=True)
        if any(not k.startswith(f"{self.attr}.") for k in new):  # pragma: no cover - the body's own config
            raise CheckpointError(f"{cfg.body}: weights {sorted(new)} did not load")
        self.model.requires_grad_(False)
        getattr(self.model, self.attr).requires_grad_(True)
        body = learner.perception.eval()
        self.scale = body.config.image_size[0] / 128
        self.train_data = concat_stores([self._prepare(s, body) for s in train], pad=("centre",))
        if not val:
            self.train_data, self.val_data = split_off_validation(self.train_data, "centre")
        else:
            self.val_data = concat_stores([self._prepare(s, body) for s in val], pad=("centre",))
        if not len(self.val_data["centre"]):
            raise DataError(f"{cfg.val_scenes or cfg.scenes}: no scene with a {self.point} to validate on")
        if not len(self.train_data["centre"]):
            raise DataError(f"{cfg.scenes}: too few scenes to train on; generate more")
        self.scene_counts = {"train": len(self.train_data["centre"]), "validation": len(self.val_data["centre"])}

    @torch.no_grad()
    def _prepare(self, scenes: dict, body) -> dict:
        """A store's tensors: the named point's and the others' image points (the other
        container; a pick's other objects on the table, NaN where a scene has fewer), and the
        frozen body's map peaks (points and logits) on each frame. A target's store keeps only
        its picks."""
        from ohil.data.scenes import scene_objects
        from ohil.models.images import images_to_tensor

        c = self.cfg.verifier
        if self.point == "target":
            target, others = scene_objects(scenes["path"])
            rows = np.nonzero(np.isfinite(target[:, 0]))[0]
            xyz = torch.cat([torch.as_tensor(target[rows])[:, None], torch.as_tensor(others[rows])], 1)
        else:  # every scene (a slice: no copy of the frames)
            rows = slice(None)
            xy = torch.stack([torch.as_tensor(scenes["centre"]), torch.as_tensor(scenes["other"])], 1).float()
            xyz = torch.cat([xy, torch.full((len(xy), 2, 1), body.config.receptacle_z)], -1)
        images = scenes["image"][rows]
        context = torch.as_tensor(scenes["descriptor"][rows], dtype=torch.float32)
        size = body.config.image_size
        points, values = [], []
        for j in range(0, len(context), _CHUNK):
            maps = body.heatmap_logits(images_to_tensor(images[j : j + _CHUNK]), context[j : j + _CHUNK])
            p, v = map_peaks(maps[:, MAPS[self.point]], size, c.candidates, c.separation)
            points.append(p)
            values.append(v)
        empty = torch.zeros(0, c.candidates)
        return {
            "image": images,
            "context": context,
            "centre": body.project(xyz.float()),  # (N, 1 + M, 2): the named one, then the others (NaN: none)
            "peaks": torch.cat(points) if points else torch.zeros(0, c.candidates, 2),
            "peak_logits": torch.cat(values) if values else empty,
        }

    def _crops(self, data: dict, idx: np.ndarray, rng: np.random.Generator | None) -> dict:
        """Each scene's points (the named one, one of the others, then its peaks), moved by the
        training noise when ``rng`` is given (which also draws the other; without, the first),
        their labels and weights (0 for the other of a scene that has none)."""
        from ohil.models.images import images_to_tensor

        centres, peaks = data["centre"][idx], data["peaks"][idx]
        named, others = centres[:, 0], centres[:, 1:]
        valid = torch.isfinite(others).all(-1)  # (B, M)
        if rng is not None:  # a random valid other per scene
            draw = torch.as_tensor(rng.random(valid.shape), dtype=torch.float32).masked_fill(~valid, -1.0)
            which = draw.argmax(-1)
        else:
            which = torch.zeros(len(idx), dtype=torch.long)
        other = others[torch.arange(len(idx)), which]
        has_other = valid[torch.arange(len(idx)), which]
        other = torch.where(has_other[:, None], other, named)
        centre = torch.stack([named, other], 1)
        if rng is not None:
            centre = centre + torch.as_tensor(rng.normal(0, TRUE_JITTER_PX * self.scale, centre.shape)).float()
            peaks = peaks + torch.as_tensor(rng.normal(0, PEAK_JITTER_PX * self.scale, peaks.shape)).float()
        near = ((peaks - named[:, None]).norm(dim=-1) < NEAR_PX[self.point] * self.scale).float()
        labels = torch.cat([torch.ones(len(idx), 1), torch.zeros(len(idx), 1), near], 1)
        weights = torch.ones_like(labels)
        weights[:, 1] = has_other.float()
        return {
            "images": images_to_tensor(data["image"][idx]),
            "context": data["context"][idx],
            "points": torch.cat([centre, peaks], 1),
            "labels": labels,
            "weights": weights,
        }

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng(derive_seed(self.seed, step))
        idx = np.sort(rng.integers(0, len(self.train_data["centre"]), self.cfg.batch_size))
        return self._crops(self.train_data, idx, rng)

    def loss(self, model, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        logits = getattr(model, self.attr).score(batch["images"], batch["points"], batch["context"])
        return _weighted_bce(logits, batch["labels"], batch["weights"]), {}

    @torch.no_grad()
    def validate(self, model) -> dict[str, float]:
        n = len(self.val_data["centre"])
        verifier = getattr(model, self.attr)
        logits, labels, weights = [], [], []
        for j in range(0, n, _CHUNK):
            batch = self._crops(self.val_data, np.arange(j, min(j + _CHUNK, n)), None)
            logits.append(verifier.score(batch["images"], batch["points"], batch["context"]))
            labels.append(batch["labels"])
            weights.append(batch["weights"])
        logits, labels, weights = torch.cat(logits), torch.cat(labels), torch.cat(weights)
        peaks = labels[:, 2:].bool()
        chosen = (logits[:, 2:] + verifier.config.beta * self.val_data["peak_logits"]).argmax(-1)
        rows = torch.arange(n)
        paired = weights[:, 1].bool()
        return {
            "val_loss": float(_weighted_bce(logits, labels, weights)),
            "val_true_right": float((logits[paired, 0] > logits[paired, 1]).float().mean()) if paired.any() else 1.0,
            "val_map_right": float(peaks[:, 0].float().mean()),
            "val_choice_right": float(peaks[rows, chosen].float().mean()),
        }

    def config(self) -> dict:
        """The body's own task config with the verifier, and what trained it (under ``verifier``,
        a target's under ``target_verifier``)."""
        return {
            **self.body_task,
            "model": to_dict(self.model.config),
            self.attr: {**to_dict(self.cfg), "body_source": self.body_source, "scene_counts": self.scene_counts},
        }


def _weighted_bce(logits: torch.Tensor, labels: torch.Tensor, weights: torch.Tensor) -> torch.Tensor:
    per = F.binary_cross_entropy_with_logits(logits, labels, reduction="none")
    return (per * weights).sum() / weights.sum().clamp_min(1.0)


def train_verifier(
    cfg: VerifierTrainConfig, loop, out: str | Path, resume: bool = False, max_minutes: float | None = None
) -> dict:
    """Train the verifier of ``cfg`` (a receptacle's or a target's) through the shared loop into the run folder ``out``."""
    import os

    from ohil.train.loop import train

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise UserError("`ohil train verifier` runs in one process (a small network); run it without torchrun")
    task = VerifierTrainable(cfg, loop.seed)
    return train(task, loop, out, resume=resume, max_minutes=max_minutes)

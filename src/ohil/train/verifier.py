"""A perception body's receptacle verifier, trained on fresh two-container scenes (`ohil train verifier`).

The verifier (:mod:`ohil.models.verifier`) looks at a crop of a first frame around a candidate
point and the told descriptor's receptacle part and says whether the crop shows the container
the descriptor names. This trainer takes a perception body and a scene store made by ``ohil
generate scenes --layout containers`` (:mod:`ohil.data.scenes`: the first frames of push and
pick & place scenes with two containers, and where both stand) and trains it on crops at
three kinds of point per scene: the named container (label 1) and the other (label 0), each
moved by a little noise, and the body's *own* receptacle map peaks on that frame, as the
verifier meets them at test time (label 1 within :data:`NEAR_PX` of the named container's
centre). Every weight of the body stays bit for bit; the written checkpoint is the body with
the verifier, ready to evaluate.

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
from ohil.models.verifier import VerifierConfig, map_peaks
from ohil.seeds import derive_seed

NEAR_PX = 8.0
"""A map peak this near the named container's centre (image pixels of a 128-pixel frame,
scaled with the frame) shows it."""
TRUE_JITTER_PX = 2.5
PEAK_JITTER_PX = 1.5
"""The noise (sd, 128-pixel frame pixels) on the true centres' and the peaks' crops in training."""
_CHUNK = 256


@dataclass
class VerifierTrainConfig:
    """What `ohil train verifier` trains, and on what."""

    body: str
    """A perception checkpoint or run with a second look on the receptacle."""
    scenes: str
    """A two-container scene store on the training textures (``ohil generate scenes --layout containers``)."""
    val_scenes: str | None = None
    """The same on the validation textures, which chooses ``best.pt``; none: the last
    :data:`ohil.train.slot.VAL_SHARE` of ``scenes``."""
    verifier: VerifierConfig = field(default_factory=VerifierConfig)
    batch_size: int = 64
    """Scenes per step (each gives two true crops and one crop per candidate)."""

    def __post_init__(self) -> None:
        if isinstance(self.verifier, dict):
            self.verifier = VerifierConfig(**self.verifier)


def _check_store(store: dict, split: str, option: str) -> None:
    if store["layout"] != "containers":
        raise DataError(
            f"{store['path']}: {store['layout']} scenes; the verifier trains on two-container scenes "
            "(`ohil generate scenes --layout containers`)"
        )
    if store["texture_split"] != split:
        raise DataError(
            f"{store['path']}: scenes on the {store['texture_split']!r} textures; {option} takes the {split} "
            f"textures (`ohil generate scenes --layout containers --split {split}`)"
        )


class VerifierTrainable:
    """:class:`~ohil.train.loop.Trainable` of a receptacle verifier beside a frozen perception body."""

    def __init__(self, cfg: VerifierTrainConfig, seed: int = 0):
        from ohil.checkpoints import load_weights
        from ohil.data.scenes import read_scenes
        from ohil.learners import env_config_of, load_learner
        from ohil.learners.perception import PerceiveActPolicy
        from ohil.train.slot import check_rendered_like, split_off_validation

        if cfg.batch_size < 1:
            raise UserError(f"--batch-size must be at least 1, got {cfg.batch_size}")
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
        train = read_scenes(cfg.scenes)
        _check_store(train, "train", "--scenes")
        val = read_scenes(cfg.val_scenes) if cfg.val_scenes else None
        if val is not None:
            _check_store(val, "validation", "--val-scenes")
        check_rendered_like((train, val), env, cfg.body)
        torch.manual_seed(seed)  # the verifier's initialisation
        self.model = PerceiveActPolicy(dataclasses.replace(learner.config, verifier=cfg.verifier))
        new = load_weights(self.model, {**ckpt, "model": learner.state_dict()}, new_ok=True)
        if any(not k.startswith("verifier.") for k in new):  # pragma: no cover - the body's own config
            raise CheckpointError(f"{cfg.body}: weights {sorted(new)} did not load")
        self.model.requires_grad_(False)
        self.model.verifier.requires_grad_(True)
        body = learner.perception.eval()
        self.scale = body.config.image_size[0] / 128
        self.train_data = self._prepare(train, body)
        if val is None:
            self.train_data, self.val_data = split_off_validation(self.train_data, "centre")
        else:
            self.val_data = self._prepare(val, body)
        if not len(self.train_data["centre"]):
            raise DataError(f"{cfg.scenes}: too few scenes to train on ({len(train['centre'])}); generate more")
        self.scene_counts = {"train": len(self.train_data["centre"]), "validation": len(self.val_data["centre"])}

    @torch.no_grad()
    def _prepare(self, scenes: dict, body) -> dict:
        """The scenes' tensors: both containers' image points and the frozen body's receptacle
        map peaks (points and logits) on each frame."""
        from ohil.models.images import images_to_tensor

        c = self.cfg.verifier
        context = torch.as_tensor(scenes["descriptor"], dtype=torch.float32)
        size = body.config.image_size
        points, values = [], []
        for j in range(0, len(context), _CHUNK):
            maps = body.heatmap_logits(images_to_tensor(scenes["image"][j : j + _CHUNK]), context[j : j + _CHUNK])
            p, v = map_peaks(maps[:, 1], size, c.candidates, c.separation)
            points.append(p)
            values.append(v)
        z = torch.full((len(context), 2, 1), body.config.receptacle_z)
        xy = torch.stack([torch.as_tensor(scenes["centre"]), torch.as_tensor(scenes["other"])], 1).float()
        return {
            "image": scenes["image"],
            "context": context,
            "centre": body.project(torch.cat([xy, z], -1)),  # (N, 2, 2): named, other
            "peaks": torch.cat(points),
            "peak_logits": torch.cat(values),
        }

    def _crops(self, data: dict, idx: np.ndarray, rng: np.random.Generator | None) -> dict:
        """Each scene's points (the two containers, then its peaks), moved by the training noise
        when ``rng`` is given, and their labels."""
        from ohil.models.images import images_to_tensor

        centre, peaks = data["centre"][idx], data["peaks"][idx]
        if rng is not None:
            centre = centre + torch.as_tensor(rng.normal(0, TRUE_JITTER_PX * self.scale, centre.shape)).float()
            peaks = peaks + torch.as_tensor(rng.normal(0, PEAK_JITTER_PX * self.scale, peaks.shape)).float()
        named = data["centre"][idx][:, :1]
        near = ((peaks - named).norm(dim=-1) < NEAR_PX * self.scale).float()
        labels = torch.cat([torch.ones(len(idx), 1), torch.zeros(len(idx), 1), near], 1)
        return {
            "images": images_to_tensor(data["image"][idx]),
            "context": data["context"][idx],
            "points": torch.cat([centre, peaks], 1),
            "labels": labels,
        }

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng(derive_seed(self.seed, step))
        idx = np.sort(rng.integers(0, len(self.train_data["centre"]), self.cfg.batch_size))
        return self._crops(self.train_data, idx, rng)

    def loss(self, model, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        logits = model.verifier.score(batch["images"], batch["points"], batch["context"])
        return F.binary_cross_entropy_with_logits(logits, batch["labels"]), {}

    @torch.no_grad()
    def validate(self, model) -> dict[str, float]:
        n = len(self.val_data["centre"])
        logits, labels = [], []
        for j in range(0, n, _CHUNK):
            batch = self._crops(self.val_data, np.arange(j, min(j + _CHUNK, n)), None)
            logits.append(model.verifier.score(batch["images"], batch["points"], batch["context"]))
            labels.append(batch["labels"])
        logits, labels = torch.cat(logits), torch.cat(labels)
        peaks = labels[:, 2:].bool()
        beta = model.verifier.config.beta
        chosen = (logits[:, 2:] + beta * self.val_data["peak_logits"]).argmax(-1)
        rows = torch.arange(n)
        return {
            "val_loss": float(F.binary_cross_entropy_with_logits(logits, labels)),
            "val_true_right": float((logits[:, 0] > logits[:, 1]).float().mean()),
            "val_map_right": float(peaks[:, 0].float().mean()),
            "val_choice_right": float(peaks[rows, chosen].float().mean()),
        }

    def config(self) -> dict:
        """The body's own task config with the verifier, and what trained it (under ``verifier``)."""
        return {
            **self.body_task,
            "model": to_dict(self.model.config),
            "verifier": {**to_dict(self.cfg), "body_source": self.body_source, "scene_counts": self.scene_counts},
        }


def train_verifier(
    cfg: VerifierTrainConfig, loop, out: str | Path, resume: bool = False, max_minutes: float | None = None
) -> dict:
    """Train the receptacle verifier of ``cfg`` through the shared loop into the run folder ``out``."""
    import os

    from ohil.train.loop import train

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise UserError("`ohil train verifier` runs in one process (a small network); run it without torchrun")
    task = VerifierTrainable(cfg, loop.seed)
    return train(task, loop, out, resume=resume, max_minutes=max_minutes)

"""A release-point body's slot head, trained on fresh scenes beside the frozen body (`ohil train slot`).

The slot head says which of a bin's four spots already hold an object; the release rule puts a
pick's object in a free one. It decides on an episode's first frame alone, so what it needs to
learn from is many different first frames, not many frames of few demos: trained on the demos a
slot look learns their frames by heart (docs/perception.md, "The slot head's pilots"). This
trainer takes a body made by ``ohil train conditioned --release-point`` and a scene store made by
``ohil generate scenes`` (:mod:`ohil.data.scenes`) and trains a *slot look* in place of the body's
slot head: convs of its own on a crop of the image's own pixels around where an object standing
in each spot shows its middle (:attr:`~ohil.models.perception.PerceptionConfig.slot_crop`). The
crops centre on the body's *own* estimate of the bin's centre on that frame, as at test time;
every other weight (the perception, the bin head, the controllers) stays bit for bit, so the
written checkpoint is the body with a new slot head, ready to evaluate.

It runs through the shared loop (:func:`ohil.train.loop.train`: progress, resume, time budget,
config beside the run, best.pt by validation loss). One process: the head is small (about
ten minutes on 2 cores), so it has no DistributedDataParallel path.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
import torch.nn.functional as F

from ohil.checkpoints import CheckpointError
from ohil.config import to_dict
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.seeds import derive_seed

VAL_SHARE = 0.1
"""Without ``--val-scenes``: the last tenth of the training scenes validates."""
_CHUNK = 256
"""Scenes per forward pass where all of them are read (the centres, validation)."""
_ENV_KEYS_IGNORED = ("embodiment", "texture_split", "render_size")


@dataclass
class SlotConfig:
    """What `ohil train slot` trains, and on what."""

    body: str
    """A release-point perception checkpoint or run (``train conditioned --release-point``)."""
    scenes: str
    """A scene store on the training textures (``ohil generate scenes --split train``)."""
    val_scenes: str | None = None
    """A scene store on the validation textures that chooses ``best.pt``; none: the last
    :data:`VAL_SHARE` of ``scenes``."""
    crop: int = 10
    """The slot look's crop: this many image pixels each side of each spot's object middle."""
    batch_size: int = 256
    """Scenes per step (each gives four spots)."""


def _env_differences(a: dict, b: dict) -> list[str]:
    keys = (set(a) | set(b)) - set(_ENV_KEYS_IGNORED)
    return sorted(k for k in keys if a.get(k) != b.get(k))


def check_rendered_like(stores, env: dict, body: str) -> None:
    """A clear :class:`DataError` for a scene store (of ``stores``; None entries skipped) rendered
    with another camera or image size than the body ``body``'s data (its env config ``env``)."""
    for store in (s for s in stores if s is not None):
        differ = _env_differences(store["env_config"], env)
        if differ:
            raise DataError(
                f"{store['path']}: rendered with another camera or image size than {body}'s data "
                f"({', '.join(differ)}); regenerate it with the body's settings (e.g. `--image-size "
                f"{env.get('image_size', ['?'])[0]}`)"
            )


def store_paths(value) -> list[str]:
    """A trainer config's scene stores (one path or several) as a list of strings."""
    return [str(s) for s in ([value] if isinstance(value, str | Path) else value)]


def read_stores(paths: list[str], split: str, option: str) -> list[dict]:
    """The scene stores ``paths`` in memory (:func:`ohil.data.scenes.read_scenes`), each on the
    ``split`` textures, or a clear :class:`DataError` that names the option ``option``."""
    from ohil.data.scenes import read_scenes

    stores = [read_scenes(p) for p in paths]
    for s in stores:
        if s["texture_split"] != split:
            raise DataError(
                f"{s['path']}: scenes on the {s['texture_split']!r} textures; {option} takes the {split} textures "
                f"(`ohil generate scenes --split {split}`)"
            )
    return stores


def concat_stores(parts: list[dict], pad: tuple[str, ...] = ()) -> dict:
    """Several stores' prepared arrays and tensors (one dict each, the same keys) as one; the
    tensors named in ``pad`` ((N, M, ...), M per store) padded with NaN to the widest store's M."""
    out = {}
    for k in parts[0]:
        vals = [p[k] for p in parts]
        if k in pad:
            width = max(v.shape[1] for v in vals)
            vals = [
                torch.cat([v, v.new_full((len(v), width - v.shape[1], *v.shape[2:]), float("nan"))], 1) for v in vals
            ]
        out[k] = np.concatenate(vals) if isinstance(vals[0], np.ndarray) else torch.cat(vals)
    return out


def split_off_validation(data: dict, key: str) -> tuple[dict, dict]:
    """``data`` (arrays of one length, that of ``data[key]``) as training and validation parts,
    the last :data:`VAL_SHARE` of its rows (at least one) validating."""
    n_val = max(1, int(round(VAL_SHARE * len(data[key]))))
    return {k: v[:-n_val] for k, v in data.items()}, {k: v[-n_val:] for k, v in data.items()}


class SlotTrainable:
    """:class:`~ohil.train.loop.Trainable` of a slot look beside a frozen release-point body."""

    def __init__(self, cfg: SlotConfig, seed: int = 0):
        from ohil.data.scenes import read_scenes
        from ohil.learners import env_config_of, load_learner
        from ohil.learners.perception import PerceiveActPolicy
        from ohil.train.perception import _load_init

        if cfg.crop < 2:
            raise UserError(f"--crop is the slot look's half width in image pixels, at least 2; got {cfg.crop}")
        if cfg.batch_size < 1:
            raise UserError(f"--batch-size must be at least 1, got {cfg.batch_size}")
        learner, ckpt = load_learner(cfg.body)
        perception = getattr(learner, "perception", None)
        if perception is None or not perception.config.release_slots:
            raise CheckpointError(
                f"{cfg.body}: a {ckpt['kind']!r} checkpoint without a slot head; `ohil train slot` needs a "
                "release-point perception body (`ohil train conditioned --release-point`)"
            )
        self.cfg, self.seed, self.kind = cfg, seed, ckpt["kind"]
        self.body_task = ckpt["config"]["task"]
        self.body_source = {"path": str(ckpt["path"]), "sha256": ckpt.get("sha256"), "step": ckpt.get("step")}
        env = env_config_of(ckpt)
        train = read_scenes(cfg.scenes)
        if train["texture_split"] != "train":
            raise DataError(
                f"{cfg.scenes}: scenes on the {train['texture_split']!r} textures; the slot head trains on the "
                "training textures only (`ohil generate scenes --split train`): validation textures choose, "
                "test textures report"
            )
        val = read_scenes(cfg.val_scenes) if cfg.val_scenes else None
        for store in (s for s in (train, val) if s is not None):
            if store["layout"] != "bin":
                raise DataError(
                    f"{store['path']}: {store['layout']} scenes; the slot head trains on bin scenes "
                    "(`ohil generate scenes --layout bin`)"
                )
        if val is not None and val["texture_split"] != "validation":
            raise DataError(
                f"{cfg.val_scenes}: scenes on the {val['texture_split']!r} textures; --val-scenes takes the "
                "validation textures (`ohil generate scenes --split validation`)"
            )
        check_rendered_like((train, val), env, cfg.body)
        torch.manual_seed(seed)  # the new head's initialisation
        pcfg = dataclasses.replace(perception.config, slot_crop=cfg.crop, slot_window=0)
        self.model = PerceiveActPolicy(dataclasses.replace(learner.config, perception=pcfg))
        self.new = _load_init(self.model, {**ckpt, "model": learner.state_dict()})
        self.model.requires_grad_(False)
        for name in self.new:
            getattr(self.model.perception, name).requires_grad_(True)
        body = learner.perception.eval()
        self.train_data = self._prepare(train, body)
        if val is None:
            self.train_data, self.val_data = split_off_validation(self.train_data, "occupied")
        else:
            self.val_data = self._prepare(val, body)
        if not len(self.train_data["occupied"]):
            raise DataError(f"{cfg.scenes}: too few scenes to train on ({len(train['occupied'])}); generate more")
        self.scene_counts = {"train": len(self.train_data["occupied"]), "validation": len(self.val_data["occupied"])}

    @staticmethod
    @torch.no_grad()
    def _prepare(scenes: dict, body) -> dict:
        """The scenes' tensors and the frozen body's estimate of the bin's centre on each frame."""
        from ohil.models.images import images_to_tensor

        context = torch.as_tensor(scenes["descriptor"], dtype=torch.float32)
        state = torch.as_tensor(scenes["state"], dtype=torch.float32)
        centres = [
            body(images_to_tensor(scenes["image"][j : j + _CHUNK]), state[j : j + _CHUNK], context[j : j + _CHUNK])[
                "centre"
            ][:, 3:5]
            for j in range(0, len(state), _CHUNK)
        ]
        return {
            "image": scenes["image"],
            "context": context,
            "centre": torch.cat(centres),
            "occupied": torch.as_tensor(scenes["occupied"]).float(),
        }

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng(derive_seed(self.seed, step))
        idx = np.sort(rng.integers(0, len(self.train_data["occupied"]), self.cfg.batch_size))
        return self._rows(self.train_data, idx)

    @staticmethod
    def _rows(data: dict, idx: np.ndarray) -> dict:
        from ohil.models.images import images_to_tensor

        return {
            "images": images_to_tensor(data["image"][idx]),
            "context": data["context"][idx],
            "centre": data["centre"][idx],
            "occupied": data["occupied"][idx],
        }

    def logits(self, model, batch: dict) -> torch.Tensor:
        """(N, 4) the slot look's logits (the look reads the image alone, never the trunk's maps)."""
        perception = model.perception
        n = len(batch["images"])
        feats = perception.slot_features(
            torch.zeros(n, 1, 1, 1), batch["centre"], batch["context"], batch["images"]
        )  # fmt: skip
        return perception.slot_head_layers()(feats)[..., 0]

    def loss(self, model, batch: dict) -> tuple[torch.Tensor, dict[str, float]]:
        logits = self.logits(model, batch)
        loss = F.binary_cross_entropy_with_logits(logits, batch["occupied"])
        return loss, {}

    def validate(self, model) -> dict[str, float]:
        n = len(self.val_data["occupied"])
        logits = torch.cat(
            [
                self.logits(model, self._rows(self.val_data, np.arange(j, min(j + _CHUNK, n))))
                for j in range(0, n, _CHUNK)
            ]
        )
        occupied = self.val_data["occupied"]
        full, called = occupied.bool(), logits > 0
        return {
            "val_loss": float(F.binary_cross_entropy_with_logits(logits, occupied)),
            "val_slot_missed": float((full & ~called).sum() / max(int(full.sum()), 1)),
            "val_slot_called_full": float((~full & called).sum() / max(int((~full).sum()), 1)),
            "val_scenes_with_a_wrong_spot": float(((full != called).any(1)).float().mean()),
        }

    def config(self) -> dict:
        """The body's own task config with the new slot look, and what trained it (under ``slot``)."""
        return {
            **self.body_task,
            "model": to_dict(self.model.config),
            "slot": {
                **to_dict(self.cfg),
                "body_source": self.body_source,
                "new_parameters": self.new,
                "scene_counts": self.scene_counts,
            },
        }


def train_slot(cfg: SlotConfig, loop, out: str | Path, resume: bool = False, max_minutes: float | None = None) -> dict:
    """Train the slot look of ``cfg`` through the shared loop into the run folder ``out``."""
    import os

    from ohil.train.loop import train

    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise UserError("`ohil train slot` runs in one process (a small head); run it without torchrun")
    task = SlotTrainable(cfg, loop.seed)
    return train(task, loop, out, resume=resume, max_minutes=max_minutes)

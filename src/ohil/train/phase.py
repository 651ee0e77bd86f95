"""Training a phase predictor on one embodiment's primitive demos: MSE to t/T, Adam."""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import torch

from ohil.config import to_dict
from ohil.data.dataset import PhaseBatchSampler, PrimitiveDataset
from ohil.models.images import images_to_tensor, random_shift
from ohil.models.phase import PhaseNetConfig, PhasePredictor


@dataclass
class PhaseTrainConfig:
    """What a phase-predictor run trains on."""

    batch_size: int = 8
    """Whole demos per step."""
    shift: int = 2
    """Random image shift in pixels (augmentation; 0: none)."""
    val_demos: int = 64
    """Validation demos scored each evaluation (fixed subset)."""

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.shift < 0 or self.val_demos < 1:
            raise ValueError("batch_size and val_demos must be positive, shift non-negative")


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mask = mask.float()
    return ((pred - target) ** 2 * mask).sum() / mask.sum().clamp_min(1.0)


class PhaseTrainable:
    kind = PhasePredictor.kind

    def __init__(
        self, dataset: PrimitiveDataset, embodiment: str, net: PhaseNetConfig, cfg: PhaseTrainConfig, seed: int
    ):
        self.dataset, self.embodiment, self.net_cfg, self.cfg, self.seed = dataset, embodiment, net, cfg, seed
        torch.manual_seed(seed)
        self.model = PhasePredictor(net)
        self.sampler = PhaseBatchSampler(dataset, embodiment, cfg.batch_size, split="train", seed=seed)
        valid = dataset.demo_names("valid", embodiment)
        self.validation_split = "valid" if valid else "train"
        if not valid:
            warnings.warn(
                f"{dataset.path} has no validation {embodiment} demos: the phase predictor validates on the training "
                "split, so best.pt is chosen on training data (recorded in the run's config as validation_split = "
                "train)",
                stacklevel=2,
            )
            valid = dataset.demo_names("train", embodiment)
        rng = np.random.default_rng(seed)
        self.val_names = [
            valid[i] for i in sorted(rng.choice(len(valid), min(cfg.val_demos, len(valid)), replace=False))
        ]
        self.mean_length = float(np.mean([dataset.demos[n].length for n in self.sampler.names]))

    def config(self) -> dict:
        return {
            "data": str(self.dataset.path),
            "env_config": self.dataset.attrs.get("env_config"),
            "embodiment": self.embodiment,
            "validation_split": self.validation_split,
            "net": to_dict(self.net_cfg),
            "train": to_dict(self.cfg),
            "seed": self.seed,
            "mean_train_length": self.mean_length,
        }

    def sample_batch(self, step: int) -> dict:
        self.sampler.rng = np.random.default_rng([self.seed, step])
        batch = self.sampler.sample()
        batch["shift"] = self.sampler.rng.integers(0, 2 * self.cfg.shift + 1, (self.cfg.batch_size, 2))
        return batch

    def loss(self, model, batch):
        frames = random_shift(images_to_tensor(batch["image"]), batch["shift"], self.cfg.shift)
        pred = model(frames)
        return masked_mse(pred, torch.as_tensor(batch["phase"]), torch.as_tensor(batch["mask"])), {}

    def validate(self, model) -> dict[str, float]:
        mse, base, count = 0.0, 0.0, 0
        for i in range(0, len(self.val_names), 8):
            b = self.sampler.batch(self.val_names[i : i + 8])
            pred = model(images_to_tensor(b["image"]))
            m = torch.as_tensor(b["mask"])
            target = torch.as_tensor(b["phase"])
            n = float(m.sum())
            mse += float(masked_mse(pred, target, m)) * n
            t = torch.arange(1, target.shape[1] + 1).float().expand_as(target)
            base += float(masked_mse((t / self.mean_length).clamp(max=1.0), target, m)) * n
            count += n
        return {"val_loss": mse / count, "val_time_only_baseline": base / count}

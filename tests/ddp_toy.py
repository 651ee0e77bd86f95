"""A toy Trainable for the training-loop tests, runnable under torchrun.

Usage: ``torchrun --nproc_per_node 2 tests/ddp_toy.py OUT_DIR STEPS`` writes OUT_DIR/params.pt.
"""

from __future__ import annotations

import sys

import numpy as np
import torch
from torch import nn


class Toy:
    kind = "toy-regression"

    def __init__(self, seed: int = 0, batch_size: int = 8, nan_at: int | None = None):
        torch.manual_seed(seed)
        self.model = nn.Sequential(nn.Linear(3, 16), nn.Tanh(), nn.Linear(16, 1))
        self.seed, self.batch_size, self.nan_at = seed, batch_size, nan_at
        self.w = np.array([0.5, -1.0, 2.0], np.float32)

    def config(self) -> dict:
        return {"seed": self.seed, "batch_size": self.batch_size}

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng([self.seed, step])
        x = rng.normal(size=(self.batch_size, 3)).astype(np.float32)
        return {"x": x, "y": (x @ self.w)[:, None]}

    def loss(self, model, batch):
        pred = model(torch.as_tensor(batch["x"]))
        loss = ((pred - torch.as_tensor(batch["y"])) ** 2).mean()
        if self.nan_at is not None and self.calls == self.nan_at:
            loss = loss * float("nan")
        self.calls += 1
        return loss, {}

    calls = 0

    def validate(self, model) -> dict:
        b = self.sample_batch(10**6)
        with torch.no_grad():
            return {"val_loss": float(((model(torch.as_tensor(b["x"])) - torch.as_tensor(b["y"])) ** 2).mean())}


if __name__ == "__main__":
    from ohil.train.loop import LoopConfig, train

    out, steps = sys.argv[1], int(sys.argv[2])
    toy = Toy()
    train(toy, LoopConfig(steps=steps, eval_every=steps, lr=1e-2), out)
    if int(__import__("os").environ.get("RANK", "0")) == 0:
        torch.save(toy.model.state_dict(), f"{out}/params.pt")

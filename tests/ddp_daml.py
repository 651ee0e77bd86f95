"""DAML meta-training under torchrun, for the DDP equivalence test.

Usage: ``torchrun --nproc_per_node N tests/ddp_daml.py DATA OUT STEPS`` writes OUT/params.pt.
"""

from __future__ import annotations

import dataclasses
import os
import sys

import torch

from ohil.config import get_preset
from ohil.data.dataset import PrimitiveDataset
from ohil.train.daml import DAMLTrainable
from ohil.train.loop import LoopConfig, train

if __name__ == "__main__":
    data, out, steps = sys.argv[1], sys.argv[2], int(sys.argv[3])
    torch.set_num_threads(1)
    cfg = dataclasses.replace(get_preset("tiny").daml, meta_batch=4, frames=4, shift=1, first_order=False)
    task = DAMLTrainable(PrimitiveDataset(data), "demonstrator", cfg, seed=0)
    train(task, LoopConfig(steps=steps, eval_every=steps), out)
    if int(os.environ.get("RANK", "0")) == 0:
        torch.save(task.model.state_dict(), f"{out}/params.pt")

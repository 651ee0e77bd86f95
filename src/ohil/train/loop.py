"""One training loop for every model: progress, logs, validation, checkpoints, resume, DDP.

A model's training is described by a :class:`Trainable` (how to sample the global batch
of a step, the loss, the validation metrics); :func:`train` does everything else:

- a progress bar with rate and ETA, TensorBoard scalars and a ``metrics.jsonl`` log;
- validation every ``eval_every`` steps, ``best.pt`` by validation loss (for evaluation and
  ``--init``, so without the optimiser's state: resume reads ``last.pt``);
- atomic checkpoints (temporary file, then rename) holding the resolved config, the model
  kind, the optimiser and every random state; the last ``keep_last`` are kept;
- ``resume=True`` continues a killed run from ``last.pt`` exactly where it stopped;
- a non-finite or exploding loss stops the run with an error naming the last good
  checkpoint, which is left untouched;
- ``max_minutes``: past the budget it checkpoints and returns cleanly;
- under ``torchrun`` (``WORLD_SIZE`` > 1) the model is wrapped in DistributedDataParallel
  (gloo on CPU, NCCL on GPUs); every rank draws the same global batch and keeps its own
  slice, so N processes compute what one process does with the whole batch.
"""

from __future__ import annotations

import json
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import torch
import torch.distributed as dist
from torch import nn

from ohil.checkpoints import CheckpointError, atomic_save, load_checkpoint, load_weights  # noqa: F401 - re-exported
from ohil.config import atomic_write_text, save_json, to_dict
from ohil.errors import UserError
from ohil.faults import kill_point
from ohil.progress import tqdm
from ohil.provenance import provenance


class TrainingDiverged(RuntimeError):
    """The loss became non-finite or exploded; the last good checkpoint is kept."""


@dataclass
class LoopConfig:
    """Settings of the shared training loop."""

    steps: int = 1000
    """Optimiser steps in all."""
    lr: float = 1e-3
    """Adam learning rate."""
    eval_every: int = 100
    """Validate (and checkpoint) every this many steps."""
    keep_last: int = 3
    """Periodic checkpoints kept besides ``last.pt`` and ``best.pt``."""
    grad_clip: float = 10.0
    """Clip the global gradient norm to this (0: no clipping)."""
    explode_factor: float = 1e4
    """Stop if a loss exceeds this many times the first loss."""
    seed: int = 0
    """Seeds model initialisation, batches and dropout."""
    lr_schedule: str = "constant"
    """``constant``, or ``cosine``: the learning rate falls from ``lr`` to 0 along a half
    cosine over ``steps`` (a function of the step alone, so a resumed run follows it)."""

    @classmethod
    def capped(cls, steps: int, lr: float, eval_every: int, seed: int, lr_schedule: str = "constant") -> LoopConfig:
        """A run of ``steps`` that validates every ``eval_every`` steps, or once at its end
        when it is shorter than that (what every training command runs)."""
        return cls(steps=steps, lr=lr, eval_every=min(eval_every, steps), seed=seed, lr_schedule=lr_schedule)

    @classmethod
    def of(cls, cfg, seed: int) -> LoopConfig:
        """The loop of a :class:`~ohil.config.BCConfig` run (steps, lr, eval_every, lr_schedule)."""
        return cls.capped(cfg.steps, cfg.lr, cfg.eval_every, seed, cfg.lr_schedule)

    def lr_at(self, step: int) -> float:
        """The learning rate of step ``step``."""
        if self.lr_schedule == "cosine":
            return self.lr * 0.5 * (1.0 + math.cos(math.pi * min(step, self.steps) / self.steps))
        return self.lr

    def __post_init__(self) -> None:
        if self.steps < 1 or self.eval_every < 1 or self.keep_last < 1:
            raise UserError("steps, eval_every and keep_last must be at least 1")
        if self.lr <= 0:
            raise UserError(f"lr must be positive, got {self.lr}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise UserError(f"unknown lr schedule {self.lr_schedule!r}; choose constant or cosine")


class Trainable(Protocol):
    kind: str
    model: nn.Module

    def sample_batch(self, step: int) -> dict[str, Any]:
        """The global batch of ``step`` (a pure function of the seed and step)."""

    def loss(self, model: nn.Module, batch: dict[str, Any]) -> tuple[torch.Tensor, dict[str, float]]:
        """Mean loss over the batch and extra scalars to log."""

    def validate(self, model: nn.Module) -> dict[str, float]:
        """Validation metrics; must include ``val_loss``."""

    def config(self) -> dict:
        """The resolved configuration, saved beside the outputs and in every checkpoint."""

    # Optional: ``config_defaults() -> dict``, shaped like ``config()``, giving the values of
    # settings that runs saved before they existed ran with (see :func:`config_changes`).


_MISSING = object()


def config_changes(stored: Any, current: Any, defaults: Any = None, path: str = "") -> list[str]:
    """Dotted paths of the settings where a stored run's config differs from ``current``.

    A setting the stored run does not record (it predates the option) counts as its value
    in ``defaults``, the behaviour the run had: so adding an option, off by default, leaves
    older runs resumable, while turning it on for one of them is a change.
    """
    if isinstance(stored, dict) and isinstance(current, dict):
        defaults = defaults if isinstance(defaults, dict) else {}
        out = []
        for key in sorted(set(stored) | set(current), key=str):
            sub = f"{path}.{key}" if path else str(key)
            old = stored.get(key, defaults.get(key, _MISSING))
            out += config_changes(old, current.get(key, _MISSING), defaults.get(key), sub)
        return out
    return [] if stored == current else [path or "<root>"]


def _dist_info() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
    return (dist.get_rank(), world) if world > 1 else (0, 1)


def shard_batch(batch: dict[str, Any], rank: int, world: int) -> dict[str, Any]:
    """This rank's slice of a global batch (split along the first axis)."""
    if world == 1:
        return batch
    out = {}
    for k, v in batch.items():
        n = len(v)
        if n % world:
            raise UserError(f"batch size {n} does not split over {world} processes")
        out[k] = v[rank * n // world : (rank + 1) * n // world]
    return out


def _rng_state() -> dict:
    return {"torch": torch.get_rng_state(), "numpy": np.random.get_state()}


RUN_LENGTH_KEYS = ("daml.steps", "bc.steps", "train.steps")
"""Settings that only say how long a run is: a resumed run may change them."""


def _non_finite_inputs(batch: dict[str, Any]) -> list[str]:
    """Names of the batch's floating arrays that hold NaN or infinite values."""
    bad = []
    for k, v in batch.items():
        arr = v.numpy() if isinstance(v, torch.Tensor) else v
        if isinstance(arr, np.ndarray) and np.issubdtype(arr.dtype, np.floating) and not np.all(np.isfinite(arr)):
            bad.append(k)
    return bad


def _truncate_log(path: Path, step: int) -> None:
    """Drop the rows of ``metrics.jsonl`` after ``step``: a kill between appending a row and
    saving its checkpoint leaves one that the resumed run writes again."""
    if not path.exists():
        return
    rows = [line for line in path.read_text().splitlines() if line.strip()]
    keep = [line for line in rows if json.loads(line).get("step", 0) <= step]
    if len(keep) != len(rows):
        atomic_write_text(path, "".join(line + "\n" for line in keep))


def train(
    task: Trainable, loop: LoopConfig, out: str | Path, resume: bool = False, max_minutes: float | None = None
) -> dict:
    """Train ``task.model``; returns a summary (steps done, last and best validation loss)."""
    out = Path(out)
    rank, world = _dist_info()
    main = rank == 0
    model = task.model
    # A task may give parameter groups, each with an ``lr_scale`` on the schedule's rate
    # (e.g. a body fine-tuned more gently than the head that learns from nothing).
    groups = task.param_groups() if hasattr(task, "param_groups") else model.parameters()
    optimizer = torch.optim.Adam(groups, lr=loop.lr)
    # Which command and code made the run (its latest start, on a resume): beside its settings,
    # so that a checkpoint copied out of the run still says where it came from.
    config = {"kind": task.kind, "loop": to_dict(loop), "task": task.config(), "provenance": provenance(loop.seed)}
    start_step, best, history, first_loss, seconds_before = 0, math.inf, [], None, 0.0
    last = out / "last.pt"
    if last.exists() and not resume:
        raise CheckpointError(
            f"{out} already holds a run ({last}); pass --resume to continue it or choose another --out"
        )
    if resume and last.exists():
        ckpt = load_checkpoint(last, task.kind)
        defaults = task.config_defaults() if hasattr(task, "config_defaults") else {}
        changed = config_changes(ckpt["config"]["task"], config["task"], defaults)
        # A longer run is the same run: its step count may grow (``--steps N --resume``).
        changed = [c for c in changed if c not in RUN_LENGTH_KEYS]
        if changed:
            raise CheckpointError(
                f"{last}: made with another configuration ({', '.join(changed)}); resume needs the same data and "
                "model settings: rerun with the run's own options (its config.json) or choose another --out"
            )
        model.load_state_dict(ckpt["model"])
        optimizer.load_state_dict(ckpt["optimizer"])
        torch.set_rng_state(ckpt["rng"]["torch"])
        np.random.set_state(ckpt["rng"]["numpy"])
        start_step, best, first_loss = ckpt["step"], ckpt["best_val"], ckpt.get("first_loss")
        seconds_before = float(ckpt.get("seconds", 0.0))
        history = ckpt.get("history", [])
        if main:
            _truncate_log(out / "metrics.jsonl", start_step)
    if main:
        out.mkdir(parents=True, exist_ok=True)
        save_json(out / "config.json", config)
    net = model
    if world > 1:
        net = nn.parallel.DistributedDataParallel(
            model, find_unused_parameters=getattr(task, "find_unused_parameters", False)
        )
    writer = None
    if main:
        from torch.utils.tensorboard import SummaryWriter

        writer = SummaryWriter(str(out / "tb"), purge_step=start_step or None)

    def checkpoint(step: int, val: float | None) -> None:
        nonlocal best
        if not main:
            return
        state = {
            "kind": task.kind,
            "config": config,
            "step": step,
            "model": model.state_dict(),
            "optimizer": optimizer.state_dict(),
            "rng": _rng_state(),
            "best_val": min(best, val) if val is not None else best,
            "first_loss": first_loss,
            "history": history,
            "seconds": seconds_before + time.monotonic() - started,
        }
        periodic = out / "checkpoints" / f"step_{step:07d}.pt"
        periodic.parent.mkdir(exist_ok=True)
        atomic_save(state, periodic)
        for old in sorted(periodic.parent.glob("step_*.pt"))[: -loop.keep_last]:
            old.unlink()
        if val is not None and val < best:
            best = val
            state["best_val"] = best
            atomic_save({k: v for k, v in state.items() if k != "optimizer"}, out / "best.pt")
        atomic_save(state, last)

    started = time.monotonic()
    step = start_step
    stopped_early = False
    bar = tqdm(total=loop.steps, initial=start_step, desc=task.kind, unit="step", disable=not main)
    model.train()
    while step < loop.steps:
        torch.manual_seed(loop.seed * 1_000_003 + step * world + rank)  # dropout: reproducible per step
        batch = shard_batch(task.sample_batch(step), rank, world)
        loss, scalars = task.loss(net, batch)
        value = float(loss.detach())
        if first_loss is None:
            first_loss = value
        if not math.isfinite(value) or value > loop.explode_factor * max(first_loss, 1e-8):
            good = f"{last} (step {history[-1]['step']})" if history and last.exists() else "none yet"
            if last.exists():
                left = (
                    f" {out} keeps its checkpoints, config.json and tb/: after the fix, a rerun with --resume "
                    f"continues from {last}"
                )
            else:
                left = (
                    f" {out} keeps only config.json and tb/ (no checkpoint yet): after the fix, a rerun starts over "
                    "and writes them anew"
                )
            bad = _non_finite_inputs(batch)
            if bad:
                raise TrainingDiverged(
                    f"loss became {value:.4g} at step {step}: the batch itself holds NaN or infinite values in "
                    f"{', '.join(bad)}; the data is corrupt, not the learning rate: check it with `ohil data validate` "
                    f"and regenerate or re-import it (last good checkpoint: {good}).{left}"
                )
            raise TrainingDiverged(
                f"loss became {value:.4g} at step {step} (first loss {first_loss:.4g}); last good checkpoint: {good}. "
                f"Lower the learning rate (or check the data).{left}"
            )
        for group in optimizer.param_groups:
            group["lr"] = loop.lr_at(step) * group.get("lr_scale", 1.0)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grad_norm = nn.utils.clip_grad_norm_(model.parameters(), loop.grad_clip if loop.grad_clip > 0 else math.inf)
        optimizer.step()
        step += 1
        bar.update()
        bar.set_postfix(loss=f"{value:.4f}")
        if writer is not None:
            writer.add_scalar("train/loss", value, step)
            writer.add_scalar("train/grad_norm", float(grad_norm), step)
            for k, v in scalars.items():
                writer.add_scalar(f"train/{k}", v, step)
        budget_hit = max_minutes is not None and (time.monotonic() - started) / 60 >= max_minutes
        if step % loop.eval_every == 0 or step == loop.steps or budget_hit:
            model.eval()
            with torch.no_grad():
                metrics = task.validate(model) if main else {}
            model.train()
            record = {"step": step, "train_loss": value, **metrics}
            history.append(record)
            if main:
                for k, v in metrics.items():
                    writer.add_scalar(f"val/{k}", v, step)
                with open(out / "metrics.jsonl", "a") as f:
                    f.write(json.dumps(record) + "\n")
                kill_point("after-metrics", step)
            checkpoint(step, metrics.get("val_loss"))
        if budget_hit and step < loop.steps:
            stopped_early = True
            break
    bar.close()
    if writer is not None:
        writer.close()
    if world > 1:
        dist.barrier()
    summary = {
        "steps": step,
        "finished": step >= loop.steps,
        "stopped_by_time_budget": stopped_early,
        "best_val_loss": best,
        "last": history[-1] if history else None,
        "seconds": time.monotonic() - started,
        "seconds_all_runs": seconds_before + time.monotonic() - started,
    }
    if main:
        atomic_write_text(out / "summary.json", json.dumps(summary, indent=2) + "\n")
    return summary

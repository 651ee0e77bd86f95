"""Checkpoint files: atomic saving, loading with a kind check, loading weights.

Below every model and the training loop, so models and evaluations can load checkpoints
without importing training code.
"""

from __future__ import annotations

import hashlib
import io
import os
from pathlib import Path

import torch
from torch import nn

from ohil.errors import UserError


class CheckpointError(UserError):
    """A checkpoint is missing, corrupt, or of another kind of model."""


def atomic_save(obj: dict, path: Path) -> None:
    """``torch.save`` to a temporary file, then rename: a kill never leaves half a file."""
    from ohil.errors import check_writable, refused_write

    tmp = path.with_name(f".{path.name}.tmp")
    check_writable(tmp, path)
    try:
        torch.save(obj, tmp)
        os.replace(tmp, path)
    except PermissionError as err:
        Path(tmp).unlink(missing_ok=True)
        raise refused_write(path, err) from err


def load_checkpoint(path: str | Path, kind: str | None = None) -> dict:
    """Load a checkpoint (a file, or a run folder's ``best.pt`` / ``last.pt``), checking its kind."""
    path = Path(path)
    if path.is_dir():
        path = next((p for p in (path / "best.pt", path / "last.pt") if p.exists()), path / "best.pt")
    if not path.exists():
        raise CheckpointError(f"{path}: no checkpoint; train one first (e.g. `ohil train phase --out RUN_DIR`)")
    data = path.read_bytes()  # once: for the weights and for the file's hash
    try:
        ckpt = torch.load(io.BytesIO(data), map_location="cpu", weights_only=False)
    except Exception as err:  # noqa: BLE001 - torch raises many kinds on a bad file
        raise CheckpointError(f"{path}: not a readable checkpoint ({err}); it may be truncated") from err
    if not isinstance(ckpt, dict) or "kind" not in ckpt or "model" not in ckpt:
        raise CheckpointError(f"{path}: not an ohil checkpoint")
    if kind is not None and ckpt["kind"] != kind:
        raise CheckpointError(f"{path}: a {ckpt['kind']!r} checkpoint, but a {kind!r} one is needed")
    ckpt["path"] = str(path)
    ckpt["sha256"] = hashlib.sha256(data).hexdigest()  # which file it was, should it be replaced
    return ckpt


def load_weights(model: nn.Module, ckpt: dict, new_ok: bool = False) -> list[str]:
    """Load a checkpoint's weights, with a clear error if they do not fit this model.

    With ``new_ok`` the model may have weights the checkpoint lacks (a part added on top of
    an earlier run); they keep their initial values and their names are returned. A weight
    of the checkpoint that the model lacks, or one of another shape, is an error either way.
    """
    theirs = ckpt["model"]
    if new_ok:
        own = model.state_dict()
        misfit = sorted(set(theirs) - set(own)) + sorted(
            k for k in set(theirs) & set(own) if theirs[k].shape != own[k].shape
        )
        if misfit:
            raise CheckpointError(
                f"{ckpt.get('path', 'checkpoint')}: its weights do not fit this {ckpt['kind']} "
                f"({', '.join(misfit[:3])})"
            )
        model.load_state_dict(theirs, strict=False)
        return sorted(set(own) - set(theirs))
    try:
        model.load_state_dict(theirs)
    except RuntimeError as err:
        raise CheckpointError(
            f"{ckpt.get('path', 'checkpoint')}: its weights do not fit this version's {ckpt['kind']} "
            f"({str(err).splitlines()[0]}); retrain it with this version of ohil"
        ) from err
    return []

"""The primitive phase predictor: conv encoder + LSTM regressing t/T from the frames so far.

Two encoders: the paper's (below), trained end to end, and a ``small`` per-frame body
that is pre-trained on short clips, frozen, and whose features are cached so the LSTM
trains in minutes (:mod:`ohil.train.phase`). Two outputs: the paper's regressed phase,
or ``remaining`` (frames left), from which the phase is t / (t + left).

As in the paper: 5 conv layers of 64 3x3 filters with layer norm and swish, an LSTM of 50
units and a linear layer to the phase, dropout 0.5 on the conv features and on the LSTM
output (the paper's dropout inside every conv layer is ``dropout_placement="every-conv"``;
see :class:`PhaseNetConfig` for why it is not the default).
Its input is images only: no robot state, no time index.

The same module runs whole sequences (training) and one frame at a time (segmentation and
switching): ``step`` carries the LSTM state, costs O(1) per frame, and gives the same
phases as ``forward`` on the whole prefix (tested). ``reset`` starts a new primitive.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ohil.errors import UserError
from ohil.models.images import images_to_tensor

DEFAULT_EPS = 0.03
"""The paper's phase threshold, 1 - eps, when a predictor was never calibrated."""


ENCODERS = ("paper", "small")
OUTPUTS = ("phase", "remaining")


@dataclass
class PhaseNetConfig:
    """Architecture of the phase predictor."""

    image_size: tuple[int, int] = (64, 64)
    """Input (height, width); must match the data."""
    encoder: str = "paper"
    """``paper``: 5 conv layers of ``channels`` filters, flattened into the LSTM (the paper's,
    trained end to end). ``small``: 4 stride-2 conv layers of ``channels`` filters and a
    linear layer to ``feature_dim``: a per-frame body cheap enough to pre-train on short
    clips, freeze and cache (``ohil train phase --body-steps``)."""
    channels: int = 64
    """Filters per conv layer."""
    conv_layers: int = 5
    """Number of 3x3 conv layers (``paper`` encoder); the first four have stride 2."""
    feature_dim: int = 64
    """Per-frame feature size of the ``small`` encoder."""
    hidden: int = 50
    """LSTM units."""
    dropout: float = 0.5
    """Dropout rate on the conv features and on the LSTM output."""
    dropout_placement: str = "features"
    """``features``: dropout on the conv stack's output (the LSTM input) and the LSTM output.
    ``every-conv``: also inside every conv layer, before its layer norm, as the paper
    describes; measured here, that makes inference (dropout off) disagree with training:
    the robot predictor's validation MSE was 0.34 in eval mode against 0.016 in training."""
    output: str = "phase"
    """``phase``: a linear head regressing t/T (the paper's). ``remaining``: a second head
    predicts the frames left, r (clipped at ``remaining_clip``), and the phase is
    t / (t + r) with t the frames since the last reset: it reaches 1 exactly when the
    network says nothing is left, where a regressed t/T saturates below it. Where r is at
    its clip (far from the end) the regressed phase p gives r = t (1 - p) / p instead."""
    remaining_clip: int = 16
    """Frames-left targets are clipped here (``remaining`` output)."""

    def __post_init__(self) -> None:
        if self.dropout_placement not in ("features", "every-conv"):
            raise UserError(f"dropout_placement must be features or every-conv, got {self.dropout_placement!r}")
        if self.encoder not in ENCODERS:
            raise UserError(f"unknown phase encoder {self.encoder!r}; choose from {ENCODERS}")
        if self.output not in OUTPUTS:
            raise UserError(f"unknown phase output {self.output!r}; choose from {OUTPUTS}")
        self.image_size = tuple(int(s) for s in self.image_size)
        if min(self.conv_layers, self.channels, self.hidden, self.feature_dim, self.remaining_clip) < 1:
            raise UserError("conv_layers, channels, hidden, feature_dim and remaining_clip must be positive")
        if not 0.0 <= self.dropout < 1.0:
            raise UserError(f"dropout must be in [0, 1), got {self.dropout}")


class SmallBody(nn.Module):
    """Per-frame encoder: 4 stride-2 3x3 convs (layer norm, swish) and a linear layer."""

    def __init__(self, image_size: tuple[int, int], channels: int, feature_dim: int):
        super().__init__()
        layers, c_in = [], 3
        h, w = image_size
        for _ in range(4):
            layers += [nn.Conv2d(c_in, channels, 3, stride=2, padding=1), nn.GroupNorm(1, channels), nn.SiLU()]
            c_in = channels
            h, w = (h - 1) // 2 + 1, (w - 1) // 2 + 1
        self.conv = nn.Sequential(*layers)
        self.fc = nn.Linear(channels * h * w, feature_dim)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.fc(self.conv(x).flatten(1))


def _paper_encoder(config: PhaseNetConfig) -> tuple[nn.Sequential, int]:
    layers, c_in = [], 3
    h, w = config.image_size
    every = config.dropout_placement == "every-conv"
    for i in range(config.conv_layers):
        stride = 2 if i < 4 else 1
        layers += [nn.Conv2d(c_in, config.channels, 3, stride=stride, padding=1)]
        if every:
            layers.append(nn.Dropout(config.dropout))
        layers += [nn.GroupNorm(1, config.channels), nn.SiLU()]  # layer norm over (C, H, W); swish
        c_in = config.channels
        h, w = (h - 1) // stride + 1, (w - 1) // stride + 1
    if not every:
        # After the last norm: nothing downstream re-normalises the dropped features.
        layers.append(nn.Dropout(config.dropout))
    return nn.Sequential(*layers), config.channels * h * w


class PhasePredictor(nn.Module):
    """phi(o_1..o_t) -> phase in ~[0, 1]."""

    kind = "phase-predictor"

    def __init__(self, config: PhaseNetConfig | None = None):
        super().__init__()
        self.config = config = config or PhaseNetConfig()
        if config.encoder == "paper":
            self.encoder, self.features = _paper_encoder(config)
            self.feature_dropout = nn.Identity()  # inside the encoder
        else:
            self.encoder = SmallBody(config.image_size, config.channels, config.feature_dim)
            self.features = config.feature_dim
            self.feature_dropout = nn.Dropout(config.dropout)
        self.lstm = nn.LSTM(self.features, config.hidden, batch_first=True)
        self.lstm_dropout = nn.Dropout(config.dropout)
        self.head = nn.Linear(config.hidden, 1 if config.output == "phase" else 2)
        self._state: tuple[torch.Tensor, torch.Tensor] | None = None
        self._t = 0

    def _check(self, x: torch.Tensor) -> None:
        if tuple(x.shape[-2:]) != self.config.image_size:
            h, w = self.config.image_size
            raise UserError(
                f"frames are {x.shape[-2]}x{x.shape[-1]} but {self._name()} was built for {h}x{w}: use data made at "
                f"{h}x{w} (the preset it was trained at) or retrain the predictor on this data"
            )

    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, T, 3, H, W) float -> (B, T, features): per-frame, no memory of other frames."""
        self._check(frames)
        b, t = frames.shape[:2]
        return self.encoder(frames.flatten(0, 1)).reshape(b, t, -1)

    def heads(self, features: torch.Tensor, state=None):
        """Raw head outputs (B, T, 1 or 2) of a feature sequence, and the LSTM state."""
        out, state = self.lstm(self.feature_dropout(features), state)
        return self.head(self.lstm_dropout(out)), state

    def phase_of(self, raw: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
        """Phases from raw head outputs; ``t`` (broadcastable) counts frames since the reset, from 1."""
        if self.config.output == "phase":
            return raw[..., 0]
        clip = self.config.remaining_clip
        left = clip * raw[..., 1].clamp_min(0.0)
        # Far from the end the frames-left head only says "at least clip"; there the
        # regressed phase p says how many: t (1 - p) / p.
        p = raw[..., 0].clamp(1e-3, 1.0)
        far = torch.maximum(left, t * (1 - p) / p)
        return t / (t + torch.where(left >= clip - 1, far, left))

    def forward(self, x: torch.Tensor, state=None, raw: bool = False) -> torch.Tensor:
        """Phases (B, T) of every prefix of ``x``: frames (B, T, 3, H, W) or per-frame
        features (B, T, features). ``raw=True``: the heads' outputs (B, T, 1 or 2) instead."""
        out, _ = self.heads(self.encode(x) if x.dim() == 5 else x, state)
        if raw:
            return out
        t = torch.arange(1, out.shape[1] + 1, dtype=out.dtype, device=out.device)
        return self.phase_of(out, t)

    # ---------------------------------------------------------------- streaming
    def reset(self) -> None:
        """Forget the frames seen so far: the next ``step`` starts a new primitive."""
        self._state, self._t = None, 0

    @torch.no_grad()
    def step_features(self, feature: torch.Tensor) -> float:
        """Feed one frame's features (features,); return the phase since ``reset``."""
        raw, self._state = self.heads(feature.reshape(1, 1, -1), self._state)
        self._t += 1
        return float(self.phase_of(raw, torch.tensor(float(self._t)))[0, 0])

    def fit(self, frames) -> np.ndarray:
        """uint8 frames (T, H, W, 3) at this predictor's input size: larger renders (a 128x128
        policy's env) are centre-cropped to its aspect and area-resized, as ``ohil segment``
        fits a phone video; smaller ones are refused (upsampling invents no detail)."""
        from ohil.video import fit_frames

        frames = np.asarray(frames)
        h, w = self.config.image_size
        if frames.shape[1:3] == (h, w):
            return frames
        if frames.ndim != 4 or frames.shape[1] < h or frames.shape[2] < w:
            raise UserError(
                f"frames of shape {frames.shape[1:]} for {self._name()}, which reads {h}x{w}: render at "
                f"{h}x{w} or larger (larger frames are area-resized), or retrain the predictor at this size"
            )
        return fit_frames(frames, (h, w))

    def _name(self) -> str:
        if hasattr(self, "checkpoint_path"):  # loaded: name which one, and its file
            return f"the {getattr(self, 'embodiment', '?')} phase predictor {self.checkpoint_path}"
        return "this phase predictor"

    @torch.no_grad()
    def step(self, frame) -> float:
        """Feed one uint8 (H, W, 3) frame, at the predictor's size or larger (:meth:`fit`);
        return the phase of everything since ``reset``."""
        frame = self.fit(np.asarray(frame)[None])[0]
        x = images_to_tensor(frame)[None, None].to(next(self.parameters()).device)
        return self.step_features(self.encode(x)[0, 0])

    @torch.no_grad()
    def frame_features(self, frames, batch: int = 512) -> torch.Tensor:
        """Per-frame features (T, features) of uint8 frames (T, H, W, 3) at the predictor's size
        or larger (:meth:`fit`), in eval mode."""
        out = []
        for i in range(0, len(frames), batch):
            out.append(self.encode(images_to_tensor(self.fit(frames[i : i + batch]))[None])[0])
        return torch.cat(out) if out else torch.zeros(0, self.features)

    def load_vgg16_first_layer(self, path: str | Path) -> None:
        """Initialise the first conv layer from a local VGG-16 state dict (``features.0.*``).

        VGG-16's first layer is 64 filters of 3x3 on RGB, as here. Weights are read with
        ``torch.load`` alone (no torchvision, no download).
        """
        if self.config.encoder != "paper":
            raise UserError("--vgg16 initialises the paper's encoder (64 filters of 3x3); this one is --encoder small")
        try:
            state = torch.load(path, map_location="cpu", weights_only=True)
        except FileNotFoundError as err:
            raise UserError(f"{path}: no such file (a VGG-16 state dict saved with torch.save)") from err
        except Exception as err:  # noqa: BLE001 - torch raises many kinds on a file that is not a checkpoint
            raise UserError(f"{path}: not a torch state dict ({type(err).__name__}); pass a VGG-16 .pth file") from err
        if not isinstance(state, dict):
            raise UserError(f"{path}: holds a {type(state).__name__}, not a VGG-16 state dict")
        if "state_dict" in state:
            state = state["state_dict"]
        weight, bias = state.get("features.0.weight"), state.get("features.0.bias")
        conv = self.encoder[0]
        if weight is None or bias is None:
            raise UserError(f"{path}: no features.0.weight / features.0.bias; is it a VGG-16 state dict?")
        if tuple(weight.shape) != tuple(conv.weight.shape) or tuple(bias.shape) != tuple(conv.bias.shape):
            raise UserError(
                f"{path}: features.0.weight has shape {tuple(weight.shape)}, expected {tuple(conv.weight.shape)} "
                "(VGG-16's first layer is 64 x 3 x 3 x 3)"
            )
        with torch.no_grad():
            conv.weight.copy_(weight)
            conv.bias.copy_(bias)


def load_phase_predictor(path: str | Path) -> PhasePredictor:
    """A trained phase predictor from a checkpoint file or run folder, in eval mode."""
    from ohil.checkpoints import CheckpointError, load_checkpoint, load_weights

    ckpt = load_checkpoint(path, kind=PhasePredictor.kind)
    try:
        task = ckpt["config"]["task"]
        model = PhasePredictor(PhaseNetConfig(**task["net"]))
        embodiment, mean_length = task["embodiment"], float(task["mean_train_length"])
    except (KeyError, TypeError) as err:
        raise CheckpointError(
            f"{ckpt['path']}: a phase-predictor checkpoint without its training config ({err!r} missing or "
            "malformed); retrain it with `ohil train phase`"
        ) from err
    load_weights(model, ckpt)
    model.eval()
    model.checkpoint_path = ckpt["path"]
    model.embodiment = embodiment
    model.env_config = task.get("env_config")
    model.mean_train_length = mean_length
    # The threshold chosen on validation videos (``ohil train phase --calibrate``), else the paper's.
    model.calibration = ckpt["config"].get("calibration")
    model.eps = float(model.calibration["eps"]) if model.calibration else DEFAULT_EPS
    model.min_tail = int(model.calibration.get("min_tail", 1)) if model.calibration else 1
    body = task.get("body") or {}
    model.training_seconds = {"body": body.get("seconds"), "predictor": ckpt.get("seconds")}
    return model

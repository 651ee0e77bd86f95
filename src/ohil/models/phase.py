"""The primitive phase predictor: conv encoder + LSTM regressing t/T from the frames so far.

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

import torch
from torch import nn

from ohil.models.images import images_to_tensor


@dataclass
class PhaseNetConfig:
    """Architecture of the phase predictor."""

    image_size: tuple[int, int] = (64, 64)
    """Input (height, width); must match the data."""
    channels: int = 64
    """Filters per conv layer."""
    conv_layers: int = 5
    """Number of 3x3 conv layers; the first four have stride 2."""
    hidden: int = 50
    """LSTM units."""
    dropout: float = 0.5
    """Dropout rate on the conv features and on the LSTM output."""
    dropout_placement: str = "features"
    """``features``: dropout on the conv stack's output (the LSTM input) and the LSTM output.
    ``every-conv``: also inside every conv layer, before its layer norm, as the paper
    describes; measured here, that makes inference (dropout off) disagree with training:
    the robot predictor's validation MSE was 0.34 in eval mode against 0.016 in training."""

    def __post_init__(self) -> None:
        if self.dropout_placement not in ("features", "every-conv"):
            raise ValueError(f"dropout_placement must be features or every-conv, got {self.dropout_placement!r}")
        self.image_size = tuple(int(s) for s in self.image_size)
        if self.conv_layers < 1 or self.channels < 1 or self.hidden < 1:
            raise ValueError("conv_layers, channels and hidden must be positive")
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"dropout must be in [0, 1), got {self.dropout}")


class PhasePredictor(nn.Module):
    """phi(o_1..o_t) -> phase in ~[0, 1]."""

    kind = "phase-predictor"

    def __init__(self, config: PhaseNetConfig | None = None):
        super().__init__()
        self.config = config = config or PhaseNetConfig()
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
        self.encoder = nn.Sequential(*layers)
        self.features = config.channels * h * w
        self.lstm = nn.LSTM(self.features, config.hidden, batch_first=True)
        self.lstm_dropout = nn.Dropout(config.dropout)
        self.head = nn.Linear(config.hidden, 1)
        self._state: tuple[torch.Tensor, torch.Tensor] | None = None

    def _check(self, x: torch.Tensor) -> None:
        if tuple(x.shape[-2:]) != self.config.image_size:
            h, w = self.config.image_size
            raise ValueError(f"frames are {x.shape[-2]}x{x.shape[-1]} but this phase predictor was built for {h}x{w}")

    def encode(self, frames: torch.Tensor) -> torch.Tensor:
        """(B, T, 3, H, W) float -> (B, T, features)."""
        b, t = frames.shape[:2]
        return self.encoder(frames.flatten(0, 1)).reshape(b, t, -1)

    def forward(self, frames: torch.Tensor, state=None) -> torch.Tensor:
        """Phases (B, T) of every prefix of ``frames`` (B, T, 3, H, W), floats in [0, 1]."""
        self._check(frames)
        out, _ = self.lstm(self.encode(frames), state)
        return self.head(self.lstm_dropout(out)).squeeze(-1)

    # ---------------------------------------------------------------- streaming
    def reset(self) -> None:
        """Forget the frames seen so far: the next ``step`` starts a new primitive."""
        self._state = None

    @torch.no_grad()
    def step(self, frame) -> float:
        """Feed one uint8 (H, W, 3) frame; return the phase of everything since ``reset``."""
        x = images_to_tensor(frame)[None, None].to(next(self.parameters()).device)
        self._check(x)
        out, self._state = self.lstm(self.encode(x), self._state)
        return float(self.head(self.lstm_dropout(out))[0, 0, 0])

    def load_vgg16_first_layer(self, path: str | Path) -> None:
        """Initialise the first conv layer from a local VGG-16 state dict (``features.0.*``).

        VGG-16's first layer is 64 filters of 3x3 on RGB, as here. Weights are read with
        ``torch.load`` alone (no torchvision, no download).
        """
        state = torch.load(path, map_location="cpu", weights_only=True)
        if isinstance(state, dict) and "state_dict" in state:
            state = state["state_dict"]
        weight, bias = state.get("features.0.weight"), state.get("features.0.bias")
        conv = self.encoder[0]
        if weight is None or bias is None:
            raise ValueError(f"{path}: no features.0.weight / features.0.bias; is it a VGG-16 state dict?")
        if tuple(weight.shape) != tuple(conv.weight.shape) or tuple(bias.shape) != tuple(conv.bias.shape):
            raise ValueError(
                f"{path}: features.0.weight has shape {tuple(weight.shape)}, expected {tuple(conv.weight.shape)} "
                "(VGG-16's first layer is 64 x 3 x 3 x 3)"
            )
        with torch.no_grad():
            conv.weight.copy_(weight)
            conv.bias.copy_(bias)


def load_phase_predictor(path: str | Path) -> PhasePredictor:
    """A trained phase predictor from a checkpoint file or run folder, in eval mode."""
    from ohil.train.loop import load_checkpoint, load_weights

    ckpt = load_checkpoint(path, kind=PhasePredictor.kind)
    model = PhasePredictor(PhaseNetConfig(**ckpt["config"]["task"]["net"]))
    load_weights(model, ckpt)
    model.eval()
    model.checkpoint_path = ckpt["path"]
    model.embodiment = ckpt["config"]["task"]["embodiment"]
    model.env_config = ckpt["config"]["task"].get("env_config")
    return model

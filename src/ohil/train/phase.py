"""Training a phase predictor on one embodiment's primitive demos.

Two paths, chosen by the network's ``encoder`` and ``PhaseTrainConfig.body_steps``:

- **end to end** (the paper's): conv encoder + LSTM on whole demos, MSE to t/T;
- **cached body**: a ``small`` per-frame body is first trained on short clips
  (:class:`BodyTrainable`: from ``clip`` consecutive frames, the phase and the frames left),
  then frozen; its features of every training frame are computed once
  (:class:`FeatureCache`, kept in the run folder and refused for another body), and the
  LSTM and heads train on whole demos of cached features in minutes.

Both score validation demos the same way (``val_loss``: the training objective, which
chooses ``best.pt``; ``val_phase_mse``: MSE of the streamed phase to t/T;
``val_end_error_frames``: how far from a demo's last frame its phase first passes 1 - 0.03).
"""

from __future__ import annotations

import hashlib
import io
import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from torch import nn

from ohil.config import to_dict
from ohil.data.dataset import PhaseBatchSampler, PrimitiveDataset
from ohil.errors import UserError
from ohil.models.images import images_to_tensor, random_shift
from ohil.models.phase import PhaseNetConfig, PhasePredictor

END_EPS = 0.03
"""The threshold ``val_end_error_frames`` measures crossings of (the paper's eps)."""


@dataclass
class PhaseTrainConfig:
    """What a phase-predictor run trains on."""

    batch_size: int = 8
    """Whole demos per step."""
    shift: int = 2
    """Random image shift in pixels (augmentation; 0: none)."""
    val_demos: int = 64
    """Validation demos scored each evaluation (fixed subset)."""
    end_weight: float = 0.0
    """Extra loss weight on a demo's last ``remaining_clip / 4`` frames (0: the paper's plain MSE)."""
    feature_noise: float = 0.0
    """Gaussian noise added to cached features in training (cached path only)."""

    def __post_init__(self) -> None:
        if self.batch_size < 1 or self.shift < 0 or self.val_demos < 1:
            raise UserError("batch_size and val_demos must be positive, shift non-negative")
        if self.end_weight < 0 or self.feature_noise < 0:
            raise UserError("end_weight and feature_noise must be non-negative")


@dataclass
class BodyTrainConfig:
    """Pre-training of the ``small`` body on short clips."""

    clip: int = 8
    """Consecutive frames a clip holds (the body sees each alone; a small head reads the clip)."""
    batch_size: int = 24
    """Clips per step."""
    end_share: float = 0.5
    """Share of clips that end in a demo's last 20 frames (where boundaries are decided)."""
    shift: int = 2
    """Random image shift in pixels."""
    val_clips: int = 400
    """Fixed validation clips."""

    def __post_init__(self) -> None:
        if min(self.clip, self.batch_size, self.val_clips) < 1 or self.shift < 0:
            raise UserError("clip, batch_size and val_clips must be positive, shift non-negative")
        if not 0 <= self.end_share <= 1:
            raise UserError(f"end_share must be in [0, 1], got {self.end_share}")


def masked_mse(pred: torch.Tensor, target: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    mask = mask.float()
    return ((pred - target) ** 2 * mask).sum() / mask.sum().clamp_min(1.0)


def phase_targets(lengths: torch.Tensor, t_max: int, clip: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per demo of ``lengths`` (B,), padded to ``t_max``: t/T, frames left clipped at ``clip``
    divided by ``clip``, and the mask of real frames; t counts from 1, so the last frame
    has phase 1 and nothing left."""
    t = torch.arange(1, t_max + 1, dtype=torch.float32)[None].expand(len(lengths), -1)
    T = lengths.float()[:, None]
    mask = t <= T
    phase = torch.where(mask, t / T, torch.zeros(()))
    left = torch.where(mask, (T - t).clamp(max=clip) / clip, torch.zeros(()))
    return phase, left, mask


def first_crossing_errors(phases: torch.Tensor, lengths: torch.Tensor, eps: float = END_EPS) -> list[int]:
    """Per demo: |frame where the phase first passes 1 - eps - last frame| (frames; a demo
    that never crosses counts its length)."""
    out = []
    for p, n in zip(phases, lengths.tolist(), strict=True):
        above = torch.nonzero(p[:n] > 1 - eps)
        out.append(abs(int(above[0, 0]) + 1 - n) if len(above) else n)
    return out


def _validation_names(dataset: PrimitiveDataset, embodiment: str, count: int, seed: int) -> tuple[list[str], str]:
    valid = dataset.demo_names("valid", embodiment)
    split = "valid" if valid else "train"
    if not valid:
        warnings.warn(
            f"{dataset.path} has no validation {embodiment} demos: the phase predictor validates on the training "
            "split, so best.pt is chosen on training data (recorded in the run's config as validation_split = train)",
            stacklevel=3,
        )
        valid = dataset.demo_names("train", embodiment)
    rng = np.random.default_rng(seed)
    return [valid[i] for i in sorted(rng.choice(len(valid), min(count, len(valid)), replace=False))], split


class PhaseTrainable:
    """The phase predictor on whole demos: images end to end, or features of a frozen body."""

    kind = PhasePredictor.kind

    def __init__(
        self,
        dataset: PrimitiveDataset,
        embodiment: str,
        net: PhaseNetConfig,
        cfg: PhaseTrainConfig,
        seed: int,
        body: dict | None = None,
        cache_path: str | Path | None = None,
    ):
        """``body``: a :class:`BodyTrainable` checkpoint; its body is loaded into the
        encoder and frozen, and training reads cached features (``cache_path``, if given,
        keeps them between runs)."""
        self.dataset, self.embodiment, self.net_cfg, self.cfg, self.seed = dataset, embodiment, net, cfg, seed
        torch.manual_seed(seed)
        self.model = PhasePredictor(net)
        self.sampler = PhaseBatchSampler(dataset, embodiment, cfg.batch_size, split="train", seed=seed)
        self.val_names, self.validation_split = _validation_names(dataset, embodiment, cfg.val_demos, seed)
        self.mean_length = float(np.mean([dataset.demos[n].length for n in self.sampler.names]))
        self.body = body
        self.cache: FeatureCache | None = None
        if body is not None:
            if net.encoder != "small":
                raise UserError("a pre-trained body needs the small encoder (--encoder small)")
            weights = {k.removeprefix("body."): v for k, v in body["model"].items() if k.startswith("body.")}
            self.model.encoder.load_state_dict(weights)
            for p in self.model.encoder.parameters():
                p.requires_grad_(False)
            names = self.sampler.names + [n for n in self.val_names if n not in set(self.sampler.names)]
            self.cache = FeatureCache.build(self.model, dataset, names, cache_path)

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
            "body": None
            if self.body is None
            else {"path": self.body.get("path"), "step": self.body.get("step"), "seconds": self.body.get("seconds")},
        }

    def sample_batch(self, step: int) -> dict:
        self.sampler.rng = np.random.default_rng([self.seed, step])
        names = [self.sampler.names[i] for i in self.sampler.rng.choice(len(self.sampler.names), self.cfg.batch_size)]
        if self.cache is not None:
            batch = self.cache.batch(names)
            batch["noise_seed"] = int(self.sampler.rng.integers(2**31))
            return batch
        batch = self.sampler.batch(names)
        batch["shift"] = self.sampler.rng.integers(0, 2 * self.cfg.shift + 1, (self.cfg.batch_size, 2))
        batch["length"] = batch["mask"].sum(1)
        return batch

    def _raw(self, model, batch, train: bool):
        if "features" in batch:
            feats = torch.as_tensor(batch["features"]).float()
            if train and self.cfg.feature_noise > 0:
                gen = torch.Generator().manual_seed(int(batch["noise_seed"]))
                feats = feats + self.cfg.feature_noise * torch.randn(feats.shape, generator=gen)
            return model(feats, raw=True)
        frames = images_to_tensor(batch["image"])
        if train:
            frames = random_shift(frames, batch["shift"], self.cfg.shift)
        return model(frames, raw=True)

    def objective(self, config: PhaseNetConfig, raw: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        """The training loss: squared errors of the heads to t/T (and frames left), the last
        frames weighted ``1 + end_weight``."""
        clip = config.remaining_clip
        phase, left, mask = phase_targets(lengths, raw.shape[1], clip)
        weight = mask.float() * (1 + self.cfg.end_weight * (left * clip < clip / 4).float())
        err = (raw[..., 0] - phase) ** 2
        if config.output == "remaining":
            err = err + (raw[..., 1] - left) ** 2
        return (err * weight).sum() / weight.sum()

    def loss(self, model, batch):
        net = model.module if hasattr(model, "module") else model
        raw = self._raw(model, batch, train=True)
        return self.objective(net.config, raw, torch.as_tensor(batch["length"])), {}

    @torch.no_grad()
    def validate(self, model) -> dict[str, float]:
        """``val_loss``: the training objective on validation demos (it chooses ``best.pt``);
        ``val_phase_mse``: MSE of the streamed phase to t/T, beside the time-only baseline's;
        ``val_end_error_frames``: |first crossing of 1 - 0.03 - last frame|."""
        mse, base, count, ends, objective, demos = 0.0, 0.0, 0, [], 0.0, 0
        for i in range(0, len(self.val_names), 8):
            names = self.val_names[i : i + 8]
            b = self.cache.batch(names) if self.cache is not None else self.sampler.batch(names)
            lengths = torch.as_tensor(b["length"] if "length" in b else b["mask"].sum(1))
            raw = self._raw(model, b, train=False)
            t = torch.arange(1, raw.shape[1] + 1, dtype=raw.dtype)
            pred = model.phase_of(raw, t)
            target, _, m = phase_targets(lengths, raw.shape[1], model.config.remaining_clip)
            n = float(m.sum())
            mse += float(masked_mse(pred, target, m)) * n
            base += float(masked_mse((t / self.mean_length).clamp(max=1.0).expand_as(target), target, m)) * n
            count += n
            ends += first_crossing_errors(pred, lengths)
            objective += float(self.objective(model.config, raw, lengths)) * len(names)
            demos += len(names)
        return {
            "val_loss": objective / demos,
            "val_phase_mse": mse / count,
            "val_time_only_baseline": base / count,
            "val_end_error_frames": float(np.mean(ends)),
        }


# ------------------------------------------------------------------ cached features
def state_digest(module: nn.Module) -> str:
    """A short hash of a module's weights: which body made a feature cache."""
    buf = io.BytesIO()
    for k, v in sorted(module.state_dict().items()):
        buf.write(k.encode())
        buf.write(v.detach().cpu().contiguous().numpy().tobytes())
    return hashlib.sha256(buf.getvalue()).hexdigest()[:16]


class FeatureCache:
    """Per-frame features of a frozen body for a list of demos (float16 in memory)."""

    def __init__(self, digest: str, names: list[str], features: dict[str, np.ndarray]):
        self.digest, self.names, self.features = digest, names, features

    @classmethod
    def build(
        cls, model: PhasePredictor, dataset: PrimitiveDataset, names: list[str], path: str | Path | None
    ) -> FeatureCache:
        """Load ``path`` if it was made by this body for these demos, else compute (and save)."""
        digest = state_digest(model.encoder)
        if path is not None and Path(path).exists():
            stored = torch.load(path, map_location="cpu", weights_only=False)
            if stored.get("digest") == digest and set(names) <= set(stored["features"]):
                return cls(digest, names, {n: stored["features"][n] for n in names})
            warnings.warn(f"{path}: made by another body or for other demos; recomputing it", stacklevel=2)
        from ohil.progress import tqdm

        model.encoder.eval()
        features = {}
        for name in tqdm(names, desc="cache body features", unit="demo"):
            features[name] = model.frame_features(dataset.read(name)["image"]).numpy().astype(np.float16)
        if path is not None:
            path = Path(path)
            path.parent.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.tmp")
            torch.save({"digest": digest, "features": features}, tmp)
            tmp.replace(path)
        return cls(digest, names, features)

    def batch(self, names: list[str]) -> dict[str, np.ndarray]:
        seqs = [self.features[n] for n in names]
        t_max = max(len(s) for s in seqs)
        out = np.zeros((len(seqs), t_max, seqs[0].shape[1]), np.float32)
        for i, s in enumerate(seqs):
            out[i, : len(s)] = s
        return {"features": out, "length": np.array([len(s) for s in seqs])}


# ------------------------------------------------------------------ body pre-training
class FrameBank:
    """Every frame of some demos in one array, with each demo's offset and length."""

    def __init__(self, dataset: PrimitiveDataset, names: list[str]):
        from ohil.progress import tqdm

        arrays = [dataset.read(n)["image"] for n in tqdm(names, desc="load frames", unit="demo", leave=False)]
        self.lengths = np.array([len(a) for a in arrays])
        self.starts = np.r_[0, np.cumsum(self.lengths)[:-1]]
        self.images = np.concatenate(arrays)


class ClipModel(nn.Module):
    """The body applied to each frame of a clip, and a small head reading the whole clip."""

    def __init__(self, net: PhaseNetConfig, clip: int):
        super().__init__()
        from ohil.models.phase import SmallBody

        self.body = SmallBody(net.image_size, net.channels, net.feature_dim)
        self.head = nn.Sequential(nn.SiLU(), nn.Linear(clip * net.feature_dim, 128), nn.SiLU(), nn.Linear(128, 2))
        self.clip = clip

    def forward(self, frames: torch.Tensor) -> torch.Tensor:
        """(B * clip, 3, H, W) -> (B, 2): phase and frames left / clip at the clip's last frame."""
        f = self.body(frames)
        return self.head(f.reshape(-1, self.clip * f.shape[-1]))


class BodyTrainable:
    """Pre-trains the ``small`` body: from ``clip`` consecutive frames (the first repeated
    before a demo's start, as after a reset), predict the last frame's phase and frames left."""

    kind = "phase-body"

    def __init__(
        self, dataset: PrimitiveDataset, embodiment: str, net: PhaseNetConfig, cfg: BodyTrainConfig, seed: int
    ):
        if net.encoder != "small":
            raise UserError("body pre-training is for the small encoder (--encoder small)")
        self.dataset, self.embodiment, self.net_cfg, self.cfg, self.seed = dataset, embodiment, net, cfg, seed
        torch.manual_seed(seed)
        self.model = ClipModel(net, cfg.clip)
        train_names = dataset.demo_names("train", embodiment)
        if not train_names:
            raise UserError(f"{dataset.path}: no training demos by the {embodiment}")
        val_names, self.validation_split = _validation_names(dataset, embodiment, 10**9, seed)
        self.train = FrameBank(dataset, train_names)
        self.valid = FrameBank(dataset, val_names)
        rng = np.random.default_rng([seed, 99])
        idx = rng.integers(0, len(self.valid.lengths), cfg.val_clips)
        self.val_idx, self.val_ends = idx, (rng.random(cfg.val_clips) * self.valid.lengths[idx]).astype(int)

    def config(self) -> dict:
        return {
            "data": str(self.dataset.path),
            "env_config": self.dataset.attrs.get("env_config"),
            "embodiment": self.embodiment,
            "validation_split": self.validation_split,
            "net": to_dict(self.net_cfg),
            "body": to_dict(self.cfg),
            "seed": self.seed,
        }

    def _clips(self, bank: FrameBank, idx: np.ndarray, ends: np.ndarray) -> dict:
        k = self.cfg.clip
        frames = np.stack([bank.starts[idx] + np.maximum(ends - j, 0) for j in range(k - 1, -1, -1)], 1)
        t, T = ends + 1, bank.lengths[idx]
        clip = self.net_cfg.remaining_clip
        target = np.stack([t / T, np.minimum(T - t, clip) / clip], 1).astype(np.float32)
        return {"image": bank.images[frames.ravel()], "target": target}

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng([self.seed, step])
        b, lengths = self.cfg.batch_size, self.train.lengths
        idx = rng.integers(0, len(lengths), b)
        u = rng.random(b)
        late = lengths[idx] - 1 - (u * np.minimum(20, lengths[idx])).astype(int)
        anywhere = (u * lengths[idx]).astype(int)
        ends = np.where(rng.random(b) < self.cfg.end_share, late, anywhere)
        batch = self._clips(self.train, idx, ends)
        batch["shift"] = rng.integers(0, 2 * self.cfg.shift + 1, (b, 2))  # one shift per clip
        return batch

    def loss(self, model, batch):
        frames = images_to_tensor(batch["image"])
        clips = frames.reshape(len(batch["shift"]), self.cfg.clip, *frames.shape[1:])
        frames = random_shift(clips, batch["shift"], self.cfg.shift).flatten(0, 1)
        return ((model(frames) - torch.as_tensor(batch["target"])) ** 2).mean(), {}

    @torch.no_grad()
    def validate(self, model) -> dict[str, float]:
        err, left = [], []
        clip = self.net_cfg.remaining_clip
        for i in range(0, len(self.val_idx), 100):
            b = self._clips(self.valid, self.val_idx[i : i + 100], self.val_ends[i : i + 100])
            pred = model(images_to_tensor(b["image"]))
            target = torch.as_tensor(b["target"])
            err.append(((pred - target) ** 2).mean(1))
            near = target[:, 1] < 1
            left.append((pred[near, 1] - target[near, 1]).abs() * clip)
        return {
            "val_loss": float(torch.cat(err).mean()),
            "val_left_error_frames_near_end": float(torch.cat(left).mean()),
        }


# ------------------------------------------------------------------ a whole run
def train_phase_run(
    data: str | Path,
    embodiment: str,
    out: str | Path,
    preset: str = "default",
    overrides: dict | None = None,
    resume: bool = False,
    max_minutes: float | None = None,
    vgg16: str | Path | None = None,
    seed: int = 0,
) -> dict:
    """``ohil train phase``: the preset's phase settings (with ``overrides``: encoder,
    output, body_steps, steps), body pre-training into ``OUT/body`` when the encoder is
    ``small`` and ``body_steps`` > 0, then the predictor into ``OUT``. Both stages resume;
    ``max_minutes`` is shared between them. Returns the predictor's training summary."""
    import time

    from ohil.config import get_preset, with_overrides
    from ohil.train.loop import LoopConfig, load_checkpoint, train

    out = Path(out)
    p = get_preset(preset).phase
    p = with_overrides(p, overrides)
    # The cached path reads each demo's frames once (body clips keep their own bank, the head
    # reads features): keeping every demo in the dataset's cache as well would hold them twice.
    end_to_end = p.encoder == "paper" or p.body_steps == 0
    dataset = PrimitiveDataset(data, cache=end_to_end)
    net = PhaseNetConfig(
        image_size=dataset.image_shape,
        encoder=p.encoder,
        output=p.output,
        channels=p.channels,
        hidden=p.hidden,
        dropout=p.dropout,
    )
    if vgg16 is not None and net.encoder != "paper":
        raise UserError("--vgg16 initialises the paper's encoder; use it with --encoder paper")
    started = time.monotonic()
    body = None
    if net.encoder == "small" and p.body_steps > 0:
        body_dir = out / "body"
        done = (body_dir / "last.pt").exists() and load_checkpoint(body_dir / "last.pt")["step"] >= p.body_steps
        if not done:
            body_task = BodyTrainable(dataset, embodiment, net, BodyTrainConfig(clip=p.body_clip, shift=p.shift), seed)
            loop = LoopConfig.capped(p.body_steps, p.lr, p.eval_every, seed)
            summary = train(body_task, loop, body_dir, resume=resume, max_minutes=max_minutes)
            del body_task
            if not summary["finished"]:
                return {**summary, "stage": "body"}
        body = load_checkpoint(body_dir, kind=BodyTrainable.kind)
    cfg = PhaseTrainConfig(p.batch_size, p.shift, end_weight=p.end_weight, feature_noise=p.feature_noise)
    task = PhaseTrainable(dataset, embodiment, net, cfg, seed, body=body, cache_path=out / "feature_cache.pt")
    if vgg16 is not None:
        task.model.load_vgg16_first_layer(vgg16)
    left = None if max_minutes is None else max(0.01, max_minutes - (time.monotonic() - started) / 60)
    loop = LoopConfig.capped(p.steps, p.lr, p.eval_every, seed)
    return {**train(task, loop, out, resume=resume, max_minutes=left), "stage": "predictor"}

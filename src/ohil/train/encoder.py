"""Training the demo encoder (``ohil train encoder``) on a trained perceive-then-act body.

Meta-training pairs, per training subtask: one demonstration (a robot demo or a
demonstrator video, per ``embodiment``) that the encoder reads, and ``frames`` frames of
*another* robot demo of the same subtask, on which the body's perception is scored through
the encoder's context (its heat-map cross-entropy and position error: the meta-objective,
amortised into one forward pass). The task's descriptor may serve as an auxiliary target
(``descriptor_weight``; 0 turns it off). The body comes from an ``ohil train conditioned``
checkpoint and stays frozen: only the encoder learns.

Validation draws a fixed set of pairs from ``validation_data`` (a store on the validation
textures), else the data's own validation subtasks, and reports the loss, the context's
error against the descriptor and the perception's median errors (cm) with the encoded
context, as ``train conditioned`` reports them with the told one.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ohil.config import BCConfig, to_dict
from ohil.data.dataset import PrimitiveDataset
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.learners.encoder import DemoEncoderPolicy, EncoderLearnerConfig
from ohil.models.demo_encoder import DemoEncoderConfig, frame_indices, look_loss
from ohil.models.images import images_to_tensor
from ohil.train.bc import Frames
from ohil.train.perception import coordinate_errors

NO_PRIVILEGED = "to score the perception on; the demo encoder needs data made by `ohil generate primitives`"

EMBODIMENT_CHOICES = ("robot", "demonstrator", "both")
VAL_PAIRS = 256


@dataclass
class EncoderOptions:
    """What ``ohil train encoder`` takes beyond the preset's settings."""

    body: str = "checkpoints/perception.pt"
    """An ``ohil train conditioned`` (perception) checkpoint or run: the frozen body."""
    embodiment: str = "both"
    """Whose demos the encoder reads in training: ``robot``, ``demonstrator`` or ``both``."""
    frames: int = 8
    """Frames of the scored demo per pair."""
    descriptor_weight: float = 1.0
    """Weight of the context's squared error against the task's descriptor (0: none)."""
    demo_frames: int = 4
    """Frames the encoder reads from a demo."""
    validation_data: str | None = None
    """A primitive store on the validation textures; None: the data's validation subtasks."""
    pool: str = "attention"
    """``attention`` or ``lstm`` (:class:`~ohil.models.demo_encoder.DemoEncoderConfig`)."""
    learner: str = "encoder"
    """``encoder`` (a forward pass gives the context) or ``daml`` (an inner gradient step
    adapts a learned initial context from the demo: the paper's method on this body)."""
    inner_steps: int = 1
    """daml: inner gradient steps."""
    first_order: bool = False
    """daml: drop the second derivatives of the inner step."""
    colour_maps: int = 0
    """encoder: attention maps per frame that read colours (:class:`~ohil.models.demo_encoder.DemoEncoderConfig`)."""
    perception_weight: float = 1.0
    """Weight of the body's perception loss on the other demo's frames (the meta-objective;
    0: the encoder learns from the descriptor and its look alone, with no pass through the
    body, several times faster: a pre-training stage)."""
    permute_colours: bool = False
    """Pre-training only (``perception_weight`` 0): permute each pair's RGB channels in its
    demo frames and its descriptor alike (:func:`permute_colours`)."""
    init: str | None = None
    """An ``ohil train encoder`` run or checkpoint of the same learner and sizes to start from
    (a pre-training stage); the body still comes from ``body``."""
    look_weight: float = 0.0
    """encoder: weight of the cross-entropy that teaches the first frame's first two colour
    maps to look at the target and the receptacle (:func:`~ohil.models.demo_encoder.look_loss`;
    needs ``colour_maps >= 2``)."""
    refine_steps: int = 20
    """encoder: gradient steps that refine the encoded context on the demo's first frame
    when it adapts (:meth:`~ohil.learners.encoder.DemoEncoderPolicy.refine`; 0: none). Not
    used in training."""
    body_lr_scale: float = 0.0
    """The body's perception learns too, at this share of the learning rate (0: the body stays
    frozen). The context then need not be the descriptor the body was told: the body learns to
    find what the encoder reads from a demo (its colours as rendered, not the texture's own
    statistics). The controller stays frozen either way."""

    def __post_init__(self) -> None:
        if self.embodiment not in EMBODIMENT_CHOICES:
            raise UserError(f"--embodiment must be one of {EMBODIMENT_CHOICES}, got {self.embodiment!r}")
        if self.learner not in ("encoder", "daml"):
            raise UserError(f"--learner must be encoder or daml, got {self.learner!r}")
        if self.inner_steps < 1:
            raise UserError(f"--inner-steps must be at least 1, got {self.inner_steps}")
        if self.look_weight < 0 or (self.look_weight > 0 and self.colour_maps < 2):
            raise UserError("--look-weight must be >= 0, and teaches colour maps: pass --colour-maps 2 or more")
        if self.perception_weight < 0 or (self.perception_weight == 0 and self.learner == "daml"):
            raise UserError("--perception-weight must be >= 0, and above 0 for DAML (its inner step needs the body)")
        if self.perception_weight == 0 and self.descriptor_weight == 0 and self.look_weight == 0:
            raise UserError("--perception-weight, --descriptor-weight and --look-weight are all 0: nothing to learn")
        if self.permute_colours and self.perception_weight > 0:
            raise UserError(
                "--permute-colours changes the demo's colours but not the scored frames'; use it with "
                "--perception-weight 0 (pre-training) only"
            )
        if self.colour_maps and self.learner == "daml":
            raise UserError("--colour-maps belongs to the encoder learner; DAML has no encoder")
        if self.body_lr_scale < 0 or (self.body_lr_scale > 0 and self.perception_weight == 0):
            raise UserError(
                "--body-lr-scale must be >= 0, and trains the body through its perception loss: it needs "
                "--perception-weight above 0"
            )
        if self.frames < 1 or self.demo_frames < 2 or self.descriptor_weight < 0:
            raise UserError("--frames must be >= 1, --demo-frames >= 2 and --descriptor-weight >= 0")


COLOUR_ENTRIES = ((0, 3), (3, 6), (10, 13), (13, 16))
"""The descriptor's RGB triples: the object's colour mean and std, the receptacle's."""


def permute_colours(batch: dict, rng: np.random.Generator) -> dict:
    """Each pair's demo frames with their RGB channels in a random order, and its descriptor's
    colour entries in the same order: a texture of permuted colours, rendered under white
    light, is what the frames would show (6x the colours of the training textures). The
    scored frames are left alone, so only a run that does not score them through the body
    (``perception_weight`` 0) may use it."""
    demo, descriptor = batch["demo"].copy(), batch["descriptor"].copy()
    for i in range(len(demo)):
        order = rng.permutation(3)
        demo[i] = demo[i][..., order]
        for a, b in COLOUR_ENTRIES:
            descriptor[i, a:b] = descriptor[i, a:b][order]
    return {**batch, "demo": demo, "descriptor": descriptor}


def start_positions(attrs, descriptor: np.ndarray) -> np.ndarray:
    """(8,) the privileged-state layout at a demonstrator video's first frame, from its stored
    placement: the target object (its centre at its half height) and the receptacle (for
    training the encoder's look only: a video has no privileged state of its own)."""
    import json

    placement = json.loads(attrs["placement"])
    out = np.zeros(8, np.float32)
    if attrs["primitive"] == "push":
        out[7] = 1.0
    else:
        x, y = placement["objects"][int(attrs["target"])][:2]
        out[0:3] = x, y, descriptor[9] / 10  # descriptor: half size in decimetres
    out[3:5] = out[5:7] = placement["receptacles"][str(attrs["receptacle"])]
    return out


class PairStore:
    """Per subtask of some splits of a store: the encoder's frames of each of its demos, and
    every frame of its robot demos (images, states, privileged positions) to score on."""

    def __init__(self, dataset: PrimitiveDataset, splits: tuple[str, ...], demo_frames: int):
        self.path = dataset.path
        frames = Frames(dataset, splits, images=True, no_privileged=NO_PRIVILEGED)
        self.robot = {k: frames.arrays[k] for k in ("image", "state", "privileged", "pre_grasp")}
        demo = frames.arrays["demo"]
        starts = np.flatnonzero(np.r_[True, demo[1:] != demo[:-1]])
        lengths = np.diff(np.r_[starts, len(demo)])
        spans: dict[int, list[tuple[int, int]]] = {}  # subtask -> (start, length) of its robot demos
        for start, t in zip(starts, lengths, strict=True):
            spans.setdefault(int(frames.arrays["subtask"][start]), []).append((int(start), int(t)))
        encoded = {k: [] for k in ("image", "state", "action", "robot", "start")}
        self.subtasks = []  # (descriptor, [(start, length) of robot demos], {embodiment: [encoded index]})
        for split in splits:
            for s, demos in sorted(dataset.subtasks(split).items()):
                if s not in spans:
                    continue
                by_embodiment = {"robot": [], "demonstrator": []}
                descriptor = frames.arrays["descriptor"][spans[s][0][0]]
                for start, t in spans[s]:  # a robot demo's frames, from those already in memory
                    idx = start + frame_indices(t, demo_frames)
                    by_embodiment["robot"].append(len(encoded["image"]))
                    for k, key in (("image", "image"), ("state", "state"), ("action", "action")):
                        encoded[k].append(frames.arrays[key][idx])
                    encoded["robot"].append(True)
                    encoded["start"].append(frames.arrays["privileged"][start])
                for name in demos["demonstrator"]:  # a video: no states or actions (zeros, never read)
                    images = dataset.file["data"][name]["obs"]["image"]
                    by_embodiment["demonstrator"].append(len(encoded["image"]))
                    encoded["image"].append(images[()][frame_indices(len(images), demo_frames)])
                    encoded["state"].append(np.zeros((demo_frames, dataset.state_dim), np.float32))
                    encoded["action"].append(np.zeros((demo_frames, dataset.action_dim), np.float32))
                    encoded["robot"].append(False)
                    encoded["start"].append(start_positions(dataset.file["data"][name].attrs, descriptor))
                self.subtasks.append((descriptor, spans[s], by_embodiment))
        if not self.subtasks:
            raise DataError(f"{self.path}: no subtask with a robot demo in the {'/'.join(splits)} split")
        self.encoded = {k: np.stack(v) for k, v in encoded.items()}  # (demos, K, ...): the demos read
        self._usable: dict[str, list[int]] = {}

    def pairs(self, rng: np.random.Generator, count: int, embodiment: str, frames: int) -> dict[str, np.ndarray]:
        """``count`` pairs: each an encoded demo and ``frames`` frames of another robot demo of its subtask."""
        out = {k: [] for k in ("demo", "demo_state", "demo_action", "demo_robot", "demo_start", "descriptor", "image",
                               "state", "privileged", "pre_grasp")}  # fmt: skip
        usable = self._usable.get(embodiment)
        if usable is None:  # the subtasks that can make a pair, once per embodiment
            usable = self._usable[embodiment] = [
                i
                for i, (_, spans, by) in enumerate(self.subtasks)
                if (len(spans) >= 2 if embodiment == "robot" else by["demonstrator"] or len(spans) >= 2)
            ]
        if not usable:
            raise DataError(
                f"{self.path}: no subtask has two robot demos (or a robot demo and a demonstrator video) to make a "
                "pair from; generate more demos per subtask"
            )
        for i in rng.choice(usable, count):
            descriptor, spans, by = self.subtasks[i]
            scored = int(rng.integers(len(spans)))
            which = embodiment if embodiment != "both" else ("robot", "demonstrator")[int(rng.integers(2))]
            pool = [j for k, j in enumerate(by["robot"]) if k != scored] if which == "robot" else by["demonstrator"]
            if not pool:  # this subtask lacks that embodiment's second demo: take the other
                pool = by["demonstrator"] or [j for k, j in enumerate(by["robot"]) if k != scored]
            j = pool[int(rng.integers(len(pool)))]
            for k, key in (
                ("demo", "image"),
                ("demo_state", "state"),
                ("demo_action", "action"),
                ("demo_robot", "robot"),
                ("demo_start", "start"),
            ):
                out[k].append(self.encoded[key][j])
            out["descriptor"].append(descriptor)
            start, t = spans[scored]
            idx = start + rng.integers(0, t, frames)
            for k in ("image", "state", "privileged", "pre_grasp"):
                out[k].append(self.robot[k][idx])
        return {k: np.stack(v) for k, v in out.items()}


def _learner_at(flag: str, path: str):
    """``load_learner(path)``, its failure (a missing file, a checkpoint of no known kind)
    named by the option that passed it."""
    from ohil.learners import load_learner

    try:
        return load_learner(path)
    except Exception as err:  # CheckpointError or a missing file: say which option
        raise UserError(f"{flag} {path}: {err}") from err


class EncoderTrainable:
    """Either one-shot learner on a frozen body: the demo encoder or DAML's inner step."""

    def __init__(self, dataset: PrimitiveDataset, cfg: BCConfig, seed: int, options: EncoderOptions):
        dataset.require_robot()
        self.dataset, self.cfg, self.seed, self.options = dataset, cfg, seed, options
        body, ckpt = _learner_at("--body", options.body)
        if body.kind != "perception":
            raise UserError(
                f"--body {options.body}: a {body.kind!r} checkpoint; pass an `ohil train conditioned` (perception) one"
            )
        made = ckpt["config"].get("provenance") or {}  # which training made the body (later checkpoints record it)
        self.body_source = {"path": str(ckpt["path"]), "step": ckpt["step"], "git_rev": made.get("git_rev")}
        if tuple(dataset.image_shape) != tuple(body.image_size):
            raise DataError(
                f"{dataset.path}: images are {dataset.image_shape} but the body was trained on {body.image_size}"
            )
        torch.manual_seed(seed)
        self.train_pairs = PairStore(dataset, ("train",), options.demo_frames)
        if options.validation_data is not None:
            self.val_pairs, self.validation_split = (
                PairStore(PrimitiveDataset(options.validation_data), ("train", "valid"), options.demo_frames),
                str(options.validation_data),
            )
        elif dataset.demo_names("valid", "robot"):
            self.val_pairs, self.validation_split = PairStore(dataset, ("valid",), options.demo_frames), "valid"
        else:
            warnings.warn(f"{dataset.path}: no validation subtasks; validating on training pairs", stacklevel=2)
            self.val_pairs, self.validation_split = self.train_pairs, "train"
        encoder = DemoEncoderConfig(
            image_size=body.image_size,
            frames=options.demo_frames,
            context_dim=body.config.perception.context_dim,
            pool=options.pool,
            colour_maps=options.colour_maps,
        )
        descriptors = torch.as_tensor(np.stack([d for d, _, _ in self.train_pairs.subtasks]).mean(0))
        if options.learner == "daml":
            from ohil.learners.daml_body import DAMLBodyConfig, DAMLBodyPolicy

            self.model = DAMLBodyPolicy(
                DAMLBodyConfig(body.config, demo_frames=options.demo_frames, steps=options.inner_steps)
            )
            with torch.no_grad():
                self.model.context0.copy_(descriptors)  # start from the mean training descriptor
        else:
            self.model = DemoEncoderPolicy(
                EncoderLearnerConfig(body.config, encoder, refine_steps=options.refine_steps)
            )
        self.kind = self.model.kind
        self.init_source = None
        if options.init is not None:
            self.init_source = self._load_init(options.init)
        self.model.body.load_state_dict(body.state_dict())
        self.model.body.requires_grad_(False)
        if options.body_lr_scale > 0:  # the perception adapts to the encoder's contexts; the controller does not
            self.model.body.perception.requires_grad_(True)
        self.model.mean_context.copy_(descriptors)
        self.val_batch = self.val_pairs.pairs(
            np.random.default_rng([seed, 1]), VAL_PAIRS, options.embodiment, options.frames
        )

    def _load_init(self, path: str) -> dict:
        """Start the learner's own weights (the encoder's, or DAML's context and step sizes)
        from an earlier run of this learner (``--init``). Its body is not read: the body comes
        from ``--body``, so a run made on an earlier body (or one with fewer heads) still starts
        this one."""
        from ohil.checkpoints import CheckpointError, load_checkpoint, load_weights

        try:
            ckpt = load_checkpoint(path)
        except Exception as err:  # a missing or corrupt file: say which option passed it
            raise UserError(f"--init {path}: {err}") from err
        if ckpt["kind"] != self.model.kind:
            raise UserError(f"--init {path}: a {ckpt['kind']!r} run; this trains a {self.model.kind!r}")
        own = {k: v for k, v in ckpt["model"].items() if not k.startswith("body.")}
        try:
            missing = load_weights(self.model, {**ckpt, "model": own}, new_ok=True)
            missing = [k for k in missing if not k.startswith("body.")]
            if missing:
                raise CheckpointError(f"{ckpt['path']}: it lacks {', '.join(missing[:3])}")
        except CheckpointError as err:
            raise UserError(
                f"--init {path}: {err}; start with the same --colour-maps, --pool and --demo-frames"
            ) from err
        return {"path": str(ckpt["path"]), "step": ckpt["step"]}

    def param_groups(self) -> list[dict]:
        """The learner's own weights at the schedule's rate; the body's perception (when it
        learns) at ``body_lr_scale`` of it."""
        body = {id(p) for p in self.model.body.parameters()}
        own = [p for p in self.model.parameters() if id(p) not in body and p.requires_grad]
        groups = [{"params": own, "lr_scale": 1.0}]
        if self.options.body_lr_scale > 0:
            perception = [p for p in self.model.body.perception.parameters() if p.requires_grad]
            groups.append({"params": perception, "lr_scale": self.options.body_lr_scale})
        return groups

    def config(self) -> dict:
        return {
            "data": str(self.dataset.path),
            "env_config": self.dataset.attrs.get("env_config"),
            "bc": to_dict(self.cfg),
            "options": to_dict(self.options),
            "body_source": self.body_source,
            "init_source": self.init_source,
            "model": to_dict(self.model.config),
            "validation_split": self.validation_split,
            "seed": self.seed,
        }

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng([self.seed, step])
        batch = self.train_pairs.pairs(rng, self.cfg.batch_size, self.options.embodiment, self.options.frames)
        return permute_colours(batch, rng) if self.options.permute_colours else batch

    def _context(self, model, batch: dict, create_graph: bool):
        """The encoded (B, D) contexts of the pairs' demos, and the colour maps' logits where
        the look is trained (else None)."""
        b = len(batch["demo"])
        demo = images_to_tensor(batch["demo"].reshape(-1, *batch["demo"].shape[2:]))
        demo = demo.reshape(b, -1, *demo.shape[1:])
        if self.options.look_weight > 0:  # the encoder's own pass, for its colour maps
            return model.encoder.encode(demo)
        context = model.contexts(
            demo,
            torch.as_tensor(batch["demo_state"]),
            torch.as_tensor(batch["demo_action"]),
            torch.as_tensor(batch["demo_robot"]),
            create_graph,
        )
        return context, None

    @staticmethod
    def _scored(batch: dict):
        """The scored frames, flattened: images, states and privileged positions (B F, ...)."""
        b, f = batch["image"].shape[:2]
        images = images_to_tensor(batch["image"].reshape(b * f, *batch["image"].shape[2:]))
        return (
            images,
            torch.as_tensor(batch["state"].reshape(b * f, -1)),
            torch.as_tensor(batch["privileged"].reshape(b * f, -1)),
        )

    def _look(self, model, batch: dict, maps: torch.Tensor) -> torch.Tensor:
        """The look loss: the first frame's maps 0 and 1 on the target and the receptacle."""
        perception = model.body.perception
        start = torch.as_tensor(batch["demo_start"])
        uv = perception.project(perception.label_points(start, torch.as_tensor(batch["descriptor"])))[:, :2]
        mask = torch.stack([start[:, 7] < 0.5, torch.ones(len(start), dtype=torch.bool)], 1).float()
        return look_loss(maps, uv, mask, perception.config.image_size)

    def loss(self, model, batch):
        create_graph = not (self.options.learner == "daml" and self.options.first_order)
        context, maps = self._context(model, batch, create_graph)
        if self.options.perception_weight > 0:  # pre-training never builds the scored frames
            images, states, privileged = self._scored(batch)
            per_frame = context.repeat_interleave(batch["image"].shape[1], 0)
            loss, parts = model.body.perception.loss(images, states, per_frame, privileged)
            loss = self.options.perception_weight * loss
        else:
            loss, parts = torch.zeros(()), {}
        descriptor_error = ((context - torch.as_tensor(batch["descriptor"])) ** 2).mean()
        parts["descriptor_mse"] = float(descriptor_error.detach())
        loss = loss + self.options.descriptor_weight * descriptor_error
        if maps is not None:
            look = self._look(model, batch, maps)
            parts["look_ce"] = float(look.detach())
            loss = loss + self.options.look_weight * look
        return loss, parts

    def validate(self, model) -> dict[str, float]:
        """On the fixed validation pairs, in chunks of 32 pairs."""
        n = len(self.val_batch["descriptor"])
        sums = {"loss": 0.0, "descriptor": 0.0}
        estimates, truths, pre = [], [], []
        for chunk in np.array_split(np.arange(n), max(1, n // 32)):
            batch = {k: v[chunk] for k, v in self.val_batch.items()}
            with torch.enable_grad():  # DAML's inner step takes a gradient
                context = self._context(model, batch, False)[0].detach()
            images, states, privileged = self._scored(batch)
            with torch.no_grad():
                per_frame = context.repeat_interleave(batch["image"].shape[1], 0)
                seen = model.body.perception(images, states, per_frame)  # one pass for the loss and the estimates
                loss, _ = model.body.perception.loss_of(seen, per_frame, privileged)
                sums["loss"] += float(loss) * len(chunk)
                sums["descriptor"] += float(((context - torch.as_tensor(batch["descriptor"])) ** 2).mean()) * len(chunk)
                estimates.append(seen["estimate"])
            truths.append(privileged)
            pre.append(torch.as_tensor(batch["pre_grasp"].reshape(-1)))
        loss, descriptor_error = sums["loss"] / n, sums["descriptor"] / n
        out = {
            "val_loss": loss + self.options.descriptor_weight * descriptor_error,
            "val_perception_loss": loss,
            "val_descriptor_mse": descriptor_error,
        }
        errors = coordinate_errors(torch.cat(estimates), torch.cat(truths), torch.cat(pre))
        for what, coords in errors.items():
            for d, name in enumerate("xyz"[: coords.shape[1]] if what == "object" else "xy"):
                out[f"val_{what}_{name}_median_cm"] = float(np.median(coords[:, d])) if len(coords) else float("nan")
        return out


def train_encoder_run(
    data: str | Path,
    out: str | Path,
    preset: str = "default",
    overrides: dict | None = None,
    options: EncoderOptions | None = None,
    resume: bool = False,
    max_minutes: float | None = None,
    seed: int = 0,
) -> dict:
    """``ohil train encoder``: the preset's ``encoder`` settings with ``overrides``."""
    from ohil.config import get_preset, with_overrides
    from ohil.train.loop import LoopConfig, train

    cfg = with_overrides(get_preset(preset).encoder, overrides)
    task = EncoderTrainable(PrimitiveDataset(data), cfg, seed, options or EncoderOptions())
    loop = LoopConfig.of(cfg, seed)
    return train(task, loop, Path(out), resume=resume, max_minutes=max_minutes)

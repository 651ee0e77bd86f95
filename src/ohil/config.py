"""Configuration: plain dataclasses with a docstring per field, and four named presets.

Presets, used by every command:

- ``tiny``: tests; seconds per stage.
- ``quickstart``: the whole pipeline in at most 20 minutes on 2 CPU cores.
- ``default``: the whole pipeline, data to evaluation, in at most 3 hours on 2 CPU cores.
- ``paper``: the paper's scale (1,800 pick & place subtasks x 8 demos, 160x128 images), for GPUs.

Every command writes its resolved config as JSON beside its outputs (:func:`save_json`).
"""

from __future__ import annotations

import ast
import copy
import dataclasses
import functools
import inspect
import json
import os
import textwrap
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ohil.errors import UserError

EMBODIMENTS = ("robot", "demonstrator")
TEXTURE_SPLITS = ("train", "validation", "test")
CAMERAS = ("far", "front")
"""The scene's fixed cameras (``sim/scene.py``)."""
POSE_TARGETS = ("final", "subgoal")
"""What DAML's auxiliary pose head can predict (see :func:`ohil.meta.adapt.pose_targets`)."""
ADAPT_MODES = ("all", "context")
"""What DAML's inner step can adapt (see :class:`DAMLConfig`)."""


def require_positive(cfg: Any, *names: str, at_least_zero: tuple[str, ...] = ()) -> None:
    """A one-line UserError naming the first field of ``names`` that is not positive (or, for
    ``at_least_zero``, negative), as its CLI option and its config field, with its value."""
    for name in (*names, *at_least_zero):
        value = getattr(cfg, name)
        if value < 0 or (value == 0 and name not in at_least_zero):
            want = "non-negative" if name in at_least_zero else "positive"
            raise UserError(f"--{name.replace('_', '-')} must be {want}, got {value} ({type(cfg).__name__}.{name})")


@dataclass
class EnvConfig:
    """How an environment looks and moves."""

    image_size: tuple[int, int] = (64, 64)
    """Observation image (height, width) in pixels, each 16 to 640."""
    embodiment: str = "robot"
    """``robot`` (the Sawyer) or ``demonstrator`` (a hand of its own; video only)."""
    texture_split: str = "train"
    """Textures tasks are sampled from: ``train``, ``validation`` (carved from the training
    textures, for pilots and choices) or ``test`` (held out, for reported rows)."""
    camera: str = "far"
    """Name of the fixed camera in the scene: ``far`` (low, from the far side of the table,
    framing the workspace with little occlusion by the arm) or ``front`` (the first
    sessions' steeper view, which the arm hides objects from)."""
    frame_skip: int = 10
    """Physics steps of 2.5 ms per control step (10: a 25 ms control period)."""
    action_scale: float = 0.035
    """Metres the end effector's target moves per unit action and control step."""
    max_steps_per_primitive: int = 150
    """Episode length limit, per primitive of the task (truncation)."""
    render_size: tuple[int, int] | None = None
    """Size of ``env.render()`` frames (for videos); None means ``image_size``."""

    def __post_init__(self) -> None:
        self.image_size = tuple(int(s) for s in self.image_size)
        if len(self.image_size) != 2 or not all(16 <= s <= 640 for s in self.image_size):
            raise UserError(f"image_size must be (height, width) with each in [16, 640], got {self.image_size}")
        if self.render_size is not None:
            self.render_size = tuple(int(s) for s in self.render_size)
            if len(self.render_size) != 2 or not all(16 <= s <= 640 for s in self.render_size):
                raise UserError(f"render_size must be (height, width) in [16, 640], got {self.render_size}")
        if self.embodiment not in EMBODIMENTS:
            raise UserError(f"unknown embodiment {self.embodiment!r}; choose from {EMBODIMENTS}")
        if self.camera not in CAMERAS:
            raise UserError(f"unknown camera {self.camera!r}; choose from {CAMERAS}")
        if self.texture_split not in TEXTURE_SPLITS:
            raise UserError(f"unknown texture split {self.texture_split!r}; choose from {TEXTURE_SPLITS}")
        require_positive(self, "frame_skip", "action_scale", "max_steps_per_primitive")


@dataclass
class DataConfig:
    """How much primitive and compound data a preset generates."""

    pick_place_subtasks: int = 200
    """Distinct pick & place subtasks (objects, textures, receptacle) to demonstrate."""
    push_subtasks: int = 40
    """Distinct push subtasks."""
    demos_per_subtask: int = 4
    """Demonstrations per subtask, for each embodiment, each from a new placement."""
    compound_tasks: int = 20
    """Compound tasks per suite for validation and for test."""

    def __post_init__(self) -> None:
        for f in dataclasses.fields(self):
            if getattr(self, f.name) < 1:
                raise UserError(f"{f.name} must be at least 1, got {getattr(self, f.name)}")
        if self.demos_per_subtask < 2:
            raise UserError("demos_per_subtask must be at least 2 (one to adapt on, one to score)")


@dataclass
class PhaseConfig:
    """Training of the two phase predictors."""

    steps: int = 2000
    """Optimiser steps of the LSTM and heads (end to end: of the whole network)."""
    batch_size: int = 8
    """Whole demos per step."""
    lr: float = 1e-3
    """Adam learning rate."""
    eval_every: int = 200
    """Validate and checkpoint every this many steps."""
    shift: int = 2
    """Random image shift in pixels (augmentation)."""
    dropout: float = 0.5
    """Dropout on the conv features and on the LSTM (the paper's 0.5)."""
    encoder: str = "paper"
    """``paper`` (5 convs of 64 filters, trained end to end) or ``small`` (a per-frame body,
    pre-trained on clips for ``body_steps``, frozen and cached)."""
    output: str = "phase"
    """``phase`` (regress t/T, the paper's) or ``remaining`` (frames left; phase t / (t + left))."""
    body_steps: int = 0
    """Body pre-training steps (``small`` encoder; 0: train it end to end with the LSTM)."""
    body_clip: int = 8
    """Frames per body pre-training clip."""
    channels: int = 64
    """Conv filters per layer."""
    hidden: int = 50
    """LSTM units (the paper's 50)."""
    end_weight: float = 0.0
    """Extra loss weight on each demo's last frames (0: plain MSE)."""
    feature_noise: float = 0.0
    """Gaussian noise on cached features in training."""

    def __post_init__(self) -> None:
        require_positive(self, "steps", "batch_size", "eval_every", "body_clip", "lr", at_least_zero=("body_steps",))


@dataclass
class DAMLConfig:
    """Meta-training of the DAML one-shot imitator."""

    steps: int = 6000
    """Meta-training steps."""
    meta_batch: int = 8
    """Subtasks per meta-batch (each: one inner demo, one different robot demo)."""
    frames: int = 15
    """Frames subsampled from each demo for the inner and outer losses."""
    lr: float = 1e-3
    """Adam learning rate on theta and psi."""
    alpha: float = 0.05
    """Inner step size (the paper's sim value)."""
    first_order: bool = False
    """Drop second derivatives in the inner step."""
    inner_steps: int = 1
    """Inner gradient steps per adaptation, in training and evaluation alike (the paper: 1)."""
    inner_loss: str = "linear"
    """Adaptation objective: linear, temporal or bc (bc needs robot one-shot demos: demonstrator videos have no actions)."""
    eval_every: int = 500
    """Validate and checkpoint every this many steps."""
    shift: int = 2
    """Random image shift in pixels (augmentation)."""
    pose_target: str = "final"
    """Auxiliary pose head's target: ``final`` (the paper's: the pose at the primitive's end)
    or ``subgoal`` (the pose at the next grasp or release, then at the end)."""
    pose_weight: float = 0.1
    """Weight of the auxiliary pose loss (positions in metres: 0.1 makes it a small term)."""
    learn_alpha: bool = False
    """Meta-learn one inner step size per parameter tensor, starting at ``alpha``."""
    conv_strides: tuple[int, ...] | None = None
    """The policy's conv strides, one per layer; None: 2 everywhere (the paper's)."""
    standardize_actions: bool = False
    """Divide behaviour-cloning errors, inner and outer, by the training data's per-dimension
    action standard deviation, so that the reach direction (dx, dy, dz: variance ~0.07-0.1)
    weighs as much as the gripper (~1); off (the raw MSE) in the paper."""

    adapt: str = "all"
    """What the inner step adapts: ``all`` (every policy weight: the paper's) or ``context``
    (only an input-level context vector, CAVIA-style: the policy gets the task-conditioned
    rung's input entry, and the step must write into it what the demonstration shows)."""
    warm_start: str | None = None
    """A ``train conditioned`` checkpoint (or run folder) to start theta from (``adapt =
    context`` only): the inner step then only has to find the descriptor the network reads."""

    def __post_init__(self) -> None:
        if self.adapt not in ADAPT_MODES:
            raise UserError(f"unknown adapt {self.adapt!r}; choose from {ADAPT_MODES}")
        if self.warm_start is not None and self.adapt != "context":
            raise UserError("warm_start needs adapt = context (it loads a task-conditioned network)")
        if self.pose_weight < 0:
            raise UserError(f"pose_weight must be non-negative, got {self.pose_weight}")
        if self.pose_target not in POSE_TARGETS:
            raise UserError(f"unknown pose_target {self.pose_target!r}; choose from {POSE_TARGETS}")
        if self.inner_steps < 1:
            raise UserError(f"inner_steps must be at least 1, got {self.inner_steps}")
        require_positive(self, "steps", "meta_batch", "frames", "eval_every", "lr", at_least_zero=("alpha",))
        if self.inner_loss not in ("linear", "temporal", "bc"):
            raise UserError(f"unknown inner_loss {self.inner_loss!r}; choose linear, temporal or bc")


@dataclass
class BCConfig:
    """Behaviour-cloning training of a ladder rung (oracle-state or task-conditioned)."""

    steps: int = 8000
    """Optimiser steps."""
    batch_size: int = 32
    """Frames per step, drawn from every training robot demo."""
    lr: float = 1e-3
    """Adam learning rate."""
    eval_every: int = 500
    """Validate and checkpoint every this many steps."""
    shift: int = 2
    """Random image shift in pixels (augmentation; the oracle has no images)."""
    lr_schedule: str = "constant"
    """``constant`` or ``cosine`` (from ``lr`` down to 0 over the run's ``steps``)."""

    def __post_init__(self) -> None:
        require_positive(self, "steps", "batch_size", "eval_every", "lr", at_least_zero=("shift",))
        if self.lr_schedule not in ("constant", "cosine"):
            raise UserError(f"--lr-schedule must be constant or cosine, got {self.lr_schedule!r}")


@dataclass
class Preset:
    """A named bundle of every stage's settings."""

    name: str
    """The preset's name."""
    env: EnvConfig = field(default_factory=EnvConfig)
    """Environment settings."""
    data: DataConfig = field(default_factory=DataConfig)
    """Data-generation sizes."""
    phase: PhaseConfig = field(default_factory=PhaseConfig)
    """Phase-predictor training."""
    daml: DAMLConfig = field(default_factory=DAMLConfig)
    """DAML meta-training."""
    conditioned: BCConfig = field(default_factory=lambda: BCConfig(steps=10000))
    """The task-conditioned rung's behaviour cloning."""
    oracle: BCConfig = field(default_factory=lambda: BCConfig(steps=20000, batch_size=256, eval_every=2000, shift=0))
    """The oracle-state rung's behaviour cloning."""
    perception: BCConfig = field(default_factory=lambda: BCConfig(steps=12000, batch_size=64, eval_every=1000, shift=0))
    """The conditioned rung's perception (and controller): ``ohil train conditioned``'s default body."""
    encoder: BCConfig = field(default_factory=lambda: BCConfig(steps=3000, batch_size=16, eval_every=500, shift=0))
    """The demo encoder on a frozen perceive-then-act body (``ohil train encoder``; ``batch_size``
    counts demo pairs)."""


CACHED_PHASE = {
    "encoder": "small",
    "output": "remaining",
    "channels": 32,
    "hidden": 64,
    "dropout": 0.2,
    "end_weight": 4.0,
    "feature_noise": 0.05,
}
"""The phase predictors of the CPU presets: a small body pre-trained on clips and cached,
an LSTM of 64 units predicting the frames left (measured against the paper's net in the
README's segmentation table; the ``paper`` preset keeps the paper's)."""

PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        name="tiny",
        env=EnvConfig(image_size=(32, 32)),
        data=DataConfig(pick_place_subtasks=4, push_subtasks=2, demos_per_subtask=2, compound_tasks=2),
        phase=PhaseConfig(
            steps=8,
            batch_size=4,
            eval_every=4,
            encoder="small",
            output="remaining",
            body_steps=2,
            channels=8,
            hidden=16,
        ),
        daml=DAMLConfig(steps=6, meta_batch=2, frames=4, eval_every=3, first_order=True),
        conditioned=BCConfig(steps=6, batch_size=8, eval_every=3),
        oracle=BCConfig(steps=6, batch_size=16, eval_every=3, shift=0),
        perception=BCConfig(steps=6, batch_size=8, eval_every=3, shift=0),
        encoder=BCConfig(steps=4, batch_size=2, eval_every=2, shift=0),
    ),
    "quickstart": Preset(
        name="quickstart",
        env=EnvConfig(),
        data=DataConfig(pick_place_subtasks=60, push_subtasks=12, demos_per_subtask=3, compound_tasks=5),
        phase=PhaseConfig(steps=1500, batch_size=32, eval_every=250, **CACHED_PHASE, body_steps=500),
        daml=DAMLConfig(steps=800, meta_batch=8, frames=10, eval_every=200, first_order=True),
        conditioned=BCConfig(steps=1500, batch_size=32, eval_every=250),
        oracle=BCConfig(steps=2000, batch_size=256, eval_every=500, shift=0),
        perception=BCConfig(steps=1500, batch_size=64, eval_every=250, shift=0),
        encoder=BCConfig(steps=600, batch_size=16, eval_every=200, shift=0),
    ),
    "default": Preset(
        name="default",
        env=EnvConfig(),
        data=DataConfig(pick_place_subtasks=400, push_subtasks=60, demos_per_subtask=4, compound_tasks=20),
        phase=PhaseConfig(steps=5000, batch_size=32, eval_every=250, **CACHED_PHASE, body_steps=1500),
        daml=DAMLConfig(steps=6000, meta_batch=8, frames=15, eval_every=500),
    ),
    "paper": Preset(
        name="paper",
        env=EnvConfig(image_size=(128, 160)),
        data=DataConfig(pick_place_subtasks=1800, push_subtasks=56, demos_per_subtask=8, compound_tasks=20),
        phase=PhaseConfig(steps=20000, batch_size=16, eval_every=1000),
        daml=DAMLConfig(steps=30000, meta_batch=15, frames=100, eval_every=1000),
    ),
}


def with_overrides(cfg: Any, overrides: dict | None) -> Any:
    """``cfg`` with the given fields replaced; a None value keeps ``cfg``'s (an option not given)."""
    return dataclasses.replace(cfg, **{k: v for k, v in (overrides or {}).items() if v is not None})


def get_preset(name: str) -> Preset:
    """A fresh, deep copy of the named preset (changing it leaves :data:`PRESETS` alone)."""
    if name not in PRESETS:
        raise UserError(f"unknown preset {name!r}; choose from {sorted(PRESETS)}")
    return copy.deepcopy(PRESETS[name])


@functools.cache
def field_docs(cls: type) -> dict[str, str]:
    """Each field's docstring (the string literal just below it in the class body), read
    from the source: the one place a setting is explained, for the CLI's help and the docs."""
    tree = ast.parse(textwrap.dedent(inspect.getsource(cls)))
    body = tree.body[0].body
    docs = {}
    for node, after in zip(body, body[1:], strict=False):
        if (
            isinstance(node, ast.AnnAssign)
            and isinstance(node.target, ast.Name)
            and isinstance(after, ast.Expr)
            and isinstance(after.value, ast.Constant)
            and isinstance(after.value.value, str)
        ):
            docs[node.target.id] = inspect.cleandoc(after.value.value)
    return docs


def to_dict(obj: Any) -> Any:
    """A dataclass tree as plain JSON-able values."""
    if dataclasses.is_dataclass(obj):
        return {f.name: to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, (list, tuple)):
        return [to_dict(v) for v in obj]
    if isinstance(obj, dict):
        return {k: to_dict(v) for k, v in obj.items()}
    return obj


def make_parent(path: str | os.PathLike) -> None:
    """Create ``path``'s folder; a one-line UserError if something on the way is a file."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except (FileExistsError, NotADirectoryError) as err:
        blocker = next((p for p in [path.parent, *path.parent.parents] if p.exists() and not p.is_dir()), path.parent)
        raise UserError(f"cannot write {path}: {blocker} is a file, not a folder; choose another output path") from err


def atomic_write_text(path: str | os.PathLike, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file and a rename."""
    from ohil.errors import refused_write

    path = Path(path)
    make_parent(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        with open(tmp, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except PermissionError as err:
        Path(tmp).unlink(missing_ok=True)
        raise refused_write(path, err) from err
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def save_json(path: str | os.PathLike, obj: Any) -> None:
    """Write a dataclass tree or plain value as indented JSON, atomically."""
    atomic_write_text(path, json.dumps(to_dict(obj), indent=2, sort_keys=False) + "\n")

"""Behaviour cloning of the ladder's lower rungs through the shared loop.

``OracleTrainable`` fits :class:`~ohil.learners.oracle.OracleStatePolicy` (robot and
privileged state -> action); ``ConditionedTrainable`` fits
:class:`~ohil.learners.conditioned.ConditionedPolicy` (image, robot state and the task's
appearance descriptor -> action). Both draw random frames of the training split's robot
demos, decoded once into memory, and divide BC errors by the split's per-dimension action
standard deviation (each dimension weighs the same). Validation: the same loss on a fixed
sample of the validation split's frames; the conditioned rung also reports it with every
frame's descriptor swapped for another subtask's (``val_loss_wrong_task``): if the network
reads the descriptor, that loss is higher.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import torch

from ohil.config import BCConfig, to_dict
from ohil.data import store
from ohil.data.dataset import PrimitiveDataset
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.learners.conditioned import ConditionedConfig, ConditionedPolicy, task_descriptor
from ohil.learners.oracle import OracleConfig, OracleStatePolicy, grip_runs
from ohil.models.images import images_to_tensor, random_shift
from ohil.models.policy import PolicyConfig
from ohil.progress import tqdm

VAL_FRAMES = 2048


STILL_M = 0.01
"""How far (m) a receptacle may be from where it stood in a demo's first frame and still count
as not yet moved (a push's goal is then where the first frame shows it)."""


def release_points(dataset: PrimitiveDataset, names: list[str], recompute: bool = False) -> np.ndarray:
    """(len(names), 2) each pick demo's release point (:meth:`TabletopEnv.release_point` at
    the demo's start, where its expert dropped the object), NaN for a push: as the store
    recorded it (``ohil generate primitives`` does), else the demo's scene set up again from
    its task and placement, without running it (``recompute``: always)."""
    from ohil import sim

    env = None
    points = np.full((len(names), 2), np.nan, np.float32)
    for j, name in enumerate(tqdm(names, desc=f"release points {dataset.path.name}", unit="demo", leave=False)):
        attrs = dataset.file["data"][name].attrs
        if not recompute and "release_point" in attrs:
            points[j] = attrs["release_point"]
            continue
        if "placement" not in attrs or "task" not in attrs:
            raise DataError(
                f"{dataset.path}: demo {name} records no task or placement, so --release-point cannot tell where "
                "its expert released; train without it, or regenerate the store with `ohil generate primitives`"
            )
        task = store.task_from_json(attrs["task"])
        p = task.primitives[0]
        if p.kind != "pick-place":
            continue
        if env is None:  # the scene only: a tiny render, the store's physics
            recorded = dataset.attrs.get("env_config") or {}
            options = {k: v for k, v in recorded.items() if k in ("frame_skip", "action_scale")}
            env = sim.cached_make("pick-place", image_size=(16, 16), **options)
        env.reset(options={"task": task, "placement": store.placement_from_json(attrs["placement"])})
        points[j] = env.release_point(p.receptacle)
    return points


def occupied_slots(task, placement_json: str | None) -> np.ndarray:
    """(4,) bool: which quadrant spots (:data:`~ohil.sim.tasks.INSIDE_SLOTS`) of a pick's
    receptacle hold an object pre-placed there when the demo starts, from its placement (all
    False for a push, an empty receptacle or a demo that records no placement)."""
    from ohil.sim.tasks import INSIDE_SLOTS

    occupied = np.zeros(len(INSIDE_SLOTS), bool)
    p = task.primitives[0]
    if placement_json is None or p.kind != "pick-place" or task.holder != p.receptacle:
        return occupied
    inside = store.placement_from_json(placement_json).inside
    for i in task.preplaced:
        occupied[int(np.argmax(INSIDE_SLOTS @ inside[i]))] = True
    return occupied


class Frames:
    """Every frame of some splits' robot demos, in memory: state, action, privileged state,
    the demo's subtask and task descriptor, whether the frame comes before the demo's first
    grasp (its first gripper close), whether the receptacle still stands where it stood in
    the demo's first frame (within :data:`STILL_M`; always on a pick), whether its goal is a
    displacement of the receptacle (:attr:`ohil.sim.tasks.Primitive.displaced_goal`), the demo's
    index, the grip clock before the frame (:func:`~ohil.learners.oracle.grip_runs`) and (if
    asked) the image."""

    def __init__(
        self,
        dataset: PrimitiveDataset,
        splits: str | tuple[str, ...],
        images: bool,
        no_privileged: str | None = None,
        release: bool = False,
    ):
        """``no_privileged``: what to tell the user when a demo has no privileged positions.
        ``release``: a pick's receptacle and goal columns are its :func:`release_points` (as
        ``privileged_state(release=True)`` gives them), not the receptacle's centre."""
        splits = (splits,) if isinstance(splits, str) else tuple(splits)
        self.names = names = [n for s in splits for n in dataset.demo_names(s, "robot")]
        """The demos' names, in the order of the ``demo`` indices."""
        if not names:
            raise DataError(f"{dataset.path}: no robot demonstrations in the {'/'.join(splits)} split")
        keys = (
            "state", "action", "privileged", "image", "subtask", "descriptor", "pre_grasp", "still", "displaced", "demo",
            "grip_run", "occupied", "bin_pick",
        )  # fmt: skip
        parts = {k: [] for k in keys}
        for j, name in enumerate(tqdm(names, desc=f"load {dataset.path.name}", unit="demo", leave=False)):
            g = dataset.file["data"][name]
            if "privileged" not in g["obs"]:
                raise DataError(
                    f"{dataset.path}: robot demo {name} has no obs/privileged positions "
                    + (no_privileged or "(made before the oracle rung existed, or imported); regenerate it with "
                       "`ohil generate primitives`")
                )  # fmt: skip
            t = int(g.attrs["length"])
            actions = g["actions"][()]
            closes = np.nonzero(actions[:, -1] > 0)[0]
            first = int(closes[0]) if len(closes) else t
            parts["state"].append(g["obs"]["state"][()])
            parts["action"].append(actions)
            parts["grip_run"].append(grip_runs(actions))
            privileged = g["obs"]["privileged"][()]
            parts["privileged"].append(privileged)
            parts["still"].append(np.linalg.norm(privileged[:, 3:5] - privileged[:1, 3:5], axis=1) < STILL_M)
            parts["subtask"].append(np.full(t, dataset.demos[name].subtask))
            task = store.task_from_json(g.attrs["task"])
            parts["descriptor"].append(np.repeat(task_descriptor(task)[None], t, 0))
            parts["displaced"].append(np.full(t, task.primitives[0].displaced_goal))
            parts["pre_grasp"].append(np.arange(t) < first)
            parts["demo"].append(np.full(t, j))
            occupied = occupied_slots(task, g.attrs.get("placement"))
            parts["occupied"].append(np.repeat(occupied[None], t, 0))
            p = task.primitives[0]
            parts["bin_pick"].append(np.full(t, p.kind == "pick-place" and p.receptacle == "bin"))
            if images:
                parts["image"].append(g["obs"]["image"][()])
        if release:  # the centre stays, for a perception trained to find it (``centre``)
            parts["centre"] = [p[:, 3:7].copy() for p in parts["privileged"]]
            for privileged, point in zip(parts["privileged"], release_points(dataset, names), strict=True):
                if not np.isnan(point[0]):
                    privileged[:, 3:5] = privileged[:, 5:7] = point
        self.arrays = {k: np.concatenate(v) for k, v in parts.items() if v}
        lengths = np.array([len(a) for a in parts["action"]])
        self.demo_end = np.repeat(np.cumsum(lengths) - 1, lengths)
        """Each frame's index of its demo's last frame."""

    chunk: int = 1
    """With more than 1, :meth:`take` adds each frame's ``action_chunk`` (N, chunk, A): its
    action and its demo's next ``chunk - 1``, and their ``chunk_mask`` (False past the demo's
    end, where the last action is repeated): the targets of a chunking controller."""

    def __len__(self) -> int:
        return len(self.arrays["action"])

    def take(self, idx: np.ndarray) -> dict[str, np.ndarray]:
        batch = {k: v[idx] for k, v in self.arrays.items()}
        if self.chunk > 1:
            ahead = np.asarray(idx)[:, None] + np.arange(self.chunk)[None]
            end = self.demo_end[idx][:, None]
            batch["action_chunk"] = self.arrays["action"][np.minimum(ahead, end)]
            batch["chunk_mask"] = ahead <= end
        return batch


def _validation_split(dataset: PrimitiveDataset, what: str) -> str:
    if dataset.demo_names("valid", "robot"):
        return "valid"
    warnings.warn(
        f"{dataset.path} has no validation subtasks: {what} validates on the training split, so best.pt is "
        "chosen on training data (recorded in the run's config as validation_split = train)",
        stacklevel=3,
    )
    return "train"


class _BCTrainable:
    """What the two rungs share: data in memory, batches by step, validation on a fixed sample."""

    images = True

    release_point = False
    """Whether a pick's receptacle and goal columns are its release point (:class:`Frames`)."""

    def __init__(self, dataset: PrimitiveDataset, cfg: BCConfig, seed: int):
        dataset.require_robot()
        self.dataset, self.cfg, self.seed = dataset, cfg, seed
        torch.manual_seed(seed)
        self.action_scale = tuple(float(v) for v in dataset.action_std("train"))
        self.train_frames = Frames(dataset, "train", self.images, release=self.release_point)
        self.validation_split = _validation_split(dataset, self.kind)
        self.val_frames = Frames(dataset, self.validation_split, self.images, release=self.release_point)
        rng = np.random.default_rng([seed, 1])
        self.val_idx = rng.choice(len(self.val_frames), min(VAL_FRAMES, len(self.val_frames)), replace=False)
        self.model = self.build_model()

    def config(self) -> dict:
        return {
            "data": str(self.dataset.path),
            "env_config": self.dataset.attrs.get("env_config"),
            "bc": to_dict(self.cfg),
            "model": to_dict(self.model.config),
            "validation_split": self.validation_split,
            "seed": self.seed,
        }

    def config_defaults(self) -> dict:
        """What a run saved before a model setting existed ran with: the defaults."""
        return {"model": to_dict(type(self.model.config)())}

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng([self.seed, step])
        batch = self.train_frames.take(rng.integers(0, len(self.train_frames), self.cfg.batch_size))
        batch["shift"] = rng.integers(0, 2 * self.cfg.shift + 1, (self.cfg.batch_size, 2))
        return batch


class OracleTrainable(_BCTrainable):
    kind = OracleStatePolicy.kind
    images = False

    def __init__(
        self,
        dataset: PrimitiveDataset,
        cfg: BCConfig,
        seed: int,
        clock: int = 0,
        chunk: int = 1,
        release_point: bool = False,
    ):
        self.clock, self.chunk, self.release_point = clock, chunk, release_point
        super().__init__(dataset, cfg, seed)
        self.train_frames.chunk = self.val_frames.chunk = chunk

    def build_model(self) -> OracleStatePolicy:
        a = self.train_frames.arrays
        return OracleStatePolicy(
            OracleConfig(
                state_dim=a["state"].shape[1],
                privileged_dim=a["privileged"].shape[1],
                action_dim=a["action"].shape[1],
                action_scale=self.action_scale,
                clock=self.clock,
                chunk=self.chunk,
                release_point=self.release_point,
            )
        )

    @staticmethod
    def _bc(model, batch):
        return model.bc_loss(torch.as_tensor(batch["state"]), torch.as_tensor(batch["privileged"]), batch)

    def loss(self, model, batch):
        return self._bc(model, batch), {}

    def validate(self, model) -> dict[str, float]:
        return {"val_loss": float(self._bc(model, self.val_frames.take(self.val_idx)))}


class ConditionedTrainable(_BCTrainable):
    kind = ConditionedPolicy.kind

    def __init__(
        self,
        dataset: PrimitiveDataset,
        cfg: BCConfig,
        seed: int,
        strides: tuple[int, ...] | None = None,
        entry: str = "input",
        aux_weight: float | None = None,
    ):
        self.strides, self.entry = strides, entry
        self.aux_weight = ConditionedConfig.aux_weight if aux_weight is None else aux_weight
        super().__init__(dataset, cfg, seed)

    def build_model(self) -> ConditionedPolicy:
        a = self.train_frames.arrays
        base = ConditionedConfig().policy
        policy = PolicyConfig(
            image_size=self.dataset.image_shape,
            action_dim=a["action"].shape[1],
            state_dim=a["state"].shape[1],
            pose_dim=base.pose_dim,
            strides=self.strides or (2, 2, 1, 1),
            action_scale=self.action_scale,
            context_dim=base.context_dim,
            bias_channels=base.bias_channels,
            context_entry=self.entry,
        )
        return ConditionedPolicy(ConditionedConfig(policy, aux_weight=self.aux_weight))

    def _tensors(self, batch, shift: int):
        images = images_to_tensor(batch["image"])
        if shift:
            images = random_shift(images[:, None], batch["shift"], shift)[:, 0]
        tensors = [torch.as_tensor(batch[k]) for k in ("state", "descriptor", "action", "privileged")]
        return (images, *tensors)

    def loss(self, model, batch):
        return model.loss(*self._tensors(batch, self.cfg.shift))

    def validate(self, model) -> dict[str, float]:
        """BC (standardised) and the auxiliary position error on validation frames, and BC with
        another subtask's descriptor (``val_loss_wrong_task``: higher when the network reads it)."""
        sums = {"val_loss": 0.0, "val_loss_wrong_task": 0.0, "val_aux_position": 0.0}
        for chunk in np.array_split(self.val_idx, max(1, len(self.val_idx) // 256)):
            batch = self.val_frames.take(chunk)
            images, states, desc, actions, privileged = self._tensors(batch, 0)
            _, parts = model.loss(images, states, desc, actions, privileged)
            sums["val_loss"] += parts["bc"] * len(chunk)
            sums["val_aux_position"] += parts.get("aux_position", 0.0) * len(chunk)
            # Another subtask's descriptor for each frame (a fixed derangement of the chunk).
            other = _other_subtask(batch["subtask"])
            sums["val_loss_wrong_task"] += model.loss(images, states, desc[other], actions)[1]["bc"] * len(chunk)
        return {k: v / len(self.val_idx) for k, v in sums.items()}


def _other_subtask(subtasks: np.ndarray) -> np.ndarray:
    """For each row, the index of a row of another subtask (the next such row, cyclically)."""
    n = len(subtasks)
    out = np.arange(n)
    for i in range(n):
        for k in range(1, n):
            j = (i + k) % n
            if subtasks[j] != subtasks[i]:
                out[i] = j
                break
    return out


def train_bc_run(
    rung: str,
    data: str | Path,
    out: str | Path,
    preset: str = "default",
    overrides: dict | None = None,
    model_options: dict | None = None,
    resume: bool = False,
    max_minutes: float | None = None,
    seed: int = 0,
) -> dict:
    """``ohil train oracle`` / ``ohil train conditioned``: the preset's BC settings for
    ``rung`` with ``overrides`` (None values keep the preset's), and the rung's
    ``model_options`` (the oracle's clock; the conditioned rung's strides, entry, aux_weight).
    Returns the loop's summary."""
    from ohil.config import get_preset, with_overrides
    from ohil.train.loop import LoopConfig, train

    if rung not in ("oracle", "conditioned"):
        raise UserError(f"unknown ladder rung {rung!r}; choose oracle or conditioned")
    cfg = getattr(get_preset(preset), rung)
    cfg = with_overrides(cfg, overrides)
    dataset = PrimitiveDataset(data)
    if rung == "oracle":
        task = OracleTrainable(dataset, cfg, seed, **(model_options or {}))
    else:
        task = ConditionedTrainable(dataset, cfg, seed, **(model_options or {}))
    loop = LoopConfig.of(cfg, seed)
    return train(task, loop, Path(out), resume=resume, max_minutes=max_minutes)

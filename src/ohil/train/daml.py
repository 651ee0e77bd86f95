"""Meta-training DAML: meta-batches from the sampler, Adam on theta and psi (shared loop)."""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import numpy as np
import torch

from ohil.config import DAMLConfig, to_dict
from ohil.data.dataset import MetaBatchSampler, PrimitiveDataset
from ohil.errors import UserError
from ohil.learners.conditioned import ConditionedConfig, ConditionedPolicy, task_descriptor
from ohil.meta.adapt import AdaptConfig, Demo
from ohil.meta.learner import MetaLearner, MetaLearnerConfig
from ohil.meta.lstm import LSTMLearner, LSTMLearnerConfig
from ohil.models.images import images_to_tensor, random_shift
from ohil.models.policy import AdaptationLossConfig, PolicyConfig


def learner_config(dataset: PrimitiveDataset, cfg: DAMLConfig) -> MetaLearnerConfig:
    """The meta-learner for ``dataset``: image, action and state sizes come from the data."""
    context = {}
    if cfg.adapt == "context":
        base = ConditionedConfig().policy
        context = dict(context_dim=base.context_dim, bias_channels=base.bias_channels, context_param=True)
    return MetaLearnerConfig(
        policy=PolicyConfig(
            image_size=dataset.image_shape,
            action_dim=dataset.action_dim,
            state_dim=dataset.state_dim,
            # The auxiliary pose head predicts a pose: the state's first (up to 4) entries.
            pose_dim=min(PolicyConfig.pose_dim, dataset.state_dim),
            strides=cfg.conv_strides,
            action_scale=tuple(dataset.action_std("train")) if cfg.standardize_actions else None,
            **context,
        ),
        adaptation_loss=AdaptationLossConfig(cfg.inner_loss),
        adapt=AdaptConfig(
            alpha=cfg.alpha,
            steps=cfg.inner_steps,
            first_order=cfg.first_order,
            learn_alpha=cfg.learn_alpha,
            only=("context",) if cfg.adapt == "context" else None,
        ),
        pose_weight=cfg.pose_weight,
        pose_target=cfg.pose_target,
    )


def warm_start(model: MetaLearner, path: str, dataset: PrimitiveDataset) -> None:
    """Start theta from a task-conditioned network; the context from the training tasks'
    mean descriptor (the inner step moves it from there)."""
    from ohil.data import store
    from ohil.learners import load_learner
    from ohil.train.loop import CheckpointError

    rung, ckpt = load_learner(path)
    if rung.kind != ConditionedPolicy.kind:
        raise CheckpointError(f"{ckpt['path']}: --warm-start needs a `ohil train conditioned` run, not {rung.kind!r}")
    source = rung.policy.state_dict()
    target = model.policy.state_dict()
    # The rung's auxiliary position heads predict other targets than DAML's pose heads: skipped.
    source = {k: v for k, v in source.items() if "pose_head" not in k}
    for k, v in source.items():
        if k not in target or target[k].shape != v.shape:
            raise CheckpointError(
                f"{ckpt['path']}: its {k} does not fit this policy ({tuple(v.shape)} vs "
                f"{tuple(target[k].shape) if k in target else 'absent'}); use the same --conv-strides as that run"
            )
    model.policy.load_state_dict(source, strict=False)
    names = dataset.demo_names("train", "robot")
    mean = np.mean([task_descriptor(store.task_from_json(dataset.file["data"][n].attrs["task"])) for n in names], 0)
    with torch.no_grad():
        model.policy.context.copy_(torch.as_tensor(mean))


def batch_to_tasks(batch: dict, shift: int) -> list[tuple[Demo, Demo]]:
    """Meta-batch arrays -> per subtask (inner demo, outer robot demo) as tensors."""
    tasks = []
    for i in range(len(batch["outer_image"])):
        demos = []
        for prefix in ("inner", "outer"):
            images = images_to_tensor(batch[f"{prefix}_image"][i])
            if shift:
                images = random_shift(images[None], batch[f"{prefix}_shift"][i : i + 1], shift)[0]
            states = batch.get(f"{prefix}_state")
            actions = batch.get(f"{prefix}_action")
            demos.append(
                Demo(
                    images,
                    None if states is None else torch.as_tensor(states[i]),
                    None if actions is None else torch.as_tensor(actions[i]),
                )
            )
        tasks.append((demos[0], demos[1]))
    return tasks


class DAMLTrainable:
    kind = MetaLearner.kind
    find_unused_parameters = True  # first-order steps leave the inner heads without gradients

    def __init__(
        self, dataset: PrimitiveDataset, demo_embodiment: str, cfg: DAMLConfig, seed: int, val_batches: int = 4
    ):
        if cfg.inner_loss == "bc" and demo_embodiment != "robot":
            raise UserError("--inner-loss bc needs --demo-embodiment robot (demonstrator videos have no actions)")
        dataset.require_robot()
        self.dataset, self.demo_embodiment, self.cfg, self.seed = dataset, demo_embodiment, cfg, seed
        torch.manual_seed(seed)
        self.learner_cfg = self.build_config(dataset, cfg)
        self.model = self.build_model(self.learner_cfg)
        if cfg.warm_start:
            warm_start(self.model, cfg.warm_start, dataset)
        self.sampler = MetaBatchSampler(dataset, cfg.meta_batch, demo_embodiment, cfg.frames, "train", seed)
        split = "valid" if dataset.subtasks("valid") else "train"
        self.validation_split = split
        if split == "train":
            warnings.warn(
                f"{dataset.path} has no validation subtasks: DAML validates on the training split, so best.pt is "
                "chosen on training data (recorded in the run's config as validation_split = train)",
                stacklevel=2,
            )
        val = MetaBatchSampler(dataset, cfg.meta_batch, demo_embodiment, cfg.frames, split, seed + 1)
        self.val_batches = [val.sample() for _ in range(val_batches)]

    @staticmethod
    def build_config(dataset: PrimitiveDataset, cfg: DAMLConfig):
        return learner_config(dataset, cfg)

    def config_defaults(self) -> dict:
        """What a run saved before a setting existed ran with: the dataclasses' defaults
        (every option added later is off by default)."""
        return {
            "daml": to_dict(DAMLConfig()),
            "learner": to_dict(type(self.learner_cfg)()),
            # Records of the data, not settings: a run saved before they were recorded resumes.
            "env_config": self.dataset.attrs.get("env_config"),
            "validation_split": self.validation_split,
        }

    @staticmethod
    def build_model(config):
        return MetaLearner(config)

    def config(self) -> dict:
        return {
            "data": str(self.dataset.path),
            "env_config": self.dataset.attrs.get("env_config"),
            "demo_embodiment": self.demo_embodiment,
            "validation_split": self.validation_split,
            "daml": to_dict(self.cfg),
            "learner": to_dict(self.learner_cfg),
            "seed": self.seed,
        }

    def sample_batch(self, step: int) -> dict:
        self.sampler.rng = np.random.default_rng([self.seed, step])
        batch = self.sampler.sample()
        for prefix in ("inner", "outer"):
            batch[f"{prefix}_shift"] = self.sampler.rng.integers(0, 2 * self.cfg.shift + 1, (self.cfg.meta_batch, 2))
        return batch

    def loss(self, model, batch):
        return model(batch_to_tasks(batch, self.cfg.shift))

    def validate(self, model) -> dict[str, float]:
        from ohil.meta.adapt import bc_loss, outer_loss

        pre, post = [], []
        for batch in self.val_batches:
            for inner, outer in batch_to_tasks(batch, 0):
                with torch.no_grad():
                    out, _ = model.policy(outer.images, outer.states)
                    pre.append(float(bc_loss(model.policy, out, outer.actions)))
                adapted = model.adapt_to(inner)
                with torch.no_grad():
                    post.append(float(outer_loss(model.policy, adapted, outer)[0]))
        return {"val_loss": float(np.mean(post)), "val_bc_pre_adaptation": float(np.mean(pre))}


class LSTMTrainable(DAMLTrainable):
    """The LSTM meta-learner baseline, trained on the same meta-batches with the same budget."""

    kind = LSTMLearner.kind
    find_unused_parameters = True  # the policy's inner heads are DAML's and stay unused here

    def __init__(
        self, dataset: PrimitiveDataset, demo_embodiment: str, cfg: DAMLConfig, seed: int, val_batches: int = 4
    ):
        super().__init__(dataset, demo_embodiment, dataclasses.replace(cfg, inner_loss="linear"), seed, val_batches)

    @staticmethod
    def build_config(dataset: PrimitiveDataset, cfg: DAMLConfig):
        return LSTMLearnerConfig(
            policy=learner_config(dataset, cfg).policy, pose_weight=cfg.pose_weight, pose_target=cfg.pose_target
        )

    @staticmethod
    def build_model(config):
        return LSTMLearner(config)


TRAINABLES = {"daml": DAMLTrainable, "lstm": LSTMTrainable}
"""``ohil train daml`` and ``ohil train lstm``: the same meta-batches, two learners."""


def train_meta_run(
    learner: str,
    data: str | Path,
    out: str | Path,
    demo_embodiment: str = "demonstrator",
    preset: str = "default",
    overrides: dict | None = None,
    resume: bool = False,
    max_minutes: float | None = None,
    seed: int = 0,
) -> dict:
    """``ohil train daml`` / ``ohil train lstm``: the preset's DAML settings with
    ``overrides`` (None values keep the preset's; ``steps`` included), meta-trained on
    ``data`` with one-shot demos by ``demo_embodiment``. Returns the loop's summary."""
    from ohil.config import EMBODIMENTS, get_preset, with_overrides
    from ohil.train.loop import LoopConfig, train

    if learner not in TRAINABLES:
        raise UserError(f"unknown meta-learner {learner!r}; choose from {sorted(TRAINABLES)}")
    if demo_embodiment not in EMBODIMENTS:
        raise UserError(f"--demo-embodiment must be demonstrator or robot, got {demo_embodiment!r}")
    cfg = get_preset(preset).daml
    cfg = with_overrides(cfg, overrides)
    task = TRAINABLES[learner](PrimitiveDataset(data, cache=True), demo_embodiment, cfg, seed)
    loop = LoopConfig.capped(cfg.steps, cfg.lr, cfg.eval_every, seed)
    return train(task, loop, Path(out), resume=resume, max_minutes=max_minutes)

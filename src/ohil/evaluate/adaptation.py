"""How much a one-shot learner's adaptation can carry: open-loop errors, no rollouts.

For held-out subtasks the robot expert gives two demos from two placements, ``a`` and
``b``. Each learner is scored on ``b``'s actions (mean squared error per action dimension)
with its parameters adapted from ``b`` itself ("same demo": what the inner loop can fit at
all) and from ``a`` ("other demo": the one-shot setting, what must carry across placements),
for several inner-step counts, next to no adaptation and to the expert actions' variance
(the error of always predicting the mean). A learned (video) loss reads the same demos'
frames only. If even the same demo's lateral actions stay near their variance, the
adaptation step cannot express the task, whatever the rollouts do. The same errors are also
reported over the reach alone (the frames before the first grasp), where the actions depend
on which object is the target and nothing else.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import torch

from ohil.errors import UserError
from ohil.evaluate.rollout import action_names, demo_tensors, open_loop_error, reach_length
from ohil.progress import tqdm
from ohil.seeds import derive_seed

CAPACITY_STREAM = 11


def adaptation_capacity(
    policy_run, suite: str = "pick-place", tasks: int = 6, steps=(1, 5, 20), seed: int = 0, split: str = "test"
) -> dict:
    from ohil import sim
    from ohil.evaluate.primitives import env_options, one_shot_demo
    from ohil.learners import load_learner

    learner, ckpt = load_learner(policy_run)
    if learner.kind != "daml":
        raise UserError(f"{ckpt['path']}: adaptation capacity needs a DAML learner (inner steps), not {learner.kind!r}")
    env = sim.make(suite, embodiment="robot", **env_options(ckpt, split))
    pairs = []
    for i in range(tasks):
        task_seed = derive_seed(seed, CAPACITY_STREAM, i)
        spec = sim.ENVS[suite](np.random.default_rng(task_seed), split)
        a, b = (one_shot_demo(env, derive_seed(task_seed, 1, k), spec) for k in range(2))
        pairs.append((demo_tensors(a, True), demo_tensors(b, True)))
    env.close()

    def errors(params, demo) -> np.ndarray:
        """(2, A): the whole demo's error, then the reach's."""
        return np.stack([open_loop_error(learner, params, demo, f).numpy() for f in (None, reach_length(demo.actions))])

    base = learner.config.adapt
    theta = dict(learner.policy.named_parameters())
    rows = {"none": np.mean([errors(theta, b) for _, b in pairs], 0)}
    try:
        for n in tqdm(steps, desc="adaptation capacity", unit="setting"):
            learner.config.adapt = dataclasses.replace(base, steps=int(n))
            rows[f"same demo, {n} step(s)"] = np.mean([errors(learner.adapt_to(b), b) for _, b in pairs], 0)
            rows[f"other demo, {n} step(s)"] = np.mean([errors(learner.adapt_to(a), b) for a, b in pairs], 0)
    finally:
        learner.config.adapt = base
    variance = torch.cat([b.actions for _, b in pairs]).var(0, unbiased=False).numpy()
    reach = torch.cat([b.actions[: reach_length(b.actions)] for _, b in pairs])
    return {
        "suite": suite,
        "split": split,
        "tasks": tasks,
        "checkpoint": learner.checkpoint_path,
        "training_step": ckpt["step"],
        "alpha": base.alpha,
        "trained_inner_steps": base.steps,
        "expert_action_variance_per_dim": variance.round(6).tolist(),
        "open_loop_mse_per_dim": {k: v[0].round(6).tolist() for k, v in rows.items()},
        "reach_frames": [reach_length(b.actions) for _, b in pairs],
        "expert_reach_variance_per_dim": reach.var(0, unbiased=False).numpy().round(6).tolist(),
        "reach_open_loop_mse_per_dim": {k: v[1].round(6).tolist() for k, v in rows.items()},
    }


def markdown_table(results: list[dict], labels: list[str] | None = None) -> str:
    """One line per (policy, setting): the open-loop error of each action dimension, over
    the whole demo and then over the reach (the lateral dimensions: which object)."""
    dims = _dims(results[0])
    reach = [f"reach {d}" for d in dims[:2]]
    lines = [
        "| policy | step | adapted on | " + " | ".join(dims + reach) + " |",
        "|" + " --- |" * (3 + len(dims) + len(reach)),
    ]
    for i, r in enumerate(results):
        label = labels[i] if labels else str(r["checkpoint"]).rsplit("/", 1)[-1]
        whole = {
            "expert variance (predict the mean)": r["expert_action_variance_per_dim"],
            **r["open_loop_mse_per_dim"],
        }
        part = {
            "expert variance (predict the mean)": r["expert_reach_variance_per_dim"],
            **r["reach_open_loop_mse_per_dim"],
        }
        for setting, values in whole.items():
            cells = [*values, *part[setting][: len(reach)]]
            lines.append(
                f"| {label} | {r['training_step']} | {setting} | " + " | ".join(f"{v:.4f}" for v in cells) + " |"
            )
    return "\n".join(lines) + "\n"


def _dims(result: dict) -> list[str]:
    return action_names(len(result["expert_action_variance_per_dim"]))

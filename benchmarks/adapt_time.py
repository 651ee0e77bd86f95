"""Adapting a one-shot learner to one demonstration (batch 1, one thread), on the longest
demonstrator video of the primitive test tasks, beside a reference in the same run: the
learner's own control step (perception + controller on one frame), which every rollout
step pays.

Usage: ``python benchmarks/adapt_time.py --policy checkpoints/one_shot_encoder.pt --out results/adapt_time.json``

The test tasks are those of ``ohil evaluate primitives --split test --seed 0`` (the first
``--tasks`` of each suite); their demonstrator videos come from the scripted demonstrator,
as in the evaluation. Reports the median and 95th percentile in ms, and the ratio.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from ohil import sim  # selects the GL backend before mujoco is imported
from ohil.config import save_json
from ohil.provenance import provenance
from timing import summary, times


def longest_test_video(learner_ckpt, tasks: int):
    """The longest demonstrator video among the first ``tasks`` test subtasks of each suite."""
    from ohil.evaluate.primitives import EVAL_STREAM, demo_tensors, env_options, one_shot_demo
    from ohil.seeds import derive_seed

    options = env_options(learner_ckpt, "test")
    longest = None
    for suite in ("pick-place", "push"):
        env = sim.make(suite, embodiment="demonstrator", **options)
        for i in range(tasks):
            task_seed = derive_seed(0, EVAL_STREAM, i)
            spec = sim.ENVS[suite](np.random.default_rng(task_seed), "test")
            episode = one_shot_demo(env, derive_seed(task_seed, 1, 0), spec)
            if longest is None or len(episode.images) > len(longest[1].images):
                longest = (suite, episode)
        env.close()
    return longest[0], demo_tensors(longest[1], False)


def main() -> None:
    from ohil.learners import begin_episode, load_learner

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True, help="a one-shot learner's run or checkpoint (`ohil train encoder`)")
    ap.add_argument("--tasks", type=int, default=20, help="test subtasks per suite to find the longest video among")
    ap.add_argument("--repeats", type=int, default=30)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    torch.set_num_threads(1)
    learner, ckpt = load_learner(a.policy)
    if learner.reads:
        raise SystemExit(f"{a.policy}: a {learner.kind!r} learner is told {sorted(learner.reads)}; pass a one-shot one")
    suite, demo = longest_test_video(ckpt, a.tasks)
    params = begin_episode(learner, learner.adapt_to(demo))
    image, state = demo.images[:1], torch.zeros(1, 4)
    adapt = times(lambda: learner.adapt_to(demo), a.repeats, warmup=3)
    with torch.no_grad():
        step = times(lambda: learner.act(params, image, state), 10 * a.repeats)
    result = {
        **provenance(0, "default", f"python benchmarks/adapt_time.py --policy {a.policy} --out {a.out}"),
        "threads": 1,
        "batch": 1,
        "learner": learner.kind,
        "refine_steps": getattr(learner.config, "refine_steps", None),
        "video": {"suite": suite, "frames": len(demo.images)},
        "adapt": summary(adapt),
        "control_step": summary(step),
        "adapt_to_control_step_median": round(float(np.median(adapt) / np.median(step)), 2),
        "target_ms": 1000,
    }
    save_json(a.out, result)
    print(result)


if __name__ == "__main__":
    main()

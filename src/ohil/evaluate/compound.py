"""Compound-task evaluation: one demonstration per task, K trials from new placements.

For every held-out compound task in a compound store, each method watches the stored
demonstration (robot or demonstrator) and acts in a fresh placement of the same objects.
``composition`` is Algorithm 1 (:func:`ohil.compose.compose`); ``sliding-window`` is the
paper's baseline with one window length (chosen on validation data by the caller).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ohil.compose import compose, sliding_window
from ohil.data import store
from ohil.data.generate import derive_seed
from ohil.evaluate.rollout import StageWatch, demo_from_arrays, policy_action, wilson

METHODS = ("composition", "sliding-window")
TRIAL_STREAM = 11


def _adapter(learner, demo: dict, with_actions: bool):
    """adapt(start, end) -> policy for the demo's frames [start, end)."""

    def adapt(start: int, end: int):
        if with_actions:
            d = demo_from_arrays(demo["image"][start:end], demo["state"][start:end], demo["action"][start:end])
        else:
            d = demo_from_arrays(demo["image"][start:end])
        params = learner.adapt_to(d)
        return lambda obs: policy_action(learner, params, obs)

    return adapt


class _Watched:
    """Wraps the env so every step updates the failure bookkeeping of the current primitive."""

    def __init__(self, env):
        self.env = env
        self.watches = [StageWatch() for _ in env.task.primitives]

    def step(self, action):
        out = self.env.step(action)
        k = min(out[-1]["primitive_index"], len(self.watches) - 1)
        self.watches[k].update(self.env, self.env.task.primitives[k])
        return out


def failure_stage(env, watched: _Watched, result, n_true: int) -> str | None:
    info = result.infos[-1] if result.infos else {"success": False, "primitive_index": 0}
    if info["success"]:
        return None
    if result.segments and len(result.segments) != n_true and result.demo_phases.size:
        return "segmentation"
    k = min(info["primitive_index"], n_true - 1)
    if k < len(result.switched_by_phase) and not result.switched_by_phase[k] and env.primitive_done(k):
        return "switch"
    return watched.watches[k].failure(env, env.task.primitives[k], False) or "switch"


def evaluate_compound(
    data: Path,
    methods: list[str],
    demo_kind: str,
    learner,
    phases: dict,
    tasks: int,
    trials: int,
    eps: float = 0.03,
    window: int = 20,
    seed: int = 0,
    video_dir: Path | None = None,
    videos: int = 2,
) -> dict:
    from ohil import sim
    from ohil.video import write_frames

    with store.open_store(data, kind="compound") as f:
        names = sorted(f["data"])[:tasks]
        suite = str(f["data"][names[0]].attrs["suite"])
        entries = []
        for n in names:
            g = f["data"][n]
            d = g[demo_kind]
            demo = {"image": d["obs/image"][()]}
            if "actions" in d:
                demo["action"], demo["state"] = d["actions"][()], d["obs/state"][()]
            entries.append((n, store.task_from_json(g.attrs["task"]), demo, json.loads(d.attrs["boundaries"])))
    size = learner.config.policy.image_size
    env = sim.make(suite, image_size=size, texture_split="test")
    with_actions = learner.config.adaptation_loss.kind == "bc"
    if with_actions and demo_kind != "robot":
        raise ValueError("this policy adapts with BC on actions: evaluate it from --demo robot")
    per_trial = {m: [] for m in methods}
    bar = tqdm(total=len(entries) * trials * len(methods), desc=f"evaluate {suite}", unit="trial")
    for ti, (name, spec, demo, true_segments) in enumerate(entries):
        budget = 3 * max(e - s for s, e in true_segments)
        adapt = _adapter(learner, demo, with_actions)
        for m in methods:
            for k in range(trials):
                obs, _ = env.reset(seed=derive_seed(seed, TRIAL_STREAM, ti, k), options={"task": spec})
                watched = _Watched(env)
                with torch.no_grad():
                    if m == "composition":
                        result = compose(
                            watched, obs, demo["image"], phases[demo_kind], phases["robot"], adapt, eps, budget
                        )
                    else:
                        result = sliding_window(watched, obs, len(demo["image"]), window, adapt)
                fail = failure_stage(env, watched, result, len(true_segments))
                per_trial[m].append(
                    {
                        "task": name,
                        "trial": k,
                        "success": bool(result.success),
                        "failure": fail,
                        "segments": result.segments if m == "composition" else None,
                        "true_segments": true_segments,
                        "switch_steps": result.switch_steps,
                        "switched_by_phase": result.switched_by_phase,
                        "budget_hits": result.budget_hits,
                    }
                )
                if video_dir is not None and ti < videos and k == 0:
                    write_frames(Path(video_dir) / f"{suite}_{demo_kind}_{m}_{name}.gif", np.asarray(result.frames))
                bar.update()
    bar.close()
    env.close()
    rows = {}
    for m, trials_ in per_trial.items():
        n, s = len(trials_), sum(t["success"] for t in trials_)
        failures: dict[str, int] = {}
        for t in trials_:
            if t["failure"]:
                failures[t["failure"]] = failures.get(t["failure"], 0) + 1
        switches = sum(sum(t["switched_by_phase"]) for t in trials_)
        rows[m] = {
            "trials": n,
            "successes": s,
            "success_rate": s / n if n else None,
            "wilson_95": wilson(s, n),
            "failures": failures,
            "phase_switches": switches,
            "budget_switches": sum(t["budget_hits"] for t in trials_),
            "per_trial": trials_,
        }
    return {
        "suite": suite,
        "demo": demo_kind,
        "tasks": len(entries),
        "trials_per_task": trials,
        "eps": eps,
        "window": window,
        "methods": rows,
    }

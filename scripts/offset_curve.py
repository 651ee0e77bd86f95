"""How precise must perception be? The oracle-state controller fed the true positions plus a
constant offset per trial (normal, ``sd`` per coordinate, on the target's xyz and the
receptacle's xy; a pick's goal is its receptacle and moves with it), against its success.

    .venv/bin/python scripts/offset_curve.py --policy checkpoints/oracle_state_dart.pt \
        --split validation --tasks 20 --trials 3 --seed 1 --workers 2 --out results/offset_curve.json

Each trial's subtask, placement and offset come from (seed, sd, task, trial): every sd sees the
same subtasks and placements. With ``--fresh`` the offset is drawn anew at every step instead
(per-frame noise, which a controller averages out). Writes the JSON (with its command,
revision and seed) and a Markdown table beside it.
"""

from __future__ import annotations

import argparse
import multiprocessing
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np
import torch

_CTX: dict = {}


def _init(policy: str, suite: str, split: str) -> None:
    from ohil import sim
    from ohil.evaluate.primitives import env_options
    from ohil.learners import load_learner

    torch.set_num_threads(1)
    learner, ckpt = load_learner(policy)
    if learner.kind != "oracle-state":
        raise SystemExit(f"{policy}: a {learner.kind!r} checkpoint; the offset curve needs `ohil train oracle`'s")
    _CTX.update(learner=learner, env=sim.make(suite, embodiment="robot", **env_options(ckpt, split)), split=split)


def _trial(args) -> bool:
    from ohil import sim
    from ohil.evaluate.primitives import EVAL_STREAM, release_point
    from ohil.learners import begin_episode
    from ohil.seeds import derive_seed

    seed, sd_mm, i, k, fresh, suite = args
    learner, env = _CTX["learner"], _CTX["env"]
    task_seed = derive_seed(seed, EVAL_STREAM, i)
    spec = sim.ENVS[suite](np.random.default_rng(task_seed), _CTX["split"])
    obs, info = env.reset(seed=derive_seed(task_seed, 2, k), options={"task": spec})
    rng = np.random.default_rng([seed, sd_mm, i, k])
    offset = rng.normal(size=5) * sd_mm / 1000
    episode = begin_episode(learner, learner.adapt_to(None))  # a fresh memory (a clock controller's)
    for _ in range(450):
        if fresh:
            offset = rng.normal(size=5) * sd_mm / 1000
        p = env.privileged_state(release=release_point(learner)).copy()
        p[0:5] += offset
        if p[7] < 0.5:
            p[5:7] = p[3:5]  # a pick's goal is its receptacle
        action = learner.act(episode, None, torch.as_tensor(obs["state"])[None], torch.as_tensor(p)[None])[0].numpy()
        obs, _, _, truncated, info = env.step(action)
        if info["success"] or truncated:
            break
    return bool(info["success"])


def main() -> None:
    from ohil.evaluate.rollout import wilson
    from ohil.progress import tqdm
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--policy", required=True)
    ap.add_argument("--suite", default="pick-place")
    ap.add_argument("--split", default="validation")
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--trials", type=int, default=3)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--sd-cm", default="0,0.5,1,1.5,2,3")
    ap.add_argument("--fresh", action="store_true", help="a new offset every step (per-frame noise)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    sds = [float(s) for s in a.sd_cm.split(",")]
    origin = script_provenance(a.seed)
    jobs = [
        (a.seed, round(sd * 10), i, k, a.fresh, a.suite) for sd in sds for i in range(a.tasks) for k in range(a.trials)
    ]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        a.workers, mp_context=ctx, initializer=_init, initargs=(a.policy, a.suite, a.split)
    ) as pool:
        outcomes = list(tqdm(pool.map(_trial, jobs, chunksize=4), total=len(jobs), desc="offset curve", unit="trial"))
    n = a.tasks * a.trials
    rows = []
    for j, sd in enumerate(sds):
        s = sum(outcomes[j * n : (j + 1) * n])
        rows.append({"sd_cm": sd, "successes": s, "trials": n, "success_rate": s / n, "wilson_95": wilson(s, n)})
    result = {
        **origin,
        "policy": a.policy,
        "suite": a.suite,
        "split": a.split,
        "tasks": a.tasks,
        "trials_per_task": a.trials,
        "offset": "fresh every step" if a.fresh else "constant per trial",
        "rows": rows,
    }
    lines = [f"| offset sd (cm, {result['offset']}) | success |", "| --- | --- |"]
    for r in rows:
        lo, hi = r["wilson_95"]
        lines.append(
            f"| {r['sd_cm']:g} | {r['success_rate']:.1%} [{lo:.1%}, {hi:.1%}] ({r['successes']}/{r['trials']}) |"
        )
    print(write_result(a.out, result, "\n".join(lines)))


if __name__ == "__main__":
    main()

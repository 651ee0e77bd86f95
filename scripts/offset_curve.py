"""How precise must perception be? The oracle-state controller fed the true positions plus a
constant offset per trial (normal, ``sd`` per coordinate, on the target's xyz and the
receptacle's xy; a pick's goal is its receptacle and moves with it), against its success.

    .venv/bin/python scripts/offset_curve.py --policy checkpoints/oracle_state_dart.pt \
        --split validation --tasks 20 --trials 3 --seed 1 --workers 2 --out results/offset_curve.json

Each trial's subtask, placement and offset come from (seed, sd, task, trial): every sd sees the
same subtasks and placements. With ``--fresh`` the offset is drawn anew at every step instead
(per-frame noise, which a controller averages out).

``--lead-cm`` sweeps a directed bias instead, for pushes: the receptacle's position moved that
far along the push (from where the receptacle starts toward its goal; positive: ahead of the
receptacle, as an estimate that runs ahead of a pushed container), the same at every step, on
the true positions otherwise. ``--margin-cm`` moves the goal that much further along the push
in every row (what ``ohil evaluate primitives --push-margin`` does to a perception's held goal).

    .venv/bin/python scripts/offset_curve.py --policy checkpoints/perception_slot.pt --suite push \
        --lead-cm 0,1,2,3,4 --out results/push_lead_curve.json

``--policy`` takes an oracle-state checkpoint or a perception body (``ohil train conditioned``),
whose controllers are then fed the true positions in place of its estimates. Writes the JSON
(with its command, revision and seed) and a Markdown table beside it.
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
    from ohil.learners import MEMORY, load_learner

    torch.set_num_threads(1)
    learner, ckpt = load_learner(policy)
    if learner.kind == "oracle-state":
        act = learner.act
    elif learner.kind == "perception":  # its controllers, on the true positions

        @torch.no_grad()
        def act(episode, image, state, privileged):
            return learner.controller.control(state, privileged, episode.get(MEMORY))
    else:
        raise SystemExit(
            f"{policy}: a {learner.kind!r} checkpoint; the offset curve needs `ohil train oracle`'s or a perception body"
        )
    env = sim.make(suite, embodiment="robot", **env_options(ckpt, split))
    _CTX.update(learner=learner, act=act, env=env, split=split)


def _trial(args) -> bool:
    from ohil import sim
    from ohil.evaluate.primitives import EVAL_STREAM, release_point
    from ohil.learners import begin_episode
    from ohil.learners.conditioned import task_descriptor
    from ohil.seeds import derive_seed

    seed, sd_mm, lead_mm, margin_mm, i, k, fresh, suite = args
    learner, act, env = _CTX["learner"], _CTX["act"], _CTX["env"]
    task_seed = derive_seed(seed, EVAL_STREAM, i)
    spec = sim.ENVS[suite](np.random.default_rng(task_seed), _CTX["split"])
    obs, info = env.reset(seed=derive_seed(task_seed, 2, k), options={"task": spec})
    rng = np.random.default_rng([seed, sd_mm, i, k])
    offset = rng.normal(size=5) * sd_mm / 1000
    start = env.privileged_state(release=release_point(learner))
    along = push_direction(start)
    told = task_descriptor(spec) if "task" in learner.reads else None
    episode = begin_episode(learner, learner.adapt_to(None, told))  # a fresh memory (a clock controller's)
    for _ in range(450):
        if fresh:
            offset = rng.normal(size=5) * sd_mm / 1000
        p = env.privileged_state(release=release_point(learner)).copy()
        p[0:5] += offset
        p[3:5] += along * lead_mm / 1000
        p[5:7] += along * margin_mm / 1000
        if p[7] < 0.5:
            p[5:7] = p[3:5]  # a pick's goal is its receptacle
        state = torch.as_tensor(obs["state"])[None]
        action = act(episode, None, state, torch.as_tensor(p)[None])[0].numpy()
        obs, _, _, truncated, info = env.step(action)
        if info["success"] or truncated:
            break
    return bool(info["success"]), spec.primitives[0].receptacle


def push_direction(privileged: np.ndarray) -> np.ndarray:
    """The unit vector from a push's receptacle to its goal (xy) in ``privileged``; zeros for a pick."""
    if privileged[7] < 0.5:
        return np.zeros(2)
    d = privileged[5:7] - privileged[3:5]
    return d / max(float(np.linalg.norm(d)), 1e-9)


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
    ap.add_argument("--lead-cm", default=None, help="rows of a push receptacle's lead along the push (cm), no sd")
    ap.add_argument("--margin-cm", type=float, default=0.0, help="a push's goal moved this far past it (cm)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    if a.lead_cm is not None and a.suite != "push":
        raise SystemExit("--lead-cm is a bias along a push: it needs --suite push")
    if a.lead_cm is not None:  # rows of leads, no random offset
        key, values = "lead_cm", [float(v) for v in a.lead_cm.split(",")]
        row_args = [(0, round(v * 10)) for v in values]
    else:
        key, values = "sd_cm", [float(s) for s in a.sd_cm.split(",")]
        row_args = [(round(v * 10), 0) for v in values]
    margin_mm = round(a.margin_cm * 10)
    origin = script_provenance(a.seed)
    jobs = [
        (a.seed, sd_mm, lead_mm, margin_mm, i, k, a.fresh, a.suite)
        for sd_mm, lead_mm in row_args
        for i in range(a.tasks)
        for k in range(a.trials)
    ]
    ctx = multiprocessing.get_context("spawn")
    with ProcessPoolExecutor(
        a.workers, mp_context=ctx, initializer=_init, initargs=(a.policy, a.suite, a.split)
    ) as pool:
        outcomes = list(tqdm(pool.map(_trial, jobs, chunksize=4), total=len(jobs), desc="offset curve", unit="trial"))
    n = a.tasks * a.trials
    rows = []
    for j, v in enumerate(values):
        these = outcomes[j * n : (j + 1) * n]
        s = sum(ok for ok, _ in these)
        row = {key: v, "successes": s, "trials": n, "success_rate": s / n, "wilson_95": wilson(s, n)}
        if a.suite == "push":  # the bin and the containers apart: their goals differ
            for kind in ("bin", "container"):
                of = [ok for ok, rec in these if rec.startswith(kind)]
                row[kind] = [sum(of), len(of)]
        rows.append(row)
    result = {
        **origin,
        "policy": a.policy,
        "suite": a.suite,
        "split": a.split,
        "tasks": a.tasks,
        "trials_per_task": a.trials,
        "offset": "fresh every step" if a.fresh else "constant per trial",
        **({"margin_cm": a.margin_cm} if a.margin_cm else {}),
        "rows": rows,
    }
    what = "receptacle's lead along the push (cm" if key == "lead_cm" else "offset sd (cm"
    if a.margin_cm:
        what += f", goal moved {a.margin_cm:g} cm past it"
    split = a.suite == "push"
    lines = [f"| {what}, {result['offset']}) | success |" + (" bin | container |" if split else "")]
    lines.append("| --- | --- |" + (" --- | --- |" if split else ""))
    for r in rows:
        lo, hi = r["wilson_95"]
        line = f"| {r[key]:g} | {r['success_rate']:.1%} [{lo:.1%}, {hi:.1%}] ({r['successes']}/{r['trials']}) |"
        if split:
            line += "".join(f" {r[kind][0]}/{r[kind][1]} |" for kind in ("bin", "container"))
        lines.append(line)
    print(write_result(a.out, result, "\n".join(lines)))


if __name__ == "__main__":
    main()

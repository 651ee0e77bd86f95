"""Does a policy go back for an object it dropped? Each trial is a pick of an evaluation subtask
(the same subtasks, demos and placements as `ohil evaluate primitives`) with one forced drop in
the carry: once the target object is lifted ``--lift-cm`` above where it stood and carried
``--carry-cm`` from there, the grip is held open for ``--open-steps`` steps whatever the policy says
(and with ``--reclose-steps`` then held closed for that many more, so that the policy takes over
with the fingers closed on nothing, as after a slip); then the policy acts alone again, for the
evaluation's budget (three demo lengths, the success held for its settle steps). Per trial:
whether the object was dropped (it came back down, onto the table or a receptacle's floor), whether it was grasped
and lifted again, the pick's success; and on the frames that decide whether the policy goes back
(after the drop, before the object is lifted again, while the hand is away from it) the share
with the fingers closed and, for a perception body, the share whose target estimate lies nearer
the hand than the object and the estimate's median error. Those are summed up over the drops
that did not fall into the receptacle. The oracle (true positions)
says what the controller can do; a perception body says what its estimate lets it do.

    .venv/bin/python scripts/drop_probe.py --policy checkpoints/oracle_release.pt --split validation \\
        --tasks 20 --trials 1 --seed 1 --out results/drop_probe_oracle_release.json
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from tqdm import tqdm

from ohil import sim
from ohil.evaluate import primitives as P
from ohil.evaluate.drops import AWAY_M, CLOSED_BELOW, DOWN_M, LIFTED_M
from ohil.evaluate.rollout import StageWatch, demo_tensors
from ohil.learners import begin_episode
from ohil.learners.conditioned import task_descriptor
from ohil.parallel import worker_pool
from ohil.provenance import script_provenance, write_result
from ohil.seeds import derive_seed

OPEN, CLOSE = -1.0, 1.0


def drop_trial(args) -> dict:
    """One pick with a forced drop (see the module's doc)."""
    seed, task, trial, lift, carry, open_steps, reclose_steps, settle = args
    ctx = P._WORKER
    learner, envs, suite, split = ctx["learner"], ctx["envs"], ctx["suite"], ctx["split"]
    env = envs["robot"]
    task_seed = derive_seed(seed, P.EVAL_STREAM, task)
    spec = sim.ENVS[suite](np.random.default_rng(task_seed), split)
    demos = {e: P.one_shot_demo(envs[e], derive_seed(task_seed, 1, k), spec) for k, e in enumerate(envs)}
    told = task_descriptor(spec) if "task" in learner.reads else None
    params = learner.adapt_to(demo_tensors(demos["robot"], True), told)
    budget = 3 * max(len(d.images) for d in demos.values())
    primitive = spec.primitives[0]
    rest_z = spec.objects[primitive.obj].half_size[2]
    obs, info = env.reset(seed=derive_seed(task_seed, 2, trial), options={"task": spec})
    start = env.object_pos(primitive.obj)[:2].copy()
    episode = begin_episode(learner, params)
    explains = hasattr(learner, "explain")
    watch, step, done_at = StageWatch(), 0, None
    forced_from, dropped_at, relifted = None, None, False
    on_hand, error, closed = [], [], []
    while step < budget or (done_at is not None and step < done_at + settle):
        with torch.no_grad():
            if explains:
                out = learner.explain(episode, *P.observation_tensors(obs))
                action, estimate = out["action"][0].numpy().copy(), out["estimate"][0, :3].numpy()
            else:
                action = P.policy_action(learner, episode, obs, P._privileged(learner, env)).copy()
                estimate = None
        obj, robot = env.object_pos(primitive.obj), env.robot_state()
        hand = robot[:3]
        if forced_from is None and obj[2] > rest_z + lift and np.linalg.norm(obj[:2] - start) > carry:
            forced_from = step
        if forced_from is not None and step < forced_from + open_steps:
            action[3] = OPEN  # the forced drop
        elif forced_from is not None and step < forced_from + open_steps + reclose_steps:
            action[3] = CLOSE  # the fingers closed again on nothing (a slip)
        if forced_from is not None and dropped_at is None and obj[2] < rest_z + DOWN_M:
            dropped_at = step
        if dropped_at is not None and not relifted:
            if obj[2] > rest_z + LIFTED_M:
                relifted = True
            elif np.linalg.norm(hand[:2] - obj[:2]) > AWAY_M:  # what the policy sees before it is back
                closed.append(bool(robot[3] < CLOSED_BELOW))
                if estimate is not None:
                    miss = np.linalg.norm(estimate[:2] - obj[:2])
                    on_hand.append(bool(np.linalg.norm(estimate[:2] - hand[:2]) < miss))
                    error.append(float(miss) * 100)
        obs, _, _, truncated, info = env.step(action)
        watch.update(env, primitive)
        step += 1
        if done_at is None and info["success"] and (dropped_at is not None or forced_from is None):
            done_at = step
        if truncated or (done_at is not None and step >= done_at + settle):
            break
    return {
        "task": task,
        "trial": trial,
        "receptacle": primitive.receptacle,
        "carried": forced_from is not None,
        "forced_open_at": forced_from,
        "dropped": dropped_at is not None,
        "dropped_at": dropped_at,
        "lifted_again": relifted,
        "success": bool(info["success"]) and dropped_at is not None,
        "failure": watch.failure(env, primitive, bool(info["success"])),
        "steps": step,
        "fingers_closed_after_drop": round(float(np.mean(closed)), 3) if closed else None,
        "estimate_on_the_hand_after_drop": round(float(np.mean(on_hand)), 3) if on_hand else None,
        "estimate_error_after_drop_cm": round(float(np.median(error)), 2) if error else None,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--policy", required=True, help="an oracle or perception checkpoint")
    ap.add_argument("--split", default="validation")
    ap.add_argument("--tasks", type=int, default=20)
    ap.add_argument("--trials", type=int, default=1)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--lift-cm", type=float, default=5.0)
    ap.add_argument("--carry-cm", type=float, default=5.0)
    ap.add_argument("--open-steps", type=int, default=6)
    ap.add_argument(
        "--reclose-steps", type=int, default=0, help="then hold the grip closed this many steps (a slip); 0: not"
    )
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if a.split == "test":
        raise SystemExit("--split test: the probe steers a choice (what the data must teach); use validation")
    settle = P.SETTLE_STEPS
    jobs = [
        (a.seed, i, k, a.lift_cm / 100, a.carry_cm / 100, a.open_steps, a.reclose_steps, settle)
        for i in range(a.tasks)
        for k in range(a.trials)
    ]
    P._worker_init(a.policy, "pick-place", a.split, 1, envs=False)
    kind, reads = P._WORKER["learner"].kind, sorted(P._WORKER["learner"].reads)
    rows = []
    with worker_pool(a.workers, P._worker_init, (a.policy, "pick-place", a.split, 1, True)) as pool:
        for row in tqdm(pool.map(drop_trial, jobs), total=len(jobs), desc="drop trials", unit="trial"):
            rows.append(row)
    dropped = [r for r in rows if r["dropped"]]
    fell_in = [r["success"] and not r["lifted_again"] for r in dropped]  # and stayed there
    recovered = sum(r["success"] and r["lifted_again"] for r in dropped)
    summary = {
        "trials": len(rows),
        "dropped": len(dropped),
        "lifted_again": sum(r["lifted_again"] for r in dropped),
        "fell_in": sum(fell_in),
        "recovered": recovered,
        "recovered_wilson_95": P.wilson(recovered, len(dropped)) if dropped else None,
    }
    outside = [r for r, inside in zip(dropped, fell_in, strict=True) if not inside]

    def median(key: str, digits: int) -> float | None:
        values = [r[key] for r in outside if r[key] is not None]
        return round(float(np.median(values)), digits) if values else None

    for key, digits in (
        ("fingers_closed_after_drop", 3),
        ("estimate_on_the_hand_after_drop", 3),
        ("estimate_error_after_drop_cm", 2),
    ):
        if (value := median(key, digits)) is not None:
            summary[f"{key}_median"] = value
    out = {
        **script_provenance(a.seed, "default"),
        "checkpoint": a.policy,
        "learner": kind,
        "reads": reads,
        "split": a.split,
        "lift_cm": a.lift_cm,
        "carry_cm": a.carry_cm,
        "open_steps": a.open_steps,
        "reclose_steps": a.reclose_steps,
        "summary": summary,
        "per_trial": rows,
    }
    lo, hi = summary["recovered_wilson_95"] or (0.0, 0.0)
    table = (
        "| policy | reads | trials | dropped | fell into the receptacle | grasped and lifted again | "
        "recovered (lifted again, and the pick succeeds) | "
        "after the drop, before it is lifted again, hand away: fingers closed (median share of frames) | "
        "estimate nearer the hand (median share) | its error (median, cm) |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
        f"| {a.policy} | {', '.join(reads)} | {len(rows)} | {len(dropped)} | {summary['fell_in']} | {summary['lifted_again']} | "
        f"{summary['recovered']} [{lo:.0%}, {hi:.0%}] | {summary.get('fingers_closed_after_drop_median', '-')} | "
        f"{summary.get('estimate_on_the_hand_after_drop_median', '-')} | "
        f"{summary.get('estimate_error_after_drop_cm_median', '-')} |\n"
    )
    note = (
        f"Pick & place, {a.split} subtasks (seed {a.seed}), {a.trials} trial(s) each: the grip forced open for "
        f"{a.open_steps} steps once the object is {a.lift_cm:g} cm up and {a.carry_cm:g} cm on from where it stood, "
        + (
            f"then closed for {a.reclose_steps} steps (a slip: the fingers closed on nothing), "
            if a.reclose_steps
            else ""
        )
        + "then the policy alone for the evaluation's "
        f"budget (a success held {settle} steps). Recovered: the object grasped and lifted again after the drop, and "
        "the pick succeeds; an object that fell into the receptacle and stayed is counted apart, and left out of the "
        "last three columns (medians over the other drops' trials)."
    )
    print(write_result(a.out, out, table, note))


if __name__ == "__main__":
    main()

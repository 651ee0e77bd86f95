"""How a perception body's failed picks fail, step by step: each failed trial of an `ohil evaluate
primitives` result run again (the same subtask, demo and placement: the rollout is deterministic,
and each re-run says whether it failed the same way), with the hand, the grip, the target object
and the body's estimate of it recorded at every step. Per trial: how far off the object sat in the
hand when the grip closed, whether the object was lifted and then fell while the hand was away
from it (a drop), the hand's speed at the drop, and after a drop the share of frames whose target
estimate lies nearer the hand than the object (the perception "sees" the object in the hand).
Truth is read to score only; the re-run acts on the estimates, as the evaluation did.

    .venv/bin/python scripts/failure_traces.py results/primitives_perception_release_validation.json \\
        --out results/failure_traces_release_validation.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import torch
from tqdm import tqdm

from ohil import sim
from ohil.evaluate import primitives as P
from ohil.evaluate.rollout import StageWatch, demo_tensors
from ohil.learners import begin_episode
from ohil.learners.conditioned import task_descriptor
from ohil.provenance import script_provenance, write_result
from ohil.seeds import derive_seed

CLOSED = 0.6
"""The grip counts as closed below this share of its open width (the robot state's 4th entry)."""
AWAY_M = 0.04
"""A lifted object that comes back to rest while the hand is farther than this from it was dropped."""


def trace(ctx: dict, seed: int, task: int, trial: int, settle: int) -> dict:
    """One trial of the evaluation, re-run with a record of every step."""
    learner, envs, suite, split = ctx["learner"], ctx["envs"], ctx["suite"], ctx["split"]
    env = envs["robot"]
    task_seed = derive_seed(seed, P.EVAL_STREAM, task)
    spec = sim.ENVS[suite](np.random.default_rng(task_seed), split)
    demos = {e: P.one_shot_demo(envs[e], derive_seed(task_seed, 1, k), spec) for k, e in enumerate(envs)}
    params = learner.adapt_to(demo_tensors(demos["robot"], True), task_descriptor(spec))
    budget = 3 * max(len(d.images) for d in demos.values())
    primitive = spec.primitives[0]
    obs, info = env.reset(seed=derive_seed(task_seed, 2, trial), options={"task": spec})
    episode = begin_episode(learner, params)
    watch, steps, done_at, step = StageWatch(), [], None, 0
    while step < budget or (done_at is not None and step < done_at + settle):
        with torch.no_grad():
            out = learner.explain(episode, *P.observation_tensors(obs))
        state = env.robot_state()
        steps.append({
            "hand": state[:3].tolist(), "grip": float(state[3]),
            "object": env.object_pos(primitive.obj).tolist(),
            "estimate": out["estimate"][0, :3].tolist(),
        })  # fmt: skip
        obs, _, _, truncated, info = env.step(out["action"][0].numpy())
        watch.update(env, primitive)
        step += 1
        if done_at is None and info["success"]:
            done_at = step
        if truncated or (done_at is not None and step >= done_at + settle):
            break
    return {
        "failure": watch.failure(env, primitive, info["success"]),
        "steps": steps,
        "half_height": spec.objects[primitive.obj].half_size[2],
    }


def measures(record: dict) -> dict:
    hand = np.array([s["hand"] for s in record["steps"]])
    grip = np.array([s["grip"] for s in record["steps"]])
    obj = np.array([s["object"] for s in record["steps"]])
    est = np.array([s["estimate"] for s in record["steps"]])
    out = {"grip_closed_at": None, "offset_in_hand_cm": None, "lifted": False, "dropped_at": None,
           "hand_speed_at_drop_cm_per_step": None, "estimate_on_the_hand_after_drop": None}  # fmt: skip
    closed = np.nonzero(grip < CLOSED * grip[0])[0]
    if len(closed):
        t = int(closed[0])
        out["grip_closed_at"] = t
        out["offset_in_hand_cm"] = np.round((obj[t, :2] - hand[t, :2]) * 100, 2).tolist()
    rest = obj[0, 2]
    lifted = np.nonzero(obj[:, 2] > rest + 0.03)[0]
    if len(lifted):
        out["lifted"] = True
        after = np.arange(int(lifted[0]), len(obj))
        fell = after[
            (obj[after, 2] < rest + 0.005) & (np.linalg.norm(obj[after, :2] - hand[after, :2], axis=1) > AWAY_M)
        ]
        if len(fell):
            # the drop: the last step the object was still lifted before it came back to rest
            t = int(after[(after < fell[0]) & (obj[after, 2] > rest + 0.03)][-1])
            out["dropped_at"] = t
            out["hand_speed_at_drop_cm_per_step"] = round(float(np.linalg.norm(hand[t] - hand[t - 1]) * 100), 2)
            later = np.arange(int(fell[0]), len(obj))
            near_hand = np.linalg.norm(est[later, :2] - hand[later, :2], 1) < np.linalg.norm(
                est[later, :2] - obj[later, :2], 1
            )
            out["estimate_on_the_hand_after_drop"] = round(float(near_hand.mean()), 3)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("result", help="an `ohil evaluate primitives` JSON of a perception body (pick-place)")
    ap.add_argument("--row", default="robot")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    result = json.loads(Path(a.result).read_text())
    if result.get("suite") != "pick-place":
        raise SystemExit(f"{a.result}: a {result.get('suite')!r} result; the traces are of picks")
    P._worker_init(result["checkpoint"], "pick-place", result["split"], a.threads)
    failed = [t for t in result["rows"][a.row]["per_trial"] if not t["success"]]
    rows = []
    for t in tqdm(failed, desc="failed trials", unit="trial"):
        record = trace(P._WORKER, result["seed"], t["task"], t["trial"], result.get("settle_steps", P.SETTLE_STEPS))
        rows.append({"task": t["task"], "trial": t["trial"], "receptacle": t["receptacle"], "failure": t["failure"],
                     "reproduced": record["failure"] == t["failure"], **measures(record)})  # fmt: skip
    lines = [
        f"| {r['task']} | {r['trial']} | {r['receptacle']} | {r['failure']} | {'yes' if r['reproduced'] else 'no'} | "
        f"{r['grip_closed_at']} | {r['offset_in_hand_cm']} | {'yes' if r['lifted'] else 'no'} | {r['dropped_at']} | "
        f"{r['hand_speed_at_drop_cm_per_step']} | {r['estimate_on_the_hand_after_drop']} |"
        for r in rows
    ]
    head = (
        "| task | trial | receptacle | failure | re-run fails alike | grip closed at step | object - hand at the close "
        "(x, y cm) | lifted | dropped at step | hand speed then (cm/step) | after the drop: estimate nearer the hand |\n"
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |\n"
    )
    note = (
        f"Every failed trial of `{a.result}` ({result['split']}, seed {result['seed']}) run again with a record of each "
        f"step. The grip counts as closed below {CLOSED:g} of its opening; a drop is a lifted object that comes back "
        f"to rest more than {AWAY_M * 100:g} cm from the hand; the last column is the share of the frames after it "
        "whose target estimate lies nearer the hand than the object."
    )
    out = {**script_provenance(result["seed"], result.get("preset")), "source": a.result, "checkpoint": result["checkpoint"],
           "split": result["split"], "eval_seed": result["seed"], "trials": rows}  # fmt: skip
    print(write_result(Path(a.out), out, head + "\n".join(lines) + "\n", note))


if __name__ == "__main__":
    main()

"""Rerun committed primitive evaluations with today's code and compare them trial by trial.

    .venv/bin/python scripts/rerun_check.py --out results/episode_constants_check.json \
        results/primitives_perception_verifier_validation.json \
        results/primitives_perception_verifier_margin_push_validation.json

Each argument is the JSON of an ``ohil evaluate primitives`` run. Its evaluation is run again
(the same checkpoint, suite, split, seed, tasks, trials and rollout settings, no videos) and
every trial of the robot-demo row is set beside the committed one: success, failure stage,
steps, and the largest difference in its perception errors. A change that should leave the
rollouts as they were (the episode constants of :meth:`ohil.models.perception.Perception.
episode_constants`, which change the first convs' float rounding only) shows here whether the
committed rows still stand for the code.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

ROW = "robot"


def _numbers(tree) -> list[float]:
    """The perception errors of a trial's record, in cm, in a fixed order (not its frame counts)."""
    if isinstance(tree, dict):
        return [v for k in sorted(tree) if k != "frames" for v in _numbers(tree[k])]
    if isinstance(tree, list):
        return [v for x in tree for v in _numbers(x)]
    return [float(tree)] if isinstance(tree, (int, float)) and not isinstance(tree, bool) else []


def compare(old: list[dict], new: list[dict]) -> dict:
    """Trial-by-trial agreement of two ``per_trial`` lists of the same evaluation."""
    if [(t["task"], t["trial"]) for t in old] != [(t["task"], t["trial"]) for t in new]:
        raise ValueError("the two evaluations hold different trials")
    differ = [
        {k: (a[k], b[k]) for k in ("task", "trial", "success", "failure", "steps")}
        for a, b in zip(old, new, strict=True)
        if (a["success"], a["failure"], a["steps"]) != (b["success"], b["failure"], b["steps"])
    ]
    gaps = [
        max((abs(x - y) for x, y in zip(_numbers(a.get("perception")), _numbers(b.get("perception")), strict=False)),
            default=0.0)
        for a, b in zip(old, new, strict=True)
    ]  # fmt: skip
    return {
        "trials": len(old),
        "successes_committed": sum(t["success"] for t in old),
        "successes_rerun": sum(t["success"] for t in new),
        "same_outcome": sum(a["success"] == b["success"] for a, b in zip(old, new, strict=True)),
        "same_success_failure_and_steps": len(old) - len(differ),
        "differing_trials": differ,
        "max_perception_error_difference_cm": float(np.max(gaps)) if gaps else 0.0,
        "median_perception_error_difference_cm": float(np.median(gaps)) if gaps else 0.0,
    }


def main() -> None:
    from ohil.evaluate.primitives import evaluate_primitives
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("results", nargs="+", type=Path, help="JSONs of `ohil evaluate primitives` runs")
    a = ap.parse_args()
    rows, lines = [], []
    for path in a.results:
        try:
            r = json.loads(path.read_text())
            old = r["rows"][ROW]["per_trial"]
        except (OSError, json.JSONDecodeError, KeyError) as err:
            sys.exit(f"{path}: not an `ohil evaluate primitives` result with per-trial {ROW} rows ({err!r})")
        new = evaluate_primitives(
            r["checkpoint"],
            r["suite"],
            r["tasks"],
            r["trials_per_task"],
            seed=r["seed"],
            videos=0,
            split=r["split"],
            workers=a.workers,
            hold=r.get("hold"),
            track=r.get("track_sd"),
            settle=r["settle_steps"],
            controller=r.get("controller"),
            hold_frames=r.get("hold_frames"),
            push_margin=r.get("push_margin_cm"),
            verify=r.get("verify"),
        )
        if new["checkpoint_sha256"] != r["checkpoint_sha256"]:
            sys.exit(f"{path}: its checkpoint {r['checkpoint']} has changed since; nothing to compare")
        c = compare(old, new["rows"][ROW]["per_trial"])
        rows.append({"result": str(path), "committed_command": r["command"], "committed_git_rev": r["git_rev"],
                     "suite": r["suite"], "split": r["split"], "seed": r["seed"], **c})  # fmt: skip
        lines.append(
            f"| `{path.name}` | {r['suite']} | {r['split']}, {r['seed']} | {c['successes_committed']}/{c['trials']} | "
            f"{c['successes_rerun']}/{c['trials']} | {c['same_outcome']}/{c['trials']} | "
            f"{c['same_success_failure_and_steps']}/{c['trials']} | {c['max_perception_error_difference_cm']:.2g} / "
            f"{c['median_perception_error_difference_cm']:.2g} |"
        )
    table = "\n".join(
        [
            "| committed result | suite | split, seed | committed | rerun | same outcome | same outcome, failure and "
            "steps | perception-error difference, largest / median (cm) |",
            "| --- | --- | --- | --- | --- | --- | --- | --- |",
            *lines,
        ]
    )
    note = (
        f"Each committed evaluation run again with the code of this revision (its checkpoint unchanged), the {ROW}-"
        "demo row trial by trial: success, failure stage and steps, and the largest and the median over trials of "
        "a trial's largest difference in the perception errors the two runs record (the median |error| and the "
        "bias per coordinate, cm). A trial that succeeds a step earlier or later sees other frames from there."
    )
    print(write_result(a.out, {**script_provenance(None), "rows": rows}, table, note))


if __name__ == "__main__":
    main()

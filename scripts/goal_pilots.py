"""The push goal's pilots in one table (validation textures, development seed 1).

    .venv/bin/python scripts/goal_pilots.py --out results/goal_pilots.json \
        "stage 2, per frame=runs/goal_stage2_none_push_val.json" ...

Each argument is ``LABEL=EVALUATION`` (an ``ohil evaluate primitives --split validation`` JSON);
a pick & place evaluation of the same policy may follow as ``LABEL=PUSH_JSON,PICK_JSON``. A row
gives what the policy held (``hold``) and how it was trained (its run's ``goal_frames``,
``push_share``, whether a container's goal is the receptacle plus an offset
(``displaced_goal``), steps and init, read from the checkpoint that the evaluation ran:
:func:`evaluated_checkpoint`), the push success on the bin and on the containers apart, the
goal's per-episode |bias| (median, 90th percentile) on each, and the pick & place success. The
goal of a container push (10 cm beside where it stood) is a bare spot on the table; the bin's
is a marker that the pushed bin ends up covering: the two fail for different reasons.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def receptacles(ev: dict) -> list[str]:
    """Each trial's receptacle: recorded by the evaluation, else its task regenerated from the seed."""
    trials = ev["rows"]["robot"]["per_trial"]
    if all("receptacle" in t for t in trials):
        return [t["receptacle"] for t in trials]
    from ohil import sim
    from ohil.evaluate.primitives import EVAL_STREAM
    from ohil.seeds import derive_seed

    def of(i: int) -> str:
        spec = sim.ENVS[ev["suite"]](np.random.default_rng(derive_seed(ev["seed"], EVAL_STREAM, i)), ev["split"])
        return spec.primitives[0].receptacle

    return [of(t["task"]) for t in trials]


def evaluated_checkpoint(ev: dict) -> dict:
    """The checkpoint an evaluation ran: the file as it is now or as it stood at the evaluation's
    revision (a later stage may have replaced it). The one whose SHA-256 the evaluation recorded;
    for evaluations from before that was recorded, the newest candidate of the evaluated step
    that was made before the evaluation."""
    from ohil.checkpoints import load_checkpoint

    path = ev["checkpoint"]
    candidates = [load_checkpoint(path)] if Path(path).exists() else []
    shown = subprocess.run(["git", "show", f"{ev['git_rev']}:{path}"], capture_output=True, cwd=ROOT)
    if shown.returncode == 0:
        with tempfile.TemporaryDirectory() as tmp:
            at_rev = Path(tmp) / Path(path).name
            at_rev.write_bytes(shown.stdout)
            candidates.append(load_checkpoint(at_rev))
    if "checkpoint_sha256" in ev:
        found = [c for c in candidates if c["sha256"] == ev["checkpoint_sha256"]]
    else:

        def made(c):
            return (c["config"].get("provenance") or {}).get("created", "")

        found = [c for c in candidates if c["step"] == ev.get("training_step") and made(c) <= ev["created"]]
        found.sort(key=made, reverse=True)
    if not found:
        sys.exit(f"{path}: the checkpoint that {ev['command']!r} evaluated is neither the file now nor at its revision")
    return found[0]


def training(ev: dict) -> dict:
    """How the evaluated policy was trained: the options its checkpoint records."""
    task = evaluated_checkpoint(ev)["config"]["task"]
    opts = task.get("options", {})
    return {
        "goal_frames": opts.get("goal_frames", "all"),
        "push_share": opts.get("push_share", 0.0),
        "displaced_goal": opts.get("displaced_goal", False),
        "steps": task.get("bc", {}).get("steps"),
        "init": opts.get("init"),
    }


def row(label: str, push: dict, pick: dict | None) -> dict:
    for ev in (push, pick):
        if ev is not None and ev["split"] != "validation":
            sys.exit(f"{label}: a {ev['split']} evaluation; pilots are judged on validation textures only")
    trials = push["rows"]["robot"]["per_trial"]
    kinds = ["bin" if r == "bin" else "container" for r in receptacles(push)]
    out = {
        "pilot": label,
        "checkpoint": push["checkpoint"],
        "hold": push.get("hold", []),
        "training": training(push),
        "evaluation": {"command": push["command"], "git_rev": push["git_rev"], "seed": push["seed"]},
        "push": {"successes": push["rows"]["robot"]["successes"], "trials": len(trials)},
    }
    for kind in ("bin", "container"):
        mine = [t for t, k in zip(trials, kinds, strict=True) if k == kind]
        bias = np.abs([t["perception"]["goal"]["bias_cm"] for t in mine])
        out[kind] = {
            "successes": sum(t["success"] for t in mine),
            "trials": len(mine),
            "goal_bias_median_cm": np.median(bias, 0).round(2).tolist(),
            "goal_bias_p90_cm": np.percentile(bias, 90, 0).round(2).tolist(),
        }
    if pick is not None:
        r = pick["rows"]["robot"]
        out["pick_place"] = {"successes": r["successes"], "trials": r["trials"], "git_rev": pick["git_rev"]}
    return out


def markdown(rows: list[dict]) -> str:
    lines = [
        "| pilot | hold | goal frames | push share | container goal | steps | push | bin | container | goal \\|bias\\| "
        "bin (median / p90, x y) | goal \\|bias\\| container | pick & place |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        t = r["training"]

        def frac(d):
            return f"{d['successes']}/{d['trials']}"

        def bias(d):
            m, p = d["goal_bias_median_cm"], d["goal_bias_p90_cm"]
            return f"{m[0]:.2f} {m[1]:.2f} / {p[0]:.2f} {p[1]:.2f}"

        pick = frac(r["pick_place"]) if "pick_place" in r else "-"
        lines.append(
            f"| {r['pilot']} | {', '.join(r['hold']) or 'nothing'} | {t.get('goal_frames', 'all')} | "
            f"{t.get('push_share', 0.0):g} | {'receptacle + offset' if t.get('displaced_goal') else 'goal map'} | "
            f"{t.get('steps') or '-'} | {frac(r['push'])} | {frac(r['bin'])} | "
            f"{frac(r['container'])} | {bias(r['bin'])} | {bias(r['container'])} | {pick} |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("pilots", nargs="+", help="LABEL=PUSH_JSON[,PICK_JSON]")
    a = ap.parse_args()
    rows = []
    for spec in a.pilots:
        label, _, paths = spec.partition("=")
        if not paths:
            sys.exit(f"{spec!r}: write LABEL=PUSH_JSON[,PICK_JSON]")
        loaded = [json.loads(Path(p).read_text()) for p in paths.split(",")]
        rows.append(row(label, loaded[0], loaded[1] if len(loaded) > 1 else None))
    note = (
        "Validation textures, seed 1, 20 subtasks x 3 (robot-demo row; the push rows' subtasks are the same in "
        "every pilot)."
    )
    print(write_result(a.out, {**script_provenance(1), "rows": rows}, markdown(rows), note))


if __name__ == "__main__":
    main()

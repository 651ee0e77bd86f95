"""Controllers compared in one table: on the true positions, and on a perception's estimates.

    .venv/bin/python scripts/controller_pilots.py --out results/controller_pilots.json \
        runs/pilot_oracle_dart_val.json runs/swap_dart_val.json ...

Each argument is an ``ohil evaluate primitives`` JSON: of an ``ohil train oracle`` checkpoint
(it acts on the true positions), or of a perception body, with ``--controller`` (that oracle's
controller acting on the body's estimates, no training) or without (the body's own). A row
gives the controller (its checkpoint, training seed and grip clock, read from the checkpoint
the evaluation ran), what it acted on, the success with its Wilson interval, the failures, the
split, seed and rule, and the command and revision that made it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def controller_of(ev: dict) -> tuple[str, dict]:
    """The controller's checkpoint path and its training config (``task.model``, seed)."""
    from ohil.checkpoints import load_checkpoint

    if "ensemble" in ev.get("controller", {}):
        members = [controller_of({"controller": m}) for m in ev["controller"]["ensemble"]]
        seeds = ", ".join(str(cfg["seed"]) for _, cfg in members)
        return f"mean of {len(members)}: " + ", ".join(p for p, _ in members), {"clock": 0, "seed": seeds}
    path = ev["controller"]["path"] if "controller" in ev else ev["checkpoint"]
    ckpt = load_checkpoint(path)
    task = ckpt["config"]["task"]
    model = task["model"]
    if "controller" in model:  # a perception body's own controller
        model = model["controller"]
    return path, {"clock": model.get("clock", 0), "seed": task.get("seed", ckpt["config"].get("seed"))}


def row_of(path: Path) -> dict:
    ev = json.loads(path.read_text())
    robot = ev["rows"]["robot"]
    source, cfg = controller_of(ev)
    on = "true positions" if ev["learner"] == "oracle-state" else f"estimates of {Path(ev['checkpoint']).name}"
    return {
        "evaluation": str(path),
        "controller": source,
        "controller_seed": cfg["seed"],
        "grip_clock": cfg["clock"],
        "acts_on": on,
        "suite": ev["suite"],
        "split": ev["split"],
        "seed": ev["seed"],
        "tasks_x_trials": [ev["tasks"], ev["trials_per_task"]],
        "settle_steps": ev.get("settle_steps", 0),
        "successes": robot["successes"],
        "trials": robot["trials"],
        "wilson_95": robot["wilson_95"],
        "failures": robot["failures"],
        "command": ev["command"],
        "git_rev": ev["git_rev"],
    }


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("evaluations", nargs="+", type=Path)
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    rows = [row_of(p) for p in a.evaluations]
    lines = [
        "| controller | training seed | grip clock (cap) | acts on | suite, split, seed, tasks x trials | success "
        "[Wilson 95%] | failures | evaluation revision |",
        "|" + " --- |" * 8,
    ]
    for r in rows:
        lo, hi = r["wilson_95"]
        fails = ", ".join(f"{k} {v}" for k, v in sorted(r["failures"].items(), key=lambda kv: -kv[1])) or "none"
        n, k = r["tasks_x_trials"]
        lines.append(
            f"| {r['controller']} | {r['controller_seed']} | {r['grip_clock'] or 'none'} | {r['acts_on']} | "
            f"{r['suite']}, {r['split']}, {r['seed']}, {n} x {k} | {r['successes']}/{r['trials']} "
            f"[{lo:.0%}, {hi:.0%}] | {fails} | {r['git_rev'][:10]} |"
        )
    settle = sorted({r["settle_steps"] for r in rows})
    note = f"A success had to hold {' or '.join(map(str, settle))} steps (the settle rule). Each evaluation's command "
    note += "is in the JSON (`rows[].command`)."
    result = {**script_provenance(None), "rows": rows}
    print(write_result(a.out, result, "\n".join(lines), note))


if __name__ == "__main__":
    main()

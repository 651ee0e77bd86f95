"""The compound cells of `ohil evaluate compound` runs pooled over their seeds, one table.

    .venv/bin/python scripts/compound_table.py --out results/told_compound.json \
        results/compound_told/*/results.json

Each argument is a compound evaluation's ``results.json``. A row is one (suite, demo
embodiment, method, learner checkpoint) cell: each seed's successes, the pooled success with its 95% Wilson
interval, the pooled failure stages, and beside them the issue's target for the cell and the
paper's number for the suite (its Tables 1 and 2: the simulated composition with one and two
objects, the PR2's serving tasks), each marked where the interval's lower bound clears it.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections import Counter
from pathlib import Path

TARGETS = {
    ("order-fulfillment-1", "robot"): 0.75,
    ("order-fulfillment-2", "robot"): 0.60,
    ("order-fulfillment-3", "robot"): 0.45,
    ("order-fulfillment-1", "demonstrator"): 0.60,
    ("order-fulfillment-2", "demonstrator"): 0.45,
    ("serving-same", "demonstrator"): 0.55,
    ("serving-different", "demonstrator"): 0.55,
}
"""The one-shot method's targets (the issue "The paper's tables on our benchmark"), pooled."""
PAPER = {
    "order-fulfillment-1": 0.733,
    "order-fulfillment-2": 0.467,
    "serving-same": 0.50,
    "serving-different": 0.35,
}
"""The paper's composition: simulated, one object 73.3% and two 46.7%; PR2 serving 10/20 and 7/20."""


def main() -> None:
    from ohil.evaluate.compound import METHOD_LABELS
    from ohil.evaluate.rollout import wilson
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("results", nargs="+", type=Path)
    a = ap.parse_args()
    cells: dict[tuple, list] = {}
    for path in a.results:
        r = json.loads(path.read_text())
        if r.get("split") != "test":
            sys.exit(f"{path}: a {r.get('split')!r} evaluation; the table pools test evaluations only")
        for method, row in r["methods"].items():
            models = r["models"]
            learner = Path(
                {"lstm": models.get("lstm"), "told": models.get("told")}.get(method) or models["policy"]
            ).name
            if r.get("push_margin"):  # a setting of the rollouts: its own cell
                learner += f" --push-margin {r['push_margin']:g}"
            cells.setdefault((r["suite"], r["demo_embodiment"], method, learner), []).append((path, r, row))
    rows = []
    for (suite, embodiment, method, learner), runs in sorted(
        cells.items(), key=lambda kv: (kv[0][:3], kv[0][3] != "one_shot_encoder.pt", kv[0][3])
    ):
        s = sum(row["successes"] for _, _, row in runs)
        n = sum(row["trials"] for _, _, row in runs)
        failures, by_primitive = Counter(), {}
        for _, _, row in runs:
            failures.update(row["failures"])
            for t in row.get("per_trial", []):  # the primitive that failed: the one after those done
                if t["failure"] and t["failure"] not in ("segmentation", "switch"):
                    parts = len(t["true_segments"])
                    k = int(round(t["progress"] * parts)) + 1  # n + 1: all counted done, one undone by the end
                    by_primitive.setdefault(t["failure"], Counter())[str(k) if k <= parts else "end"] += 1
        lo, hi = wilson(s, n)
        target, paper = TARGETS.get((suite, embodiment)), PAPER.get(suite)
        rows.append(
            {
                "suite": suite,
                "demo_embodiment": embodiment,
                "method": method,
                "learner": learner,
                "seeds": {str(r["seed"]): [row["successes"], row["trials"]] for _, r, row in runs},
                "successes": s,
                "trials": n,
                "success_rate": s / n,
                "wilson_95": [lo, hi],
                "failures": dict(failures.most_common()),
                "failures_by_primitive": {
                    stage: dict(sorted(c.items(), key=lambda kv: (kv[0] == "end", kv[0])))
                    for stage, c in by_primitive.items()
                },
                "target": target,
                "paper": paper,
                "evaluations": [
                    {"path": p.as_posix(), "command": r["command"], "git_rev": r["git_rev"]} for p, r, _ in runs
                ],
            }
        )

    def mark(value, lo):
        return "-" if value is None else f"{value:.0%}" + (" (cleared)" if lo > value else "")

    lines = [
        "| suite | demo | method | learner | per seed | pooled [95% Wilson] | target | paper | failures |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        lo, hi = r["wilson_95"]
        seeds = ", ".join(f"seed {k}: {v[0]}/{v[1]}" for k, v in r["seeds"].items())

        def where(stage, r=r):
            c = r["failures_by_primitive"].get(stage)
            return (
                f" ({', '.join(f'p{k} {v}' if k != 'end' else f'undone at the end {v}' for k, v in c.items())})"
                if c
                else ""
            )

        fails = ", ".join(f"{k} {v}{where(k)}" for k, v in r["failures"].items()) or "none"
        lines.append(
            f"| {r['suite']} | {r['demo_embodiment']} | {METHOD_LABELS.get(r['method'], r['method'])} | `{r['learner']}` | {seeds} | "
            f"{r['success_rate']:.1%} [{lo:.1%}, {hi:.1%}] ({r['successes']}/{r['trials']}) | "
            f"{mark(r['target'], lo)} | {mark(r['paper'], lo)} | {fails} |"
        )
    note = (
        "Test tasks, 20 x 3 trials per seed. Target: the one-shot method's target for the cell; paper: the "
        "paper's composition for the suite; (cleared) where the pooled interval's lower bound lies above it. "
        "Failures: the stage, and in brackets the primitive it struck (p1 the first; undone at the end: every "
        "primitive had counted as done, and one was no longer done when the episode ended)."
    )
    print(write_result(a.out, {**script_provenance(None), "rows": rows}, "\n".join(lines), note))


if __name__ == "__main__":
    main()

"""Which of a perception's failed trials the oracle fails too: two `ohil evaluate primitives`
results on the same subtasks and placements (same suite, split and seed: the trials pair up by
task and trial), the perception's failures split into those the oracle rung (the true
positions) fails as well, those with a gross estimate (a per-episode bias over ``--gross-cm``
on any coordinate of the target or the receptacle: the wrong object or container), and the
rest (estimates near the truth: the controller's stalls on them).

    .venv/bin/python scripts/ceiling_failures.py \\
        --perception results/primitives_perception_sharp.json results/primitives_perception_sharp_seed2.json \\
        --oracle results/primitives_oracle_state_dart_held.json results/primitives_oracle_state_dart_held_seed2.json \\
        --out results/ceiling_failures_sharp.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def _trials(path: Path) -> tuple[dict, dict]:
    result = json.loads(path.read_text())
    trials = {(t["task"], t["trial"]): t for t in result["rows"]["robot"]["per_trial"]}
    return result, trials


def _gross(trial: dict, gross_cm: float) -> bool:
    seen = trial.get("perception") or {}
    return any(abs(b) > gross_cm for part in seen.values() for b in part.get("bias_cm") or [])


def pair(perception: Path, oracle: Path, gross_cm: float) -> dict:
    p, pt = _trials(perception)
    o, ot = _trials(oracle)
    for key in ("suite", "split", "seed", "tasks", "trials_per_task", "settle_steps"):
        if p[key] != o[key]:
            raise SystemExit(f"{perception} and {oracle} differ in {key} ({p[key]} / {o[key]}): not the same trials")
    failed = [k for k, t in pt.items() if not t["success"]]
    both = [k for k in failed if not ot[k]["success"]]
    gross = [k for k in failed if ot[k]["success"] and _gross(pt[k], gross_cm)]
    fine = [k for k in failed if ot[k]["success"] and k not in gross]
    return {
        "perception": str(perception),
        "oracle": str(oracle),
        "suite": p["suite"],
        "split": p["split"],
        "seed": p["seed"],
        "trials": len(pt),
        "perception_successes": len(pt) - len(failed),
        "oracle_successes": sum(t["success"] for t in ot.values()),
        "oracle_fails_too": [list(k) for k in both],
        "gross_estimate": [list(k) for k in gross],
        "near_estimate": [list(k) for k in fine],
        "near_estimate_failures": sorted(pt[k]["failure"] for k in fine),
        "oracle_only_failures": [list(k) for k, t in ot.items() if not t["success"] and pt[k]["success"]],
    }


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--perception", nargs="+", type=Path, required=True)
    ap.add_argument("--oracle", nargs="+", type=Path, required=True)
    ap.add_argument("--gross-cm", type=float, default=3.0)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    if len(a.perception) != len(a.oracle):
        raise SystemExit("give one --oracle result per --perception result, in the same order")
    rows = [pair(p, o, a.gross_cm) for p, o in zip(a.perception, a.oracle, strict=True)]
    lines = [
        "| perception row | suite | split, seed | perception / oracle successes | failed, the oracle too | "
        f"failed, a bias over {a.gross_cm:g} cm | failed, estimates near (failure kinds) | the oracle alone failed |",
        "| --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        near = ", ".join(r["near_estimate_failures"]) or "-"
        lines.append(
            f"| {Path(r['perception']).name} | {r['suite']} | {r['split']}, {r['seed']} | "
            f"{r['perception_successes']} / {r['oracle_successes']} of {r['trials']} | {len(r['oracle_fails_too'])} | "
            f"{len(r['gross_estimate'])} | {len(r['near_estimate'])} ({near}) | {len(r['oracle_only_failures'])} |"
        )
    oracles = sorted({Path(json.loads(Path(o).read_text())["checkpoint"]).name for o in a.oracle})
    note = (
        "Each perception trial is paired with the oracle's trial on the same subtask and placement "
        f"({', '.join(f'`{o}`' for o in oracles)}, the true positions; the perception body's controllers "
        "were trained from it). A bias is the per-episode mean error of the target's estimate (the "
        "frames before the first grasp) or the receptacle's (the carry and release)."
    )
    result = {**script_provenance(None, None), "gross_cm": a.gross_cm, "pairs": rows}
    print(write_result(Path(a.out), result, "\n".join(lines) + "\n", note))


if __name__ == "__main__":
    main()

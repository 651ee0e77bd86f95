"""Which texture families the failed trials' targets come from: every trial of some
`ohil evaluate primitives` results (pick & place), its subtask rebuilt from the evaluation's
seed (no rollout), counted by the target's texture family and by whether that family is
held out whole from training (test) or carved from it (validation).

    .venv/bin/python scripts/failures_by_family.py results/primitives_perception_validation.json \
        results/primitives_perception.json results/primitives_perception_seed2.json \
        --out results/failures_by_family.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ohil import sim
from ohil.evaluate.primitives import EVAL_STREAM
from ohil.provenance import script_provenance, write_result
from ohil.seeds import derive_seed
from ohil.sim.textures import SPLIT_FILE, family_of


def family_rows(path: Path) -> dict:
    result = json.loads(path.read_text())
    if result["suite"] != "pick-place":
        raise SystemExit(f"{path}: a pick-place evaluation is needed, got {result['suite']}")
    split, seed = result["split"], result["seed"]
    spec_file = json.loads(SPLIT_FILE.read_text())
    names = spec_file["families"]
    whole = set(spec_file["held_out_families" if split == "test" else "validation_families"])
    by_family: dict[str, list[int]] = {}
    for t in result["rows"]["robot"]["per_trial"]:
        spec = sim.ENVS["pick-place"](np.random.default_rng(derive_seed(seed, EVAL_STREAM, t["task"])), split)
        family = names[family_of(spec.objects[spec.primitives[0].obj].texture)]
        counts = by_family.setdefault(family, [0, 0])
        counts[0] += 1
        counts[1] += not t["success"]
    whole_fams = {f: c for f, c in by_family.items() if f in whole}
    rest = [c for f, c in by_family.items() if f not in whole]
    return {
        "source": str(path),
        "split": split,
        "seed": seed,
        "checkpoint": result["checkpoint"],
        "by_family": by_family,
        "whole_families": {"trials": sum(c[0] for c in whole_fams.values()), "failed": sum(c[1] for c in whole_fams.values())},
        "other_families": {"trials": sum(c[0] for c in rest), "failed": sum(c[1] for c in rest)},
    }  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("results", nargs="+", type=Path)
    ap.add_argument("--out", required=True)
    a = ap.parse_args()
    rows = [family_rows(p) for p in a.results]
    lines = [
        "| evaluation | checkpoint | split, seed | targets of a family held out whole: failed / trials | "
        "of the other families | families whose targets failed (failed / trials) |",
        "| --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        worst = sorted(((c[1], c[0], f) for f, c in r["by_family"].items() if c[1]), reverse=True)
        w, o = r["whole_families"], r["other_families"]
        lines.append(
            f"| {Path(r['source']).name} | {Path(r['checkpoint']).name} | {r['split']}, {r['seed']} | "
            f"{w['failed']} / {w['trials']} | {o['failed']} / {o['trials']} | "
            + ", ".join(f"{f} {k}/{n}" for k, n, f in worst)
            + " |"
        )
    result = {**script_provenance(None, None), "evaluations": rows}
    note = (
        "The families held out whole are test's (quadrants, speckle, checker-dots) on test rows and "
        "validation's (stripes-vertical, stripes-antidiagonal, crosses) on validation rows."
    )
    print(write_result(Path(a.out), result, "\n".join(lines) + "\n", note))


if __name__ == "__main__":
    main()

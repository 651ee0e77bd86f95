"""Rows of a replaced checkpoint, read back from the revision that committed them.

    .venv/bin/python scripts/superseded_rows.py --rev 9d20222 --label perception_first_look.pt \
        --out results/superseded_perception_first_look.json results/primitives_perception.json \
        results/primitives_perception_seed2.json results/primitives_perception_push.json \
        results/primitives_perception_push_seed2.json results/primitives_perception_validation.json

When a checkpoint is replaced, its evaluations are overwritten by its successor's; every run
at a reporting seed stays listed all the same. This reads each named evaluation as ``--rev``
holds it (``git show``), and writes their table (``OUT`` with ``.md``: the primitives table,
labelled ``--label``) and, in ``OUT``, each one's revision, command and robot-demo row.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def main() -> None:
    from ohil.evaluate.primitives import markdown_table
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", required=True, help="the commit that holds the evaluations")
    ap.add_argument("--label", required=True, help="the replaced checkpoint's name in the table")
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("paths", nargs="+", help="evaluation JSONs, as paths in the repository")
    a = ap.parse_args()
    loaded = []
    for path in a.paths:
        shown = subprocess.run(["git", "show", f"{a.rev}:{path}"], cwd=ROOT, capture_output=True, text=True)
        if shown.returncode:
            sys.exit(f"{path} at {a.rev}: {shown.stderr.strip()}")
        loaded.append(json.loads(shown.stdout))
    table = markdown_table(loaded, labels=[f"{a.label} ({r['git_rev'][:7]})" for r in loaded])
    origin = script_provenance(None)
    rows = [
        {"path": p, "read_at": a.rev, "command": r["command"], "evaluation_git_rev": r["git_rev"],
         "seed": r["seed"], "suite": r["suite"], "split": r["split"], "robot": r["rows"]["robot"]}
        for p, r in zip(a.paths, loaded, strict=True)
    ]  # fmt: skip
    for row in rows:
        row["robot"] = {k: v for k, v in row["robot"].items() if k != "per_trial"}
    print(write_result(a.out, {**origin, "label": a.label, "evaluations": rows}, table, verb="Read back"))


if __name__ == "__main__":
    main()

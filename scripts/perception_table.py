"""What the perception sees, per coordinate, from the closed-loop evaluation episodes of
`ohil evaluate primitives` (each trial records its errors against the simulator's truth).

    .venv/bin/python scripts/perception_table.py results/primitives_perception_validation.json \
        results/primitives_perception.json results/primitives_perception_seed2.json \
        --out results/perception_table.json

For each input (its split and seed named in the row): the target's errors on the frames before
the first gripper close, the receptacle's on the frames after it (carry and release), the
goal's on pushes; per coordinate the median absolute error and the median and 90th percentile
of the per-episode |bias| (the mean signed error of an episode), in cm. Test rows are pooled
over their seeds in a last row. Writes the JSON and a Markdown table beside it.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

COORDS = {"object": "xyz", "receptacle": "xy", "goal": "xy"}


def episodes(result: dict) -> list[dict]:
    return [t["perception"] for t in result["rows"]["robot"]["per_trial"] if "perception" in t]


def summarise(eps: list[dict]) -> dict:
    out = {}
    for part, coords in COORDS.items():
        rows = [e[part] for e in eps if part in e]
        if not rows:
            continue
        med = np.array([r["median_abs_cm"] for r in rows])
        bias = np.abs(np.array([r["bias_cm"] for r in rows]))
        out[part] = {"episodes": len(rows)}
        for d, c in enumerate(coords):
            out[part][c] = {
                "median_abs_cm": round(float(np.median(med[:, d])), 3),
                "bias_median_cm": round(float(np.median(bias[:, d])), 3),
                "bias_p90_cm": round(float(np.percentile(bias[:, d], 90)), 3),
            }
    return out


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("results", nargs="+", type=Path, help="`ohil evaluate primitives` JSONs of a perception learner")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    rows, pooled = [], {}
    for path in a.results:
        r = json.loads(path.read_text())
        eps = episodes(r)
        if not eps:
            raise SystemExit(f"{path}: no perception errors recorded (not a perception learner's evaluation?)")
        rows.append({"file": path.as_posix(), "suite": r["suite"], "split": r["split"], "seed": r["seed"],
                     "summary": summarise(eps)})  # fmt: skip
        if r["split"] == "test":
            pooled.setdefault(r["suite"], []).extend(eps)
    for suite, eps in pooled.items():
        rows.append({"file": "pooled test rows", "suite": suite, "split": "test", "seed": "pooled",
                     "summary": summarise(eps)})  # fmt: skip
    head = "| suite | split | seed | part | episodes |"
    cols = []
    for c in "xyz":
        cols += [f"{c} median", f"{c} bias median", f"{c} bias p90"]
    lines = [head + " " + " | ".join(cols) + " |", "|" + " --- |" * (5 + len(cols))]
    for row in rows:
        for part, s in row["summary"].items():
            cells = []
            for c in "xyz":
                v = s.get(c)
                cells += (
                    [f"{v['median_abs_cm']:.2f}", f"{v['bias_median_cm']:.2f}", f"{v['bias_p90_cm']:.2f}"]
                    if v
                    else ["-"] * 3
                )
            lines.append(
                f"| {row['suite']} | {row['split']} | {row['seed']} | {part} | {s['episodes']} | "
                + " | ".join(cells)
                + " |"
            )
    note = (
        "Errors in cm, from the closed-loop episodes (target: frames before the first gripper close; "
        "receptacle: the frames after it, or every frame of a push; goal: pushes)."
    )
    print(write_result(a.out, {**script_provenance(None), "rows": rows}, "\n".join(lines), note))


if __name__ == "__main__":
    main()

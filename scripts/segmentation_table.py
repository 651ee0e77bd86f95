"""Segmentation evaluations side by side, one table: each suite's right count share and mean
boundary error per (evaluation, demonstration, method).

    .venv/bin/python scripts/segmentation_table.py --out results/segmentation_resized.json \
        "64x64 renders=results/segmentation.json" \
        "128x128 renders, area-resized=results/segmentation_128.json"

Each argument is ``LABEL=PATH``, PATH the JSON of ``ohil evaluate segmentation``. With the same
phase predictors and the same tasks rendered at two sizes, the table says whether rendering
once at a policy's size and resizing for the phase predictors changes the segmentation.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

METHODS = {
    "learned": "phase predictor (calibrated)",
    "learned_eps_0.03": "phase predictor, eps 0.03",
    "time_only_baseline": "time only",
    "uvd_baseline": "UVD-style",
}


def _setting(row: dict) -> str:
    return ", ".join(f"{k} {v:g}" for k, v in row.items() if k in ("eps", "min_tail", "smooth", "min_interval"))


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("evaluations", nargs="+", help="LABEL=PATH of `ohil evaluate segmentation` JSONs")
    a = ap.parse_args()
    loaded = []
    for arg in a.evaluations:
        label, sep, path = arg.partition("=")
        if not sep:
            sys.exit(f"{arg!r}: pass LABEL=PATH")
        try:
            r = json.loads(Path(path).read_text())
        except (OSError, json.JSONDecodeError) as err:
            sys.exit(f"{path}: not a readable segmentation result ({err})")
        if "embodiments" not in r:
            sys.exit(f"{path}: not the JSON of `ohil evaluate segmentation` (no `embodiments`)")
        loaded.append((label, path, r))
    suites = list(next(iter(loaded[0][2]["embodiments"].values()))["suites"])
    rows = []
    for embodiment in ("demonstrator", "robot"):
        for method in METHODS:
            for label, path, r in loaded:
                e = r["embodiments"].get(embodiment)
                if e is None or any(s not in e["suites"] for s in suites):
                    sys.exit(f"{path}: no {embodiment} rows for every suite of {loaded[0][1]} ({suites})")
                cells = {s: e["suites"][s][method] for s in suites}
                rows.append(
                    {
                        "evaluation": label,
                        "path": path,
                        "command": r["command"],
                        "git_rev": r["git_rev"],
                        "demo_embodiment": embodiment,
                        "method": method,
                        "setting": _setting(next(iter(cells.values()))),
                        "suites": {
                            s: {k: c[k] for k in ("right_count_share", "mean_boundary_error_frames")}
                            for s, c in cells.items()
                        },
                        "mean_over_suites": e["mean_over_suites"][method],
                    }
                )

    def cell(c: dict) -> str:
        err = c["mean_boundary_error_frames"]
        return f"{c['right_count_share']:.0%} ({'-' if err is None else f'{err:.2f}'})"

    lines = [
        "| demonstration | method | videos | " + " | ".join(suites) + " | mean over suites |",
        "| --- | --- | --- | " + " | ".join("---" for _ in suites) + " | --- |",
    ]
    for r in rows:
        lines.append(
            f"| {r['demo_embodiment']} | {METHODS[r['method']]} ({r['setting']}) | {r['evaluation']} | "
            + " | ".join(cell(r["suites"][s]) for s in suites)
            + f" | {cell(r['mean_over_suites'])} |"
        )
    note = (
        "Right count share over each suite's held-out videos; in brackets the mean boundary error in frames on "
        "those. The same phase predictors and tasks in every evaluation; the baselines' settings and the "
        "calibrated eps are each evaluation's own choice on its validation videos (or the checkpoint's). "
        "Evaluations: " + "; ".join(f"{label}: `{path}` (`{r['command']}`)" for label, path, r in loaded) + "."
    )
    print(write_result(a.out, {**script_provenance(None), "rows": rows}, "\n".join(lines), note))


if __name__ == "__main__":
    main()

"""The phase predictors' pilots in one table: results/phase_pilots.json.

Each pilot is a calibrated phase-predictor run (``runs/.../calibration.json``: the eps
and min tail chosen on the validation videos, and the whole grid) and its
``metrics.jsonl``. Validation videos only: no held-out video was read to choose anything.

Usage: ``python scripts/phase_pilots.py --out results/phase_pilots.json``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ohil.config import save_json
from ohil.provenance import provenance

PILOTS = [
    ("h2500_demonstrator", "demonstrator", "2,500 head steps (the first default)"),
    ("h5000_demonstrator", "demonstrator", "5,000 head steps, same body and cache"),
    ("h2500_robot", "robot", "2,500 head steps (the first default)"),
    ("h5000_robot", "robot", "5,000 head steps, same body and cache"),
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=Path("results/phase_pilots.json"))
    parser.add_argument("--runs", type=Path, default=Path("runs/dev_phase"))
    args = parser.parse_args()
    rows = []
    for name, embodiment, what in PILOTS:
        run = args.runs / name
        chosen = json.loads((run / "calibration.json").read_text())
        last = json.loads((run / "metrics.jsonl").read_text().splitlines()[-1])
        rows.append(
            {
                "run": str(run),
                "embodiment": embodiment,
                "what": what,
                "steps": last["step"],
                "val_end_error_frames": last["val_end_error_frames"],
                "val_phase_mse": last.get("val_phase_mse"),
                "validation_videos": chosen["videos"],
                "chosen": {"eps": chosen["eps"], "min_tail": chosen["min_tail"]},
                "validation_right_count_share": chosen["right_count_share"],
                "validation_mean_boundary_error_frames": chosen["mean_boundary_error_frames"],
            }
        )
    command = f"python scripts/phase_pilots.py --out {args.out}"
    save_json(args.out, {**provenance(0, "default", command), "pilots": rows})
    for r in rows:
        print(
            f"{r['embodiment']:12s} {r['what']:40s} right count {r['validation_right_count_share']:.0%}, "
            f"error {r['validation_mean_boundary_error_frames']:.2f} frames (eps {r['chosen']['eps']})"
        )


if __name__ == "__main__":
    main()

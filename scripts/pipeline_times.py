"""Every recorded stage time of the default preset's scripts, summed: data, training, evaluation.

    .venv/bin/python scripts/pipeline_times.py --out results/pipeline.json results/*_times.json

Each argument is a ``*_times.json`` that a script's ``timed`` stages wrote (``scripts/timed.sh``).
A stage named ``data_*`` or ``*scenes_*`` is data generation, ``train_*`` or ``pilot_*`` training
(as is every stage of a ``*_one_run*_times.json``, which times training parts only), and any other
an evaluation. Training stages that ran before their script timed them (their times are in
``checkpoints/README.md`` only) are listed under ``not_timed``, so that a sum is never read as
the whole when it is not.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

CHECKPOINT_STAGES = {
    "oracle_state_dart.pt": ("ladder_times.json", "train_oracle_state_dart"),
    "perception_first_look.pt": ("perception_times.json", "train_perception"),
    "perception_refine.pt": ("perception_times.json", "train_perception_refine"),
    "perception.pt": ("perception_times.json", "train_perception_goal"),
    "phase_robot.pt": ("segmentation_times.json", "train_phase_robot"),
    "phase_demonstrator.pt": ("segmentation_times.json", "train_phase_demonstrator"),
    "one_shot_encoder.pt": ("one_shot_times.json", "train_encoder"),
}
"""The checkpoints the tables rely on and the stage (times file, name) that trains each."""


def kind(stage: str, times: str = "") -> str:
    """A stage's kind from its name (and the name of the times file that holds it)."""
    if stage.startswith("data") or "scenes_" in stage:
        return "data"
    if stage.startswith(("train", "pilot")) or "_one_run" in times:
        return "training"
    return "evaluation"


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("times", nargs="+", type=Path)
    a = ap.parse_args()
    stages, sums = [], {"data": 0, "training": 0, "evaluation": 0}
    seen = set()
    for path in a.times:
        if not path.exists():
            continue  # a part not run yet
        record = json.loads(path.read_text())
        for name, s in record["stages"].items():
            k = kind(name, path.name)
            stages.append({"times": path.name, "stage": name, "kind": k, **s})
            sums[k] += s["seconds"]
            seen.add((path.name, name))
    not_timed = [
        {"checkpoint": f"checkpoints/{ck}", "stage": name, "times": times}
        for ck, (times, name) in CHECKPOINT_STAGES.items()
        if (times, name) not in seen
    ]
    result = {
        **script_provenance(None),
        "seconds": sums,
        "hours": {k: round(v / 3600, 2) for k, v in sums.items()},
        "not_timed": not_timed,
        "stages": stages,
    }
    lines = ["| kind | recorded seconds | hours |", "| --- | --- | --- |"]
    lines += [f"| {k} | {v} | {v / 3600:.2f} |" for k, v in sums.items()]
    if not_timed:
        lines.append("")
        lines.append(
            "Not in these sums (trained before their script timed them; `checkpoints/README.md` gives their times): "
            + ", ".join(f"`{t['checkpoint']}`" for t in not_timed)
            + "."
        )
    note = "Sums of the stage times the default preset's scripts recorded (`scripts/paper_tables.sh`)."
    print(write_result(a.out, result, "\n".join(lines), note))


if __name__ == "__main__":
    main()

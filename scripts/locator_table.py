"""The locators' validation history, read from the checkpoints that carry them.

    .venv/bin/python scripts/locator_table.py checkpoints/perception_locator.pt checkpoints/perception_target.pt \
        checkpoints/perception_pushed.pt --out results/locator_validation.json

Each ``ohil train locator`` run validates on fresh validation-texture scenes (first frames; a push
locator's, frames from within pushes, ``ohil generate scenes --layout pushes``): the
median error of the body's own estimate of the point (``before``) and of the located point
(``after``, with its 90th percentile), in cm. A checkpoint keeps the history of the run that made
it (up to its step); this writes those rows, with the command and revision that trained each.
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    import torch

    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("checkpoints", nargs="+", type=Path, help="bodies with a locator (`ohil train locator`)")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    runs = []
    lines = [
        "| checkpoint | point | step | x before | x after | x after p90 | y before | y after | y after p90 | near |",
        "|" + " --- |" * 10,
    ]
    for path in a.checkpoints:
        ckpt = torch.load(path, map_location="cpu", weights_only=False)
        task = ckpt["config"]["task"]
        # a body trained from another keeps its locators' configs; the history is the last run's
        trained = next((task[k] for k in ("push_locator", "target_locator", "locator") if task.get(k)), None)
        if trained is None:
            raise SystemExit(f"{path}: no locator was trained into this checkpoint (`ohil train locator`)")
        point = trained["locator"].get("point", "receptacle")  # runs before `--point` found receptacles
        history = [h for h in ckpt["history"] if "val_y_after_cm" in h]
        runs.append({"checkpoint": path.as_posix(), "point": point, "trained_by": ckpt["config"]["provenance"],
                     "step": ckpt["step"], "scene_counts": trained["scene_counts"], "history": history})  # fmt: skip
        for h in history:
            mark = "**" if h["step"] == ckpt["step"] else ""
            lines.append(
                f"| {path.name} | {point} | {mark}{h['step']}{mark} | {h['val_x_before_cm']:.2f} | "
                f"{h['val_x_after_cm']:.2f} | {h['val_x_after_p90_cm']:.2f} | {h['val_y_before_cm']:.2f} | "
                f"{h['val_y_after_cm']:.2f} | {h['val_y_after_p90_cm']:.2f} | {h['val_near']:.3f} |"
            )
    note = (
        "Median errors in cm on the validation scenes' frames (first frames; pushed: frames from within pushes; "
        "x across, y depth), from the body's own "
        "estimate (before) and located (after); near: the share of scenes whose estimate was within 8 pixels "
        "(the others' errors are left out); bold: the step each checkpoint keeps."
    )
    print(write_result(a.out, {**script_provenance(None), "runs": runs}, "\n".join(lines), note))


if __name__ == "__main__":
    main()

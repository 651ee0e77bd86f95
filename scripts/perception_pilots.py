"""The perception's 8-minute pilots in one table (validation textures, development seed 1).

    .venv/bin/python scripts/perception_pilots.py --runs runs --out results/perception_pilots.json

Reads each pilot's run folder (``RUNS/pilot_perc_X``: its config and last validation metrics)
and its closed-loop evaluation (``RUNS/pilot_perc_X_val.json``: ``ohil evaluate primitives
--split validation --seed 1``, 10 x 2 for the first pilots, 20 x 3 later); a pilot that changed
only how a checkpoint is evaluated (``--track``) is an evaluation alone
(``RUNS/pilot_perc_X_val.json`` with no run folder). It writes one row per pilot with what
it changed, its steps, the validation-frame median errors, the closed-loop success and the
per-episode target and receptacle bias. Each row keeps the revision its evaluation recorded
(the pilots ran while the code was being written); rows already in ``--out`` whose run folders
are gone (an earlier session's pilots) are kept as they were.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("runs"))
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    # Pilots whose run folders are gone (an earlier session's) keep their rows from --out.
    found = {run.name for run in a.runs.glob("pilot_perc_*") if run.is_dir()}
    evaluated = {p.name[: -len("_val.json")] for p in a.runs.glob("pilot_perc_*_val.json")}
    alone = {name for name in evaluated if not name.endswith("_push")} - found
    old = json.loads(a.out.read_text())["rows"] if a.out.exists() else []
    rows = [r for r in old if r["pilot"] not in found | alone]
    for name in sorted(alone):
        ev = json.loads((a.runs / f"{name}_val.json").read_text())
        changed = [f"evaluated {Path(ev['checkpoint']).name} as it is"]
        if ev.get("track_sd"):
            changed.append(f"tracking (--track {ev['track_sd']:g})")
        rows.append({"pilot": name, "changed": ", ".join(changed), **_closed_loop(ev)})
    for run in sorted((a.runs / name for name in found), key=lambda r: (len(r.name), r.name)):
        config = json.loads((run / "config.json").read_text())
        summary = json.loads((run / "summary.json").read_text())
        ev_path = run.with_name(run.name + "_val.json")
        ev = json.loads(ev_path.read_text()) if ev_path.exists() else None
        opts, bc = config["task"]["options"], config["task"]["bc"]
        changed = [f"lr {bc.get('lr_schedule', 'constant')}"]
        if opts.get("colour_augment"):
            changed.append("colour augmentation")
        if opts.get("window"):
            changed.append(f"local soft-argmax (window {opts['window']})")
        if opts.get("refine"):
            changed.append(f"second look (crop +-{opts['refine']} px)")
        if opts.get("point_weight"):
            changed.append(f"second look's point loss (weight {opts['point_weight']:g})")
        if not opts.get("correction_keypoints", True):
            changed.append("no trunk keypoints in the correction")
        if not opts.get("refine_coords", True):
            changed.append("no coordinates in the second look")
        if opts.get("film"):
            changed.append("FiLM in the trunk")
        if opts.get("relabel"):
            changed.append(f"relabelled targets (share {opts['relabel']:g})")
        if opts.get("refine_jitter", 1.0) != 1.0:
            changed.append(f"crop jitter {opts['refine_jitter']:g} px")
        if opts.get("position_loss", "mse") != "mse":
            changed.append(f"{opts['position_loss']} position loss")
        if opts.get("controller_mode") == "errors":
            changed.append(
                f"perception frozen, controller trained on the truth plus the perception's errors on "
                f"{Path(opts['error_data']).name}"
            )
        elif opts.get("controller_mode") not in (None, "frozen"):
            changed.append(
                f"controller trained on {opts['controller_mode']} from {opts.get('controller_start', 0.5):g}"
            )
        if opts.get("trunk_size"):
            size = config["task"]["model"]["perception"]["image_size"][0]
            changed.append(f"{size}x{size} frames, first look at {opts['trunk_size']}, second look on the frames")
        if Path(config["task"]["data"]).name != "default_train_dart.h5":
            changed.append(f"data {Path(config['task']['data']).name}")
        clock = config["task"]["model"]["controller"].get("clock", 0)
        if opts.get("init") and opts.get("controller"):
            changed.append(
                f"perception from {Path(opts['init']).name}, controller from {Path(opts['controller']).name}"
            )
        elif opts.get("init"):
            changed.append(f"started from {_checkpoint_name(opts['init'])}")
        if clock:
            changed.append(f"controller reads its grip clock (cap {clock})")
        chunk = config["task"]["model"]["controller"].get("chunk", 1)
        if chunk > 1:
            changed.append(f"controller predicts chunks of {chunk} actions")
        last = summary["last"]
        row = {
            "pilot": run.name,
            "changed": ", ".join(changed),
            "steps": summary["steps"],
            "seconds": round(summary["seconds"]),
            "val_frames_target_median_cm": [round(last[f"val_object_{c}_median_cm"], 2) for c in "xyz"],
            "val_frames_receptacle_median_cm": [round(last[f"val_receptacle_{c}_median_cm"], 2) for c in "xy"],
        }
        if ev is not None:
            row.update(_closed_loop(ev))
        push_path = run.with_name(run.name + "_push_val.json")
        if push_path.exists():
            push = json.loads(push_path.read_text())
            row["push_closed_loop"] = [push["rows"]["robot"]["successes"], push["rows"]["robot"]["trials"]]
        rows.append(row)
    result = {**script_provenance(1), "split": "validation", "rows": rows}
    lines = [
        "| pilot | changed | steps (s) | val frames: target x/y/z median cm | receptacle x/y | closed loop "
        "(validation, tasks x trials) | target per-episode bias x/y/z median (p90) cm | receptacle bias x/y | "
        "push, closed loop (validation) |",
        "|" + " --- |" * 9,
    ]
    for r in rows:
        t, rec, steps = "-", "-", "-"
        if "val_frames_target_median_cm" in r:
            t = "/".join(f"{v:.2f}" for v in r["val_frames_target_median_cm"])
            rec = "/".join(f"{v:.2f}" for v in r["val_frames_receptacle_median_cm"])
            steps = f"{r['steps']} ({r['seconds']})"
        cl, bias, rbias, push = "-", "-", "-", "-"
        if "push_closed_loop" in r:
            push = "/".join(str(v) for v in r["push_closed_loop"])
        if "closed_loop_trials" in r:
            n, k = r.get("closed_loop_tasks_x_trials", (10, 2))  # the first pilots were scored on 10 x 2
            cl = f"{r['closed_loop_successes']}/{r['closed_loop_trials']} ({n} x {k})"
        if "target_bias_median_cm" in r:
            bias = _bias(r["target_bias_median_cm"], r["target_bias_p90_cm"])
        if "receptacle_bias_median_cm" in r:
            rbias = _bias(r["receptacle_bias_median_cm"], r["receptacle_bias_p90_cm"])
        lines.append(f"| {r['pilot']} | {r['changed']} | {steps} | {t} | {rec} | {cl} | {bias} | {rbias} | {push} |")
    print(write_result(a.out, result, "\n".join(lines)))


def _checkpoint_name(path: str) -> str:
    """A checkpoint's file name, with its run folder's for a run's ``best.pt`` or ``last.pt``."""
    p = Path(path)
    return f"{p.parent.name}/{p.name}" if p.name in ("best.pt", "last.pt") else p.name


def _closed_loop(ev: dict) -> dict:
    """A closed-loop evaluation's robot-demo row, as the table's columns read it."""
    robot = ev["rows"]["robot"]
    p, rec = robot["perception"]["object"], robot["perception"]["receptacle"]
    return {
        "closed_loop_successes": robot["successes"],
        "closed_loop_trials": robot["trials"],
        "closed_loop_tasks_x_trials": [ev["tasks"], ev["trials_per_task"]],
        "receptacle_bias_median_cm": [rec[c]["bias_median_cm"] for c in "xy"],
        "receptacle_bias_p90_cm": [rec[c]["bias_p90_cm"] for c in "xy"],
        "closed_loop_failures": robot["failures"],
        "target_bias_median_cm": [p[c]["bias_median_cm"] for c in "xyz"],
        "target_bias_p90_cm": [p[c]["bias_p90_cm"] for c in "xyz"],
        "evaluation_git_rev": ev.get("git_rev"),
    }


def _bias(median: list[float], p90: list[float]) -> str:
    return " / ".join(f"{m:.2f} ({p:.2f})" for m, p in zip(median, p90, strict=True))


if __name__ == "__main__":
    main()

"""The one-shot learners' pilots in one table (validation textures, development seed 1).

    .venv/bin/python scripts/one_shot_pilots.py --runs runs --out results/one_shot_pilots.json

Reads each pilot's run folder (``RUNS/pilot_one_shot_*``, from ``ohil train encoder``: its
config and its last validation metrics on the validation pairs) and its closed-loop
evaluations (``RUNS/<pilot>_pick-place_val.json`` and ``_push_val.json``: ``ohil evaluate
primitives --split validation --seed 1 --tasks 10 --trials 2``), and writes one row per pilot
and way of adapting: evaluations named ``<pilot>_<suite>_val_refineN.json`` ran the same
weights adapting with N refinement steps, and make a row of their own:
what it set, its steps and time, the context's error against the descriptor, the perception's
loss and median errors with the encoded context, and the success of every adaptation source
with its failure stages. Rows already in ``--out`` whose run folders are gone (an earlier
session's pilots) are kept as they were.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

SOURCES = ("demonstrator", "robot", "none")


def _changed(options: dict, bc: dict) -> str:
    out = [f"{options.get('learner', 'encoder')} ({options.get('pool', 'attention')})"]
    if options.get("colour_maps"):
        out.append(f"{options['colour_maps']} colour maps")
    if options.get("look_weight"):
        out.append(f"look weight {options['look_weight']:g}")
    out.append(f"perception weight {options.get('perception_weight', 1.0):g}")
    if options.get("permute_colours"):
        out.append("RGB permuted")
    out.append(f"descriptor weight {options.get('descriptor_weight', 1.0):g}")
    out.append(f"lr {bc['lr']:g} {bc.get('lr_schedule', 'constant')}")
    if options.get("body_lr_scale"):
        out.append(f"the body's perception learns too (lr x {options['body_lr_scale']:g})")
    if options.get("init"):
        out.append(f"from {Path(options['init']).name}")
    return ", ".join(out)


def _body(source: dict | None) -> str:
    """Which body the pilot ran on: the file, its training step and, where its checkpoint records
    it, the revision that trained it. Bodies from before checkpoints recorded their revision are
    named by step: stage 2 of the perception stopped at 1,600, the first stage 3 (the goal map
    for every push) at 1,500; both were `checkpoints/perception.pt` in their day."""
    if not source:
        return ""
    made = source.get("git_rev")
    stage = f"trained at {made[:7]}" if made else {1600: "stage 2", 1500: "stage 3"}.get(source.get("step"))
    return f", body {Path(source['path']).name} step {source.get('step')}" + (f" ({stage})" if stage else "")


def _variants(run: Path) -> list[str]:
    """The ways a pilot's weights were evaluated: ``""`` (as trained) and each ``_refineN``."""
    found = {
        p.name[len(f"{run.name}_{suite}_val") : -len(".json")]
        for suite in ("pick-place", "push")
        for p in run.parent.glob(f"{run.name}_{suite}_val*.json")
    }
    return sorted(found | {""})


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--runs", type=Path, default=Path("runs"))
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    runs = sorted(p for p in a.runs.glob("pilot_one_shot_*") if p.is_dir() and (p / "summary.json").exists())
    old = json.loads(a.out.read_text())["rows"] if a.out.exists() else []
    rows = [r for r in old if r["pilot"] not in {p.name + v for p in runs for v in _variants(p)}]
    for run, variant in [(r, v) for r in runs for v in _variants(r)]:
        config = json.loads((run / "config.json").read_text())["task"]
        summary = json.loads((run / "summary.json").read_text())
        last = summary["last"]
        refine = f", adapted with {variant[len('_refine') :]} refinement steps" if variant else ""
        row = {
            "pilot": run.name + variant,
            "changed": _changed(config["options"], config["bc"]) + _body(config.get("body_source")) + refine,
            "steps": summary["steps"],
            "seconds": round(summary["seconds"]),
            "val_descriptor_mse": round(last["val_descriptor_mse"], 4),
            "val_perception_loss": round(last["val_perception_loss"], 3),
            "val_target_median_cm": [round(last[f"val_object_{c}_median_cm"], 2) for c in "xyz"],
            "val_receptacle_median_cm": [round(last[f"val_receptacle_{c}_median_cm"], 2) for c in "xy"],
            "closed_loop": {},
        }
        for suite in ("pick-place", "push"):
            path = run.with_name(f"{run.name}_{suite}_val{variant}.json")
            if not path.exists():
                continue
            ev = json.loads(path.read_text())
            row["closed_loop"][suite] = {
                "tasks_x_trials": [ev["tasks"], ev["trials_per_task"]],
                "evaluation_git_rev": ev.get("git_rev"),
                **{
                    s: {k: ev["rows"][s][k] for k in ("successes", "trials", "failures")}
                    for s in SOURCES
                    if "successes" in ev["rows"].get(s, {})
                },
            }
        rows.append(row)
    result = {**script_provenance(1), "split": "validation", "rows": rows}
    lines = [
        "| pilot | set | steps (s) | descriptor MSE | perception loss | target x/y/z median cm | receptacle x/y "
        "| pick & place: video / robot / none | push: video / robot / none | pick & place failures (robot demo) |",
        "|" + " --- |" * 10,
    ]
    for r in rows:
        cells = []
        for suite in ("pick-place", "push"):
            cl = r["closed_loop"].get(suite)
            cells.append(
                " / ".join(f"{cl[s]['successes']}/{cl[s]['trials']}" if s in cl else "-" for s in SOURCES)
                if cl
                else "-"
            )
        pp = r["closed_loop"].get("pick-place", {}).get("robot")
        fails = ", ".join(f"{k} {v}" for k, v in pp["failures"].items()) if pp else "-"
        lines.append(
            f"| {r['pilot']} | {r['changed']} | {r['steps']} ({r['seconds']}) | {r['val_descriptor_mse']:.4f} "
            f"| {r['val_perception_loss']:.2f} | {'/'.join(f'{v:.2f}' for v in r['val_target_median_cm'])} "
            f"| {'/'.join(f'{v:.2f}' for v in r['val_receptacle_median_cm'])} | {cells[0]} | {cells[1]} | {fails} |"
        )
    print(write_result(a.out, result, "\n".join(lines)))


if __name__ == "__main__":
    main()

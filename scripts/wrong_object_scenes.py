"""What the scenes of wrong-object trials have in common: the first pick of every trial of
the order-fulfillment cells of a compound evaluation, its placement rebuilt from the trial's
seed (no rollout), split by whether the trial went for the wrong object at that pick.

Per trial it measures, for the first primitive's target: the distance on the table to the
nearest other object, the same in the 64x64 image (pixels), and the colour distance (the
descriptor's colour mean and std) to the most alike other object. Scoring only: what the
robot sees is not changed.

    .venv/bin/python scripts/wrong_object_scenes.py results/compound_told results/compound_one_shot \
        --out results/wrong_object_scenes.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from ohil import sim
from ohil.config import atomic_write_text, save_json
from ohil.data import store
from ohil.evaluate.compound import TRIAL_STREAM
from ohil.learners.conditioned import colour_stats
from ohil.provenance import script_provenance
from ohil.seeds import derive_seed
from ohil.sim.camera import camera_model

BINS = ((0.0, 0.06), (0.06, 0.09), (0.09, 0.12), (0.12, 1.0))
"""Table distance (m) from the target to its nearest other object, for the rates table."""
COLOUR_BINS = ((0.0, 0.2), (0.2, 0.3), (0.3, 0.4), (0.4, 10.0))
"""Colour distance from the target to the most alike other object, for the rates table."""


def first_pick_scenes(results_dir: Path) -> list[dict]:
    """Every trial of one evaluation: the first pick's scene measures and whether it failed there."""
    result = json.loads((results_dir / "results.json").read_text())
    (method, row), *_ = result["methods"].items()
    tasks = list(dict.fromkeys(t["task"] for t in row["per_trial"]))
    n = int(result["suite"][-1]) + 1
    env = sim.make(result["suite"], texture_split=result["split"])
    cam = camera_model(env.config.camera)
    out = []
    with store.open_store(Path(result["data"]), kind="compound") as f:
        for t in row["per_trial"]:
            spec = store.task_from_json(f["data"][t["task"]].attrs["task"])
            env.reset(
                seed=derive_seed(result["seed"], TRIAL_STREAM, tasks.index(t["task"]), t["trial"]),
                options={"task": spec},
            )
            target = spec.primitives[0].obj
            on_table = [i for i in range(len(spec.objects)) if i not in spec.preplaced and i != target]
            xy = env.placement.objects[:, :2]
            gaps = np.linalg.norm(xy[on_table] - xy[target], axis=1)
            colour = np.array([colour_stats(spec.objects[i].texture) for i in range(len(spec.objects))])
            alike = np.linalg.norm(colour[on_table] - colour[target], axis=1)
            record = {
                "cell": results_dir.name,
                "task": t["task"],
                "trial": t["trial"],
                "objects_on_table": len(on_table) + 1,
                "wrong_at_first_pick": t["failure"] == "wrong object" and round(t["progress"] * n) == 0,
                "gap_m": float(gaps.min()),
                "colour_distance": float(alike.min()),
            }
            uv = cam.project(np.array([env.object_pos(i) for i in range(len(spec.objects))]), (64, 64))
            record["gap_px"] = float(np.linalg.norm(uv[on_table] - uv[target], axis=1).min())
            out.append(record)
    env.close()
    return out


def _summary(rows: list[dict]) -> dict:
    def stats(sel: list[dict], key: str) -> dict:
        v = np.array([r[key] for r in sel if key in r])
        return {"median": float(np.median(v)), "p10": float(np.percentile(v, 10))} if len(v) else {}

    wrong = [r for r in rows if r["wrong_at_first_pick"]]
    rest = [r for r in rows if not r["wrong_at_first_pick"]]
    keys = [k for k in ("gap_m", "gap_px", "colour_distance") if k in rows[0]]
    by_gap = {}
    for lo, hi in BINS:
        sel = [r for r in rows if lo <= r["gap_m"] < hi]
        by_gap[f"{lo:.2f}-{hi:.2f}"] = {"trials": len(sel), "wrong": sum(r["wrong_at_first_pick"] for r in sel)}
    by_colour = {}
    for lo, hi in COLOUR_BINS:
        sel = [r for r in rows if lo <= r["colour_distance"] < hi]
        by_colour[f"{lo:.1f}-{hi:.1f}"] = {"trials": len(sel), "wrong": sum(r["wrong_at_first_pick"] for r in sel)}
    return {
        "trials": len(rows),
        "wrong_at_first_pick": len(wrong),
        "wrong": {k: stats(wrong, k) for k in keys},
        "not_wrong": {k: stats(rest, k) for k in keys},
        "by_gap": by_gap,
        "by_colour": by_colour,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("evaluations", nargs="+", type=Path, help="folders of compound evaluation cells")
    ap.add_argument("--out", type=Path, required=True)
    args = ap.parse_args()
    groups: dict[str, dict[int, list[dict]]] = {}
    for root in args.evaluations:
        for cell in sorted(root.glob("order-fulfillment-*_seed*")):
            for r in first_pick_scenes(cell):
                groups.setdefault(root.name, {}).setdefault(r["objects_on_table"], []).append(r)
    summary = {g: {str(k): _summary(v) for k, v in sorted(by.items())} for g, by in groups.items()}
    save_json(
        args.out, {**script_provenance(None), "evaluations": [str(p) for p in args.evaluations], "summary": summary}
    )
    lines = [
        "| evaluation | objects on the table | trials | wrong at the first pick | nearest-object gap (cm), wrong / not: median | colour distance, wrong / not: median | wrong by gap "
        + ", ".join(f"{lo * 100:.0f}-{hi * 100:.0f} cm" for lo, hi in BINS)
        + " | wrong by colour distance "
        + ", ".join(f"{lo:.1f}-{hi:.1f}" for lo, hi in COLOUR_BINS)
        + " |",
        "| --- " * 8 + "|",
    ]
    for g, by in summary.items():
        for k, s in by.items():
            gap = f"{s['wrong'].get('gap_m', {}).get('median', float('nan')) * 100:.1f} / {s['not_wrong']['gap_m']['median'] * 100:.1f}"
            col = f"{s['wrong'].get('colour_distance', {}).get('median', float('nan')):.3f} / {s['not_wrong']['colour_distance']['median']:.3f}"
            bins = ", ".join(f"{b['wrong']}/{b['trials']}" for b in s["by_gap"].values())
            colours = ", ".join(f"{b['wrong']}/{b['trials']}" for b in s["by_colour"].values())
            row = f"| {g} | {k} | {s['trials']} | {s['wrong_at_first_pick']} | {gap} | {col} | {bins} | {colours} |"
            lines.append(row)
    text = "\n".join(lines) + f"\n\nWritten by `{script_provenance(None)['command']}`.\n"
    atomic_write_text(args.out.with_suffix(".md"), text)
    print(text)


if __name__ == "__main__":
    main()

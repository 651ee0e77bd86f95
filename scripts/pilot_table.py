"""Collect the ladder's pilots into one short table: results/pilots.json and results/pilots.md.

Each pilot is a training run (its ``metrics.jsonl`` and ``config.json`` in ``runs/``) and,
where one was made, a development evaluation (an ``ohil evaluate primitives`` JSON in
``runs/dev/``, made at ``--split train --seed 1``, never the reporting seed). The table names
each one's commands; rerunning them regenerates the inputs.

Usage: ``python scripts/pilot_table.py --out results/pilots.json``
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from ohil.config import atomic_write_text, save_json
from ohil.provenance import provenance


def _metrics(run: Path, step: int | None) -> dict:
    rows = [json.loads(line) for line in (run / "metrics.jsonl").read_text().splitlines() if line.strip()]
    row = rows[-1] if step is None else next(r for r in rows if r["step"] == step)
    return row


def _dev(path: Path) -> dict:
    d = json.loads(path.read_text())
    out = {"command": d["command"], "checkpoint_step": d["training_step"]}
    for name, row in d["rows"].items():
        if row.get("trials"):
            out[name] = {
                "success": f"{row['successes']}/{row['trials']}",
                "failures": row["failures"],
                "open_loop_mse_per_action_dim": row["open_loop_mse_per_action_dim"],
            }
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="results/pilots.json")
    parser.add_argument("--spec", default="scripts/pilots.json", help="The pilots: a JSON list of entries.")
    args = parser.parse_args()
    entries = []
    for p in json.loads(Path(args.spec).read_text()):
        entry = {"name": p["name"], "tests": p["tests"]}
        if p.get("run"):
            run = Path(p["run"])
            cfg = json.loads((run / "config.json").read_text())
            entry["training"] = {"run": p["run"], "metrics": _metrics(run, p.get("step")), "command": p["command"]}
            entry["training"]["loop_steps"] = cfg["loop"]["steps"]
        if p.get("dev"):
            entry["development_evaluation"] = _dev(Path(p["dev"]))
        entry["verdict"] = p["verdict"]
        entries.append(entry)
    record = {**provenance(1, "default", f"python scripts/pilot_table.py --out {args.out}"), "pilots": entries}
    save_json(args.out, record)
    lines = [
        "# Pilots of the competence ladder (development: --split train --seed 1)",
        "",
        f"Written by `{record['command']}` from `scripts/pilots.json` and the runs it names.",
        "",
        "| pilot | what it tests | training (step: validation) | development success (robot row / none) | verdict |",
        "| --- | --- | --- | --- | --- |",
    ]
    for e in entries:
        t = e.get("training")
        train = "-"
        if t:
            m = t["metrics"]
            vals = ", ".join(f"{k} {v:.3f}" for k, v in m.items() if k.startswith("val"))
            train = f"step {m['step']}: {vals}"
        dev = e.get("development_evaluation")
        succ = "-"
        if dev:
            succ = " / ".join(dev[r]["success"] for r in ("robot", "none") if r in dev)
        lines.append(f"| {e['name']} | {e['tests']} | {train} | {succ} | {e['verdict']} |")
    atomic_write_text(Path(args.out).with_suffix(".md"), "\n".join(lines) + "\n")
    print(f"wrote {args.out} and {Path(args.out).with_suffix('.md')}")


if __name__ == "__main__":
    main()

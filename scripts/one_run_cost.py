"""What training a body in one run from nothing costs: each part's wall time, their sum, and the
data the parts read, with its generation time where a script recorded one.

    .venv/bin/python scripts/one_run_cost.py results/perception_one_run_times.json \
        --data-times results/perception_times.json --out results/perception_one_run_cost.json

The first argument is the ``*_times.json`` that ``STAGE=one-run bash scripts/perception_default.sh``
wrote (``scripts/timed.sh``: one stage per part, in the order they ran). A store a part reads
(``--data``, ``--scenes``, ``--val-scenes``, ...) is matched to the stage of ``--data-times`` that
wrote it (its ``--out``); one that no script timed is listed as such, never given a time.
"""

from __future__ import annotations

import argparse
import json
import re
import shlex
from pathlib import Path

READS = ("--data", "--validation-data", "--scenes", "--val-scenes")
"""The options by which a part names a store it reads."""


def stores_read(command: str) -> list[str]:
    """The stores a part's command reads, in order, once each."""
    words = shlex.split(command)
    found = [words[i + 1] for i, w in enumerate(words[:-1]) if w in READS]
    return list(dict.fromkeys(found))


def store_times(paths: list[Path]) -> dict[str, dict]:
    """Each store's generation stage (``--out PATH``) among the data stages of ``paths``."""
    out = {}
    for path in paths:
        for name, stage in json.loads(path.read_text())["stages"].items():
            m = re.search(r"--out (\S+\.h5)", stage["command"])
            if m and " generate " in f" {stage['command']} ":
                out[m.group(1)] = {"stage": name, "seconds": stage["seconds"], "times": path.name}
    return out


def main() -> None:
    from ohil.provenance import script_provenance, write_result

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("times", type=Path, help="the one run's *_times.json")
    ap.add_argument("--data-times", type=Path, action="append", default=[], help="times files of the data stages")
    ap.add_argument("--out", type=Path, required=True)
    a = ap.parse_args()
    if not a.times.exists():
        raise SystemExit(f"{a.times}: no such file; run STAGE=one-run bash scripts/perception_default.sh first")
    record = json.loads(a.times.read_text())
    parts = [{"part": name, **stage} for name, stage in record["stages"].items()]
    total = sum(p["seconds"] for p in parts)
    generated = store_times([p for p in a.data_times if p.exists()])
    stores = {}
    for p in parts:
        for store in stores_read(p["command"]):
            stores.setdefault(store, generated.get(store))
    result = {
        **script_provenance(None),
        "times": str(a.times),
        "training_seconds": total,
        "training_minutes": round(total / 60, 1),
        "parts": parts,
        "stores": stores,
    }
    lines = ["| part | seconds | minutes | revision |", "| --- | --- | --- | --- |"]
    lines += [f"| {p['part']} | {p['seconds']} | {p['seconds'] / 60:.1f} | `{p['git_rev'][:7]}` |" for p in parts]
    lines.append(f"| **all, one after another** | **{total}** | **{total / 60:.1f}** | |")
    lines += ["", "| store read | generated in (s) | stage |", "| --- | --- | --- |"]
    for store, g in stores.items():
        lines.append(
            f"| `{store}` | {g['seconds']} | `{g['stage']}` ({g['times']}) |"
            if g
            else f"| `{store}` | not timed by a script | |"
        )
    note = (
        f"Wall time of each part of the one run from nothing (`{a.times}`), on this 2-core machine; the data "
        "apart (generated once, before the run)."
    )
    print(write_result(a.out, result, "\n".join(lines), note))


if __name__ == "__main__":
    main()

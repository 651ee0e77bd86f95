"""The real command line end to end on the tiny preset: data -> models -> evaluations.

Checks that every artefact exists and is well-formed, not that success is high.
"""

from __future__ import annotations

import json
import subprocess
import sys


def _ohil(*args):
    r = subprocess.run([sys.executable, "-m", "ohil.cli", *map(str, args)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


def test_tiny_pipeline(tiny, tiny_compound, tmp_path):
    _ohil(
        "train",
        "phase",
        "--data",
        tiny,
        "--embodiment",
        "demonstrator",
        "--preset",
        "tiny",
        "--out",
        tmp_path / "pd",
        "--steps",
        2,
    )
    _ohil(
        "train",
        "phase",
        "--data",
        tiny,
        "--embodiment",
        "robot",
        "--preset",
        "tiny",
        "--out",
        tmp_path / "pr",
        "--steps",
        2,
    )
    _ohil("train", "daml", "--data", tiny, "--preset", "tiny", "--out", tmp_path / "daml", "--steps", 2)
    _ohil(
        "evaluate",
        "primitives",
        "--policy",
        tmp_path / "daml",
        "--suite",
        "push",
        "--tasks",
        1,
        "--trials",
        1,
        "--out",
        tmp_path / "prim.json",
        "--videos",
        tmp_path / "pv",
        "--preset",
        "tiny",
    )
    prim = json.loads((tmp_path / "prim.json").read_text())
    assert {"command", "git_rev", "seed", "preset"} <= set(prim)
    assert set(prim["rows"]) == {"demonstrator", "robot", "none"} and prim["rows"]["robot"]["trials"] == 1
    assert any(p.suffix == ".gif" for p in (tmp_path / "pv").iterdir())
    _ohil(
        "evaluate",
        "compound",
        "--data",
        tiny_compound,
        "--policy",
        tmp_path / "daml",
        "--demonstrator-phase",
        tmp_path / "pd",
        "--robot-phase",
        tmp_path / "pr",
        "--out",
        tmp_path / "ec",
        "--tasks",
        1,
        "--trials",
        1,
        "--preset",
        "tiny",
    )
    result = json.loads((tmp_path / "ec" / "results.json").read_text())
    assert set(result["methods"]) == {"composition", "sliding-window"}
    trial = result["methods"]["composition"]["per_trial"][0]
    assert trial["segments"] and len(trial["switch_steps"]) == len(trial["segments"])
    assert (tmp_path / "ec" / "videos").exists()

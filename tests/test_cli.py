"""The real command line, end to end, on small inputs."""

from __future__ import annotations

import json
import subprocess
import sys

import imageio.v3 as iio


def _ohil(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "ohil.cli", *args], capture_output=True, text=True, cwd=cwd)


def test_render_writes_a_gif_and_a_strip(tmp_path):
    gif, png = tmp_path / "of2.gif", tmp_path / "strip.png"
    r = _ohil(
        "render", "--env", "order-fulfillment-2", "--embodiment", "demonstrator", "--size", "48", "--out", str(gif)
    )
    assert r.returncode == 0, r.stderr
    frames = iio.imread(gif)
    assert frames.ndim == 4 and frames.shape[1:3] == (48, 48) and len(frames) > 50
    assert _ohil("render", "--env", "push", "--size", "32", "--out", str(png)).returncode == 0
    assert iio.imread(png).shape[0] == 32


def test_bad_input_gives_one_line_errors(tmp_path):
    r = _ohil("render", "--env", "stack-blocks", "--out", str(tmp_path / "x.gif"))
    assert r.returncode == 2 and "unknown env 'stack-blocks'" in r.stderr and "Traceback" not in r.stderr
    r = _ohil("render", "--env", "push", "--out", str(tmp_path / "x.avi"))
    assert r.returncode == 2 and ".gif" in r.stderr
    r = _ohil("bench", "experts", "--env", "nope", "--out", str(tmp_path / "b.json"))
    assert r.returncode == 2 and "unknown env" in r.stderr


def test_bench_experts_records_provenance(tmp_path):
    out = tmp_path / "experts.json"
    r = _ohil("bench", "experts", "--episodes", "1", "--env", "push", "--out", str(out))
    assert r.returncode == 0, r.stderr
    data = json.loads(out.read_text())
    assert {"command", "git_rev", "seed"} <= set(data)
    assert data["command"].startswith("ohil bench experts")
    assert len(data["rows"]) == 4 and all(row["success_rate"] == 1.0 for row in data["rows"])


def test_quickstart_names_an_unknown_preset(tmp_path):
    r = _ohil("quickstart", "--preset", "huge", "--out", str(tmp_path / "qs"))
    assert r.returncode == 2 and "unknown preset 'huge'" in r.stderr and not (tmp_path / "qs").exists()

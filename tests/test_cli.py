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
    assert len(data["rows"]) == 6 and all(
        row["success_rate"] == 1.0 for row in data["rows"]
    )  # 2 embodiments x 3 splits


def test_quickstart_names_an_unknown_preset(tmp_path):
    r = _ohil("quickstart", "--preset", "huge", "--out", str(tmp_path / "qs"))
    assert r.returncode == 2 and "unknown preset 'huge'" in r.stderr and not (tmp_path / "qs").exists()


def _command(*path):
    import typer.main

    from ohil.cli import app

    cmd = typer.main.get_command(app)
    for name in path:
        cmd = cmd.commands[name]
    return cmd


def test_training_options_are_the_config_fields_with_their_docstrings():
    """Every DAML, phase and BC setting is an option whose help is the field's docstring (one
    place to explain a setting); booleans keep their named spellings."""
    import dataclasses

    from ohil.cli_options import _plain
    from ohil.config import BCConfig, DAMLConfig, PhaseConfig, field_docs

    for path, cls in (
        (("train", "daml"), DAMLConfig),
        (("train", "phase"), PhaseConfig),
        (("train", "oracle"), BCConfig),
    ):
        params = {p.name: p for p in _command(*path).params}
        docs = field_docs(cls)
        for f in dataclasses.fields(cls):
            assert f.name in params, f"{path}: no option for {cls.__name__}.{f.name}"
            if f.name != "steps":
                assert params[f.name].help.startswith(_plain(docs[f.name])), f.name
                assert params[f.name].default is None, f"{f.name}: an unset option must leave the preset's value"
    daml = {p.name: p for p in _command("train", "daml").params}
    assert daml["first_order"].opts == ["--first-order"] and daml["first_order"].secondary_opts == ["--second-order"]
    assert "``" not in daml["adapt"].help


def test_generated_options_reach_the_recorded_config(tiny, tmp_path):
    run = tmp_path / "run"
    r = _ohil(
        "train", "daml", "--data", str(tiny), "--preset", "tiny", "--out", str(run), "--steps", "2",
        "--alpha", "0.2", "--conv-strides", "2,2,1,1", "--second-order", "--eval-every", "1", "--threads", "1",
    )  # fmt: skip
    assert r.returncode == 0, r.stderr
    cfg = json.loads((run / "config.json").read_text())["task"]["daml"]
    assert cfg["alpha"] == 0.2 and cfg["conv_strides"] == [2, 2, 1, 1] and cfg["first_order"] is False
    assert cfg["steps"] == 2 and cfg["eval_every"] == 1 and cfg["frames"] == 4  # unset: the tiny preset's
    bad = _ohil("train", "daml", "--data", str(tiny), "--out", str(tmp_path / "b"), "--conv-strides", "2,x")
    assert bad.returncode == 2 and "--conv-strides takes comma-separated integers" in bad.stderr
    assert not (tmp_path / "b").exists()

"""The real command line end to end on the tiny preset: data -> models -> evaluations.

Checks that every artefact exists and is well-formed, not that success is high.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
from pathlib import Path


def _ohil(*args, log: bool = False, check: bool = True):
    """Run the CLI as a user would (stderr not a terminal); its stdout, or with ``log`` all it
    printed; with ``check=False`` the completed process, whatever its exit status."""
    r = subprocess.run([sys.executable, "-m", "ohil.cli", *map(str, args)], capture_output=True, text=True)
    if not check:
        return r
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout + r.stderr if log else r.stdout


def _check_showcase(result: dict, videos: Path) -> None:
    """Each method has a GIF of its first success and of its first failure (where it has one),
    replayed to the same outcome as its recorded trial; nothing else is in ``videos``."""
    shown = result["showcase"]
    assert {(e["method"], e["kind"]) for e in shown} == {
        (m, k) for m in result["methods"] for k in ("success", "failure")
    }
    for e in shown:
        trials = result["methods"][e["method"]]["per_trial"]
        first = next((t for t in trials if t["success"] is (e["kind"] == "success")), None)
        if first is None:
            assert e["gif"] is None and not e["replays"]
        else:
            assert e["replays"][0] == {"task": first["task"], "trial": first["trial"], "matched": True}
            assert (e["task"], e["trial"], e["failure"]) == (first["task"], first["trial"], first["failure"])
            assert (videos / e["gif"]).stat().st_size > 0
    assert sorted(p.name for p in videos.glob("*.gif")) == sorted(e["gif"] for e in shown if e["gif"])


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
    _ohil(
        "train",
        "daml",
        "--data",
        tiny,
        "--preset",
        "tiny",
        "--out",
        tmp_path / "daml",
        "--steps",
        2,
        "--frames",
        3,
        "--meta-batch",
        3,
        "--standardize-actions",
        "--inner-steps",
        2,
    )
    resolved = json.loads((tmp_path / "daml" / "config.json").read_text())["task"]
    daml_cfg = resolved["daml"]
    # Overrides reach the resolved config; the evaluation below reloads the action scale.
    assert (daml_cfg["frames"], daml_cfg["meta_batch"], daml_cfg["standardize_actions"]) == (3, 3, True)
    assert len(resolved["learner"]["policy"]["action_scale"]) == 4
    assert resolved["learner"]["adapt"]["steps"] == 2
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
    # The open-loop error: one value per action dimension, against the expert's actions.
    robot = prim["rows"]["robot"]
    assert len(robot["open_loop_mse_per_action_dim"]) == 4 and len(prim["expert_action_variance_per_dim"]) == 4
    # (Its arithmetic is unit-tested in tests/test_compound_eval.py::test_open_loop_error_is_the_mse_to_the_demo.)
    assert all(math.isfinite(v) for v in robot["open_loop_mse_per_action_dim"])
    assert any(p.suffix == ".gif" for p in (tmp_path / "pv").iterdir())
    assert any(p.name.endswith("_actions.png") for p in (tmp_path / "pv").iterdir())
    # What adaptation can carry: zero inner steps must be exactly no adaptation.
    cap_json = tmp_path / "capacity.json"
    _ohil(
        "evaluate",
        "adaptation",
        "--policy",
        tmp_path / "daml",
        "--suite",
        "push",
        "--tasks",
        1,
        "--steps",
        "0,1",
        "--out",
        cap_json,
        "--preset",
        "tiny",
    )
    cap = json.loads(cap_json.read_text())
    assert {"command", "git_rev", "seed", "preset"} <= set(cap)
    errors = cap["policies"][0]["open_loop_mse_per_dim"]
    assert errors["same demo, 0 step(s)"] == errors["other demo, 0 step(s)"] == errors["none"]
    assert len(errors["same demo, 1 step(s)"]) == 4 and cap_json.with_suffix(".md").exists()
    reach = cap["policies"][0]["reach_open_loop_mse_per_dim"]
    assert reach["same demo, 0 step(s)"] == reach["none"] and len(reach["other demo, 1 step(s)"]) == 4
    _ohil("train", "lstm", "--data", tiny, "--preset", "tiny", "--out", tmp_path / "lstm", "--steps", 2)
    _ohil(
        "evaluate",
        "primitives",
        "--policy",
        tmp_path / "lstm",
        "--suite",
        "push",
        "--tasks",
        1,
        "--trials",
        1,
        "--out",
        tmp_path / "prim_lstm.json",
        "--preset",
        "tiny",
    )
    assert json.loads((tmp_path / "prim_lstm.json").read_text())["rows"]["demonstrator"]["trials"] == 1
    bad = subprocess.run(
        [
            sys.executable,
            "-m",
            "ohil.cli",
            "evaluate",
            "adaptation",
            "--policy",
            str(tmp_path / "lstm"),
            "--out",
            str(tmp_path / "cap_lstm.json"),
        ],
        capture_output=True,
        text=True,
    )
    assert bad.returncode == 2 and "needs a DAML learner" in bad.stderr and not (tmp_path / "cap_lstm.json").exists()
    val = tmp_path / "val.h5"
    _ohil(
        "generate",
        "compound",
        "--suite",
        "order-fulfillment-1",
        "--split",
        "validation",
        "--count",
        1,
        "--preset",
        "tiny",
        "--out",
        val,
    )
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
        "--lstm-policy",
        tmp_path / "lstm",
        "--methods",
        "composition,sliding-window,lstm",
        "--validation",
        val,
        "--windows",
        "10,30",
        "--validation-tasks",
        1,
        "--workers",
        2,
        "--out",
        tmp_path / "ec",
        "--tasks",
        1,
        "--trials",
        2,
        "--preset",
        "tiny",
    )
    result = json.loads((tmp_path / "ec" / "results.json").read_text())
    assert {"command", "git_rev", "seed", "preset"} <= set(result) and result["split"] == "test"
    assert set(result["methods"]) == {"composition", "sliding-window", "lstm"}
    assert result["window_choice"]["chosen"] in (10, 30) and result["window"] == result["window_choice"]["chosen"]
    for m in ("composition", "lstm"):
        trial = result["methods"][m]["per_trial"][0]
        assert trial["segments"] and len(trial["switch_steps"]) == len(trial["segments"])
        assert result["methods"][m]["trials"] == 2
    _check_showcase(result, tmp_path / "ec" / "videos")
    # The same GIFs for an evaluation already made: its trials replayed, each matching its record.
    for gif in (tmp_path / "ec" / "videos").glob("*.gif"):
        gif.unlink()
    _ohil("evaluate", "compound-gifs", "--out", tmp_path / "ec")
    replayed = json.loads((tmp_path / "ec" / "showcase.json").read_text())
    assert {"command", "git_rev", "seed", "preset"} <= set(replayed) and replayed["seed"] == result["seed"]
    assert replayed["showcase"] == result["showcase"]
    _check_showcase(result, tmp_path / "ec" / "videos")
    assert list((tmp_path / "ec" / "segmentation").glob("*.png"))
    table = (tmp_path / "ec" / "table.md").read_text()
    assert "LSTM meta-learner" in table and "order-fulfillment-1 (demonstrator demo)" in table
    # Trials do not depend on the worker count; the told upper bound runs beside them.
    _ohil("train", "conditioned", "--data", tiny, "--preset", "tiny", "--steps", 2, "--out", tmp_path / "told")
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
        "--told-policy",
        tmp_path / "told",
        "--methods",
        "composition,told",
        "--workers",
        1,
        "--out",
        tmp_path / "ec1",
        "--tasks",
        1,
        "--trials",
        2,
        "--preset",
        "tiny",
    )
    serial_result = json.loads((tmp_path / "ec1" / "results.json").read_text())
    _check_showcase(serial_result, tmp_path / "ec1" / "videos")  # replayed on the context the serial run loaded
    told = serial_result["methods"]["told"]
    assert told["trials"] == 2 and told["per_trial"][0]["segments"]
    serial = json.loads((tmp_path / "ec1" / "results.json").read_text())["methods"]["composition"]["per_trial"]
    for a, b in zip(serial, result["methods"]["composition"]["per_trial"], strict=True):
        assert (a["success"], a["steps"], a["segments"]) == (b["success"], b["steps"], b["segments"])
    out = _ohil(
        "evaluate",
        "table",
        tmp_path / "ec" / "results.json",
        tmp_path / "ec1" / "results.json",
        "--out",
        tmp_path / "t.md",
    )
    assert "Ours (composition)" in out and (tmp_path / "t.md").exists()


def test_quickstart_retrain_on_tiny_writes_a_report_and_reuses_its_work(tmp_path):
    out = tmp_path / "qs"
    log = _ohil("quickstart", "--preset", "tiny", "--retrain", "--out", out, log=True)
    # A log, not a terminal: whole progress lines with count, rate and time left, not a carriage-return flood.
    assert len(log.encode()) < 200_000 and "\r" not in log
    assert re.search(r"^\S.*: \d+/\d+ \(\d+%\) [\d.]+(e[-+]\d+)? \w+/s, (\d\d:\d\d left|done in)", log, re.M), log[
        -2000:
    ]
    for rel in (
        "report.html",
        "pipeline.json",
        "config.json",
        "compound/results.json",
        "compound/table.md",
        "segments/demonstrator/phase.png",
        "segments/robot/segments.json",
        "runs/daml/best.pt",
        "runs/phase_robot/summary.json",
        "runs/phase_robot/calibration.json",
        "data/primitives_train.h5",
        "segmentation.json",
    ):
        assert (out / rel).exists(), rel
    page = (out / "report.html").read_text()
    assert "<table>" in page and "phase.png" in page and ".gif" in page and "ohil train daml" in page
    assert "UVD-style" in page and "--calibrate" in page
    # The phase predictors segment at the eps they were calibrated to, and the report says so.
    calibrated = json.loads((out / "runs" / "phase_robot" / "calibration.json").read_text())["eps"]
    assert json.loads((out / "segments" / "robot" / "segments.json").read_text())["eps"] == calibrated
    stamp = (out / "runs" / "daml" / "best.pt").stat().st_mtime_ns
    again = _ohil("quickstart", "--preset", "tiny", "--retrain", "--out", out)
    assert again.count("done already") == 10
    assert (out / "runs" / "daml" / "best.pt").stat().st_mtime_ns == stamp
    assert "trained every model from nothing" in (out / "report.html").read_text()
    # The other path into the same folder is refused: its stages would reuse this run's outputs.
    r = _ohil("quickstart", "--preset", "tiny", "--out", out, check=False)
    assert r.returncode != 0 and "another --out" in r.stderr and "Traceback" not in r.stderr


def test_quickstart_from_the_shipped_checkpoints_on_tiny(tmp_path):
    """The default path: the committed checkpoints on fresh held-out tasks, composition beside
    the sliding window, and the picture of what the learner took from a demo."""
    out = tmp_path / "qs"
    _ohil("quickstart", "--preset", "tiny", "--out", out)
    results = json.loads((out / "compound" / "results.json").read_text())
    assert set(results["methods"]) == {"composition", "sliding-window"}
    assert results["window_choice"]["chosen"] == 20 and results["split"] == "test"
    assert results["models"]["policy"].endswith("checkpoints/one_shot_encoder.pt")
    if Path.cwd().resolve() == Path(__file__).resolve().parents[1]:  # run from the repository, as CI does
        assert results["models"]["policy"] == "checkpoints/one_shot_encoder.pt"  # no machine's absolute path
    config = json.loads((out / "config.json").read_text())
    assert config["git_rev"] and config["command"].startswith("ohil quickstart") and config["retrain"] is False
    assert list((out / "understood" / "videos").glob("*_understood.png"))
    page = (out / "report.html").read_text()
    assert "shipped in <code>checkpoints/</code>" in page and "_understood.png" in page and "phase.png" in page
    assert "ohil train" not in page  # nothing was trained
    assert json.loads((out / "pipeline.json").read_text())["stages"]


def test_quickstart_names_missing_checkpoints_and_writes_nothing(tmp_path):
    r = _ohil("quickstart", "--checkpoints", tmp_path / "empty", "--out", tmp_path / "qs", check=False)
    assert r.returncode != 0 and "one_shot_encoder.pt" in r.stderr and "--retrain" in r.stderr
    assert "Traceback" not in r.stderr and not (tmp_path / "qs").exists()


def test_ladder_rungs_through_the_cli(tiny, tmp_path):
    """`train oracle` / `train conditioned` and their rows of `evaluate primitives`, on tiny data:
    the env comes from the checkpoint's record, and each row reads only what its learner declares."""
    bodies = {"oracle": [], "conditioned": ["--controller", str(tmp_path / "oracle")], "end-to-end": []}
    for kind, extra in bodies.items():
        run = tmp_path / kind
        command = ("train", "conditioned", "--body", "end-to-end") if kind == "end-to-end" else ("train", kind)
        _ohil(*command, "--data", tiny, "--out", run, "--preset", "tiny", "--threads", "1", *extra)
        out = tmp_path / f"{kind}.json"
        _ohil(
            "evaluate",
            "primitives",
            "--policy",
            run,
            "--tasks",
            "1",
            "--trials",
            "1",
            "--out",
            out,
            "--preset",
            "tiny",
            "--threads",
            "1",
        )
        result = json.loads(out.read_text())
        assert result["env_config"]["camera"] == "far" and result["env_config"]["image_size"] == [32, 32]
        rows = result["rows"]
        assert rows["robot"]["trials"] == 1 and "not_applicable" in rows["demonstrator"]
        if kind == "oracle":
            assert result["reads"] == ["privileged_state"] and "not_applicable" in rows["none"]
        else:
            assert result["reads"] == ["task"] and rows["none"]["trials"] == 1
            assert result["learner"] == {"conditioned": "perception", "end-to-end": "conditioned"}[kind]
        if kind == "conditioned":  # the perception's errors, scored against the truth
            assert set(rows["robot"]["perception"]) & {"object", "receptacle"}
    # One shot on the perception body: `train encoder` and its rows, demonstrator video included.
    _ohil("train", "encoder", "--data", tiny, "--body", tmp_path / "conditioned", "--out", tmp_path / "encoder",
          "--preset", "tiny", "--threads", "1")  # fmt: skip
    out = tmp_path / "encoder.json"
    _ohil("evaluate", "primitives", "--policy", tmp_path / "encoder", "--tasks", "1", "--trials", "1", "--out", out,
          "--preset", "tiny", "--threads", "1", "--videos", tmp_path / "videos", "--video-tasks", "1")  # fmt: skip
    result = json.loads(out.read_text())
    assert result["learner"] == "demo-encoder" and result["reads"] == []
    assert all(result["rows"][row]["trials"] == 1 for row in ("robot", "demonstrator", "none"))
    assert "perception" in result["rows"]["demonstrator"]
    for row in ("robot", "demonstrator"):  # what it took from each demo, beside the adapted heat map
        assert (tmp_path / "videos" / f"pick-place_task00_{row}_understood.png").stat().st_size > 0


def test_a_second_look_at_a_larger_render_trains_and_evaluates_from_the_cli(tmp_path):
    """The high-resolution recipe end to end on tiny: frames rendered at twice the preset's
    size, a first look at the preset's size (`--trunk-size`) and a second look cropping the
    large frames (`--refine-scale 1`); the checkpoint records both and its evaluation renders
    at the data's size."""
    data = tmp_path / "big.h5"
    _ohil("generate", "primitives", "--preset", "tiny", "--image-size", 64, "--out", data)
    _ohil(
        "train", "conditioned", "--data", data, "--preset", "tiny", "--steps", 2, "--refine", 6, "--refine-scale", 1,
        "--trunk-size", 32, "--refine-points", 2, "--out", tmp_path / "run",
    )  # fmt: skip
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    perception = config["task"]["model"]["perception"]
    assert perception["image_size"] == [64, 64] and perception["trunk_size"] == [32, 32]
    assert perception["refine_scale"] == 1 and perception["refine_jitter"] == 2.0
    out = tmp_path / "e.json"
    _ohil("evaluate", "primitives", "--policy", tmp_path / "run", "--suite", "pick-place", "--tasks", 1, "--trials", 1,
          "--split", "validation", "--track", 4, "--out", out)  # fmt: skip
    result = json.loads(out.read_text())
    assert result["env_config"]["image_size"] == [64, 64] and result["track_sd"] == 4.0

"""The bad-input table: each user mistake gets one line naming the input, exit status 2, no
traceback, and nothing left behind in the output folder.

One in-process CliRunner call per row (cheap: every row fails before any heavy work).
"""

from __future__ import annotations

import pytest
from typer.testing import CliRunner

from ohil.cli import app

# (case id, argv with {tmp} for the test's folder and {tiny} for the tiny data, expected words)
CASES = [
    ("threads-0", ["train", "oracle", "--data", "{tiny}", "--out", "{tmp}/run", "--threads", "0"], "--threads"),
    ("steps-0", ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--steps", "0"], "--steps must be"),
    (
        "phase-steps-0",
        ["train", "phase", "--data", "{tiny}", "--embodiment", "robot", "--out", "{tmp}/run", "--steps", "0"],
        "--steps must be",
    ),
    ("entry", ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--entry", "late"], "--entry"),
    ("seed-negative", ["train", "oracle", "--data", "{tiny}", "--out", "{tmp}/run", "--seed", "-1"], "--seed"),
    ("fps-0", ["export", "lerobot", "{tiny}", "--out", "{tmp}/run", "--fps", "0"], "--fps must be"),
    ("crf-99", ["export", "lerobot", "{tiny}", "--out", "{tmp}/run", "--crf", "99"], "--crf must be"),
    ("min-tail", ["segment", "{tiny}", "--phase", "{tmp}/p", "--out", "{tmp}/run", "--min-tail", "-3"], "--min-tail"),
    ("eps", ["segment", "{tiny}", "--phase", "{tmp}/p", "--out", "{tmp}/run", "--eps", "2"], "--eps must be"),
    (
        "workers-0",
        ["generate", "primitives", "--preset", "tiny", "--out", "{tmp}/run/x.h5", "--workers", "0"],
        "--workers must be",
    ),
    (
        "shards-0",
        ["generate", "primitives", "--preset", "tiny", "--out", "{tmp}/run/x.h5", "--num-shards", "0"],
        "--num-shards must be",
    ),
    ("out-is-dir", ["generate", "primitives", "--preset", "tiny", "--out", "{tmp}"], "is a directory"),
    ("unknown-adapt", ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--adapt", "head"], "adapt"),
    (
        "warm-start-wrong-kind",
        ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--adapt", "context", "--warm-start", "{tiny}"],
        "checkpoint",
    ),
]


@pytest.mark.parametrize("case, argv, words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_one_line_and_leaves_nothing(case, argv, words, tiny, tmp_path):
    args = [a.format(tmp=tmp_path, tiny=tiny) for a in argv]
    result = CliRunner().invoke(app, args)
    text = result.output + (result.stderr if result.stderr_bytes is not None else "")
    assert result.exit_code == 2, text
    assert words in text, text
    assert "Traceback" not in text
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir()), "output left behind"
    assert not list(tmp_path.glob("*.config.json")) and not list((tmp_path / "run").glob("*.config.json"))

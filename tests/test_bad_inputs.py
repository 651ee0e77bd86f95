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
    ("body", ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--body", "cnn"], "--body must be"),
    (
        "frozen-controller-missing",
        ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--controller-mode", "frozen"],
        "needs --controller",
    ),
    (
        "controller-mode",
        ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--controller-mode", "thawed"],
        "controller mode",
    ),
    (
        "perception-shift",
        ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--shift", "2"],
        "--shift 0",
    ),
    (
        "controller-wrong-kind",
        ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--controller", "{bad}/no_task.pt"],
        "controller",
    ),
    (
        "slot-crop-alone",
        ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--slot-crop", "6"],
        "add --release-point",
    ),
    (
        "keep-without-init",
        ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--keep", "slot_look"],
        "--keep",
    ),
    (
        "train-new-without-init",
        ["train", "conditioned", "--data", "{tiny}", "--out", "{tmp}/run", "--train-new"],
        "--train-new",
    ),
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
    (
        "drop-grip",
        ["generate", "primitives", "--preset", "tiny", "--out", "{tmp}/run/x.h5", "--drop-grip", "loose"],
        "--drop-grip must be one of open, closed",
    ),
    ("unknown-adapt", ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--adapt", "head"], "adapt"),
    (
        "demo-embodiment",
        ["train", "lstm", "--data", "{tiny}", "--out", "{tmp}/run", "--demo-embodiment", "human"],
        "--demo-embodiment must be",
    ),  # fmt: skip
    ("inner-loss", ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--inner-loss", "l2"], "inner_loss"),
    (
        "conv-strides",
        ["train", "lstm", "--data", "{tiny}", "--out", "{tmp}/run", "--conv-strides", "2,,x"],
        "--conv-strides takes",
    ),  # fmt: skip
    (
        "warm-start-wrong-kind",
        ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--adapt", "context", "--warm-start", "{tiny}"],
        "checkpoint",
    ),
    # The fault campaign's tracebacks and unclear messages (issue 16), each now one line.
    ("mask-names-missing-demo", ["data", "validate", "{bad}/missing_mask.h5"], "does not hold"),
    (
        "mask-names-missing-demo-train",
        ["train", "phase", "--data", "{bad}/missing_mask.h5", "--embodiment", "robot", "--out", "{tmp}/run"],
        "does not hold",
    ),
    ("phase-ckpt-without-task", ["segment", "{tiny}", "--phase", "{bad}/no_task.pt", "--out", "{tmp}/run"], "config"),
    (
        "compound-trials-0",
        [
            "evaluate",
            "compound",
            "--data",
            "{tiny}",
            "--policy",
            "{tmp}/p",
            "--demonstrator-phase",
            "{tmp}/p",
            "--robot-phase",
            "{tmp}/p",
            "--out",
            "{tmp}/run",
            "--trials",
            "0",
        ],
        "--trials",
    ),
    # Issue 24's unclear and silent cases (each row landed before its fix).
    (
        "daml-meta-batch-0",
        ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--meta-batch", "0"],
        "--meta-batch must be positive, got 0",
    ),
    (
        "daml-frames-0",
        ["train", "daml", "--data", "{tiny}", "--out", "{tmp}/run", "--frames", "0"],
        "--frames must be positive, got 0",
    ),
    (
        "out-under-a-file",
        ["generate", "primitives", "--preset", "tiny", "--out", "{bad}/afile/x.h5"],
        "afile is a file, not a folder",
    ),
    (
        "compound-tasks-beyond-the-store",
        [
            "evaluate",
            "compound",
            "--data",
            "{compound}",
            "--policy",
            "{tmp}/p",
            "--demonstrator-phase",
            "{tmp}/p",
            "--robot-phase",
            "{tmp}/p",
            "--out",
            "{tmp}/run",
            "--tasks",
            "50",
        ],
        "holds 1 task; pass --tasks 1",
    ),  # fmt: skip
    ("lerobot-info-list", ["import", "lerobot", "{bad}/lerobot", "--out", "{tmp}/run/x.h5"], "not a LeRobot info"),
    (
        "vgg16-text-file",
        [
            "train",
            "phase",
            "--data",
            "{tiny}",
            "--embodiment",
            "robot",
            "--out",
            "{tmp}/run",
            "--preset",
            "tiny",
            "--encoder",
            "paper",
            "--output",
            "phase",
            "--body-steps",
            "0",
            "--vgg16",
            "{bad}/vgg.txt",
        ],
        "not a torch state dict",
    ),
    ("import-videos-out-dir", ["import", "videos", "{bad}/videos", "--out", "{bad}"], "a folder"),
    (
        "data-is-a-folder",
        ["train", "phase", "--data", "{bad}", "--embodiment", "robot", "--out", "{tmp}/run"],
        "a folder, not a data set",
    ),
    ("corrupt-video", ["segment", "{bad}/corrupt.mp4", "--phase", "{bad}/phase", "--out", "{tmp}/run"], "corrupt.mp4"),
    ("corrupt-png", ["segment", "{bad}/frames", "--phase", "{bad}/phase", "--out", "{tmp}/run"], "001.png"),
]


@pytest.fixture(scope="module")
def bad(tiny, tmp_path_factory):
    """Broken inputs of every kind the fault campaign used, made once."""
    import json
    import shutil

    import h5py
    import numpy as np
    import torch

    from ohil.train.phase import train_phase_run

    root = tmp_path_factory.mktemp("bad")
    shutil.copy(tiny, root / "missing_mask.h5")
    with h5py.File(root / "missing_mask.h5", "r+") as f:
        names = list(f["mask/train"][()]) + [b"demo_999999"]
        del f["mask/train"]
        f["mask/train"] = np.array(names)
    torch.save({"kind": "phase-predictor", "model": {}, "config": {}}, root / "no_task.pt")
    (root / "lerobot" / "meta").mkdir(parents=True)
    (root / "lerobot" / "meta" / "info.json").write_text(json.dumps([1, 2, 3]))
    (root / "vgg.txt").write_text("not weights\n")
    (root / "afile").write_text("a regular file where a folder is wanted\n")
    (root / "videos").mkdir()
    (root / "corrupt.mp4").write_bytes(b"\x00" * 4096)
    (root / "frames").mkdir()
    import imageio.v3 as iio

    iio.imwrite(root / "frames" / "000.png", np.zeros((8, 8, 3), np.uint8))
    (root / "frames" / "001.png").write_bytes(b"garbage")
    train_phase_run(tiny, "robot", root / "phase", "tiny", {"steps": 1, "body_steps": 1})
    return root


@pytest.mark.parametrize("case, argv, words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_gets_one_line_and_leaves_nothing(case, argv, words, tiny, bad, tmp_path, request):
    compound = request.getfixturevalue("tiny_compound") if "{compound}" in " ".join(argv) else None
    args = [a.format(tmp=tmp_path, tiny=tiny, bad=bad, compound=compound) for a in argv]
    result = CliRunner().invoke(app, args)
    text = result.output + (result.stderr if result.stderr_bytes is not None else "")
    assert result.exit_code == 2, text
    assert words in text, text
    assert "Traceback" not in text
    assert not (tmp_path / "run").exists() or not any((tmp_path / "run").iterdir()), "output left behind"
    assert not list(tmp_path.glob("*.config.json")) and not list((tmp_path / "run").glob("*.config.json"))


def test_nan_actions_are_blamed_on_the_data_not_the_learning_rate(tiny, tmp_path):
    import shutil

    import h5py

    data = tmp_path / "nan.h5"
    shutil.copy(tiny, data)
    with h5py.File(data, "r+") as f:
        for g in f["data"].values():
            if "actions" in g:
                g["actions"][0, 0] = float("nan")
    r = CliRunner().invoke(app, ["data", "validate", str(data)])
    assert r.exit_code == 2 and "non-finite" in r.output
    r = CliRunner().invoke(
        app,
        ["train", "daml", "--data", str(data), "--preset", "tiny", "--out", str(tmp_path / "run"), "--frames", "45"],
    )
    text = r.output + (r.stderr if r.stderr_bytes is not None else "")
    assert r.exit_code == 2 and "the data is corrupt, not the learning rate" in text and "outer_action" in text, text
    assert not (tmp_path / "run" / "last.pt").exists()
    # What it leaves behind is named, with what a rerun does with it (issue 24).
    assert "config.json" in text and "tb/" in text and "a rerun starts over" in text, text


def test_a_write_the_user_may_not_make_is_one_line(monkeypatch, capsys):
    """Every command writes where the user chose; a permission error there is their fix."""
    import sys

    from ohil import cli

    def refuse():
        raise PermissionError(13, "Permission denied", "/read-only/out")

    monkeypatch.setattr(cli, "app", refuse)
    monkeypatch.setattr(sys, "argv", ["ohil"])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "cannot write /read-only/out: permission denied" in err and "Traceback" not in err


def test_an_internal_error_keeps_its_traceback(monkeypatch):
    """Only UserError becomes one line: a bug inside (here a ValueError from numpy) is not hidden."""
    from ohil import cli

    def broken(*args, **kwargs):
        raise ValueError("not enough values to unpack (expected 5, got 4)")

    monkeypatch.setattr("ohil.data.inspect.validate", broken)
    r = CliRunner().invoke(cli.app, ["data", "validate", "whatever.h5"])
    assert r.exit_code != 2 and isinstance(r.exception, ValueError)


@pytest.mark.parametrize("writer", ["frames", "text", "checkpoint", "store"])
def test_a_refused_write_names_the_output_not_its_temporary_file(writer, tmp_path, monkeypatch, capsys):
    """Writing into a folder the user may not write (simulated: root may write anywhere) is one
    line naming the path they gave, with no library traceback after it (imageio's __del__)."""
    import builtins

    import h5py
    import numpy as np

    out = tmp_path / "ro" / {"frames": "x.gif", "text": "x.json", "checkpoint": "x.pt", "store": "x.h5"}[writer]
    real_open = builtins.open

    def refuse(file, mode="r", *args, **kwargs):
        if "ro" in str(file) and any(m in mode for m in "wax+"):
            raise PermissionError(13, "Permission denied", str(file))
        return real_open(file, mode, *args, **kwargs)

    monkeypatch.setattr(builtins, "open", refuse)
    monkeypatch.setattr(h5py, "File", lambda name, mode="r", **kw: refuse(name, mode))
    from ohil.errors import UserError

    with pytest.raises(UserError) as info:
        if writer == "frames":
            from ohil.video import write_frames

            write_frames(out, np.zeros((2, 8, 8, 3), np.uint8))
        elif writer == "text":
            from ohil.config import atomic_write_text

            atomic_write_text(out, "{}")
        elif writer == "checkpoint":
            from ohil.checkpoints import atomic_save

            atomic_save({"kind": "x"}, out)
        else:
            from ohil.data.store import StoreWriter

            with StoreWriter(out, "primitives"):
                pass
    message = str(info.value)
    assert f"cannot write {out}: permission denied" in message and ".tmp" not in message
    assert "Exception ignored" not in capsys.readouterr().err
    assert not list(out.parent.glob(".*tmp*"))


def test_frames_of_another_size_name_the_phase_predictor_and_its_file(bad):
    import torch

    from ohil.errors import UserError
    from ohil.models.phase import load_phase_predictor

    predictor = load_phase_predictor(bad / "phase")
    with pytest.raises(UserError) as info:
        predictor.encode(torch.zeros(1, 2, 3, 48, 48))
    message = str(info.value)
    assert "48x48" in message and "robot phase predictor" in message and str(bad / "phase") in message


def test_ctrl_c_in_generation_says_what_is_kept_and_how_to_resume(tmp_path, monkeypatch, capsys):
    import sys

    from ohil import cli
    from ohil.data import generate as gen

    real, calls = gen.run_unit, []

    def interrupted(*args, **kwargs):
        calls.append(1)
        if len(calls) > 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(gen, "run_unit", interrupted)
    out = tmp_path / "x.h5"
    monkeypatch.setattr(sys, "argv", ["ohil", "generate", "primitives", "--preset", "tiny", "--out", str(out)])
    with pytest.raises(SystemExit) as exit_info:
        cli.main()
    assert exit_info.value.code == 130
    err = capsys.readouterr().err
    assert "interrupted" in err and f"{out}.parts" in err and "2 of 6 units" in err, err
    assert f"ohil generate primitives --preset tiny --out {out}" in err, err

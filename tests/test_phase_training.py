"""Phase-predictor training on tiny data, and the real CLI: train, resume, segment."""

from __future__ import annotations

import json
import subprocess
import sys

import torch

from ohil.data.dataset import PrimitiveDataset
from ohil.models.phase import PhaseNetConfig
from ohil.train.loop import LoopConfig, train
from ohil.train.phase import PhaseTrainable, PhaseTrainConfig


def test_short_training_lowers_validation_loss(tiny, tmp_path):
    torch.set_num_threads(2)
    ds = PrimitiveDataset(tiny, cache=True)
    task = PhaseTrainable(ds, "robot", PhaseNetConfig(image_size=(32, 32), dropout=0.0), PhaseTrainConfig(4, 0), seed=0)
    task.model.eval()
    before = task.validate(task.model)["val_loss"]
    summary = train(task, LoopConfig(steps=25, eval_every=25, lr=3e-3), tmp_path)
    assert summary["best_val_loss"] < 0.5 * before


def _ohil(*args):
    return subprocess.run([sys.executable, "-m", "ohil.cli", *args], capture_output=True, text=True)


def test_cli_train_resume_and_segment(tiny, tiny_compound, tmp_path):
    run = tmp_path / "phase"
    args = (
        "train",
        "phase",
        "--data",
        str(tiny),
        "--embodiment",
        "demonstrator",
        "--preset",
        "tiny",
        "--out",
        str(run),
    )
    r = _ohil(*args, "--steps", "4")
    assert r.returncode == 0, r.stderr
    assert {"best.pt", "last.pt", "config.json", "metrics.jsonl", "tb"} <= {p.name for p in run.iterdir()}
    r = _ohil(*args, "--steps", "6", "--resume")
    assert r.returncode == 0 and "step 6" in r.stdout, r.stderr
    out = tmp_path / "seg"
    r = _ohil(
        "segment", str(tiny_compound), "--phase", str(run), "--out", str(out), "--demo", "task_000000/demonstrator"
    )
    assert r.returncode == 0, r.stderr
    seg = json.loads((out / "segments.json").read_text())
    assert seg["true_segments"] and seg["segments"][0][0] == 0 and seg["segments"][-1][1] == seg["true_segments"][-1][1]
    assert (out / "phase.png").stat().st_size > 0 and (out / "segment_00.png").exists()
    # Bad input: a data file where a checkpoint belongs, a missing video.
    r = _ohil("segment", str(tiny_compound), "--phase", str(tiny), "--out", str(out))
    assert r.returncode == 2 and "not a readable checkpoint" in r.stderr
    r = _ohil("segment", str(tmp_path / "none.mp4"), "--phase", str(run), "--out", str(out))
    assert r.returncode == 2 and "no such video" in r.stderr


def test_segment_a_video_file_and_a_frame_folder(tiny, tmp_path):
    import imageio.v3 as iio
    import numpy as np

    run = tmp_path / "phase"
    assert (
        _ohil(
            "train",
            "phase",
            "--data",
            str(tiny),
            "--embodiment",
            "robot",
            "--preset",
            "tiny",
            "--steps",
            "2",
            "--out",
            str(run),
        ).returncode
        == 0
    )
    frames = np.random.default_rng(0).integers(0, 255, (12, 48, 64, 3), dtype=np.uint8)  # another size: fitted
    iio.imwrite(tmp_path / "v.gif", frames, duration=50)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        iio.imwrite(folder / f"{i:03d}.png", f)
    for source in (tmp_path / "v.gif", folder):
        r = _ohil("segment", str(source), "--phase", str(run), "--out", str(tmp_path / source.stem))
        assert r.returncode == 0, r.stderr
        assert json.loads((tmp_path / source.stem / "segments.json").read_text())["segments"][-1][1] == 12

"""Phase-predictor training on tiny data, and the real CLI: train, resume, segment."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import torch

from ohil.data.dataset import PrimitiveDataset
from ohil.models.phase import PhaseNetConfig, PhasePredictor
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


def test_cached_body_path_and_a_cache_from_another_body_is_refused(tiny, tmp_path):
    from ohil.train.phase import FeatureCache, state_digest, train_phase_run

    torch.set_num_threads(2)
    run = tmp_path / "cached"
    summary = train_phase_run(tiny, "robot", run, "tiny", {"steps": 4, "body_steps": 3})
    assert summary["finished"] and summary["stage"] == "predictor"
    body = torch.load(run / "body" / "best.pt", weights_only=False)
    predictor = torch.load(run / "best.pt", weights_only=False)
    # The predictor's encoder is the body, frozen: its weights are the body's.
    for k, v in predictor["model"].items():
        if k.startswith("encoder."):
            torch.testing.assert_close(v, body["model"]["body." + k.removeprefix("encoder.")])
    stored = torch.load(run / "feature_cache.pt", weights_only=False)
    ds = PrimitiveDataset(tiny, cache=True)
    task = PhaseTrainable(
        ds,
        "robot",
        PhaseNetConfig(**json.loads((run / "config.json").read_text())["task"]["net"]),
        PhaseTrainConfig(4, 0),
        0,
        body={**body, "path": str(run / "body" / "best.pt")},
        cache_path=run / "feature_cache.pt",
    )
    assert task.cache.digest == stored["digest"] == state_digest(task.model.encoder)
    # Another body: the stored cache is not used, the features are computed afresh.
    other = PhasePredictor(task.net_cfg)
    with pytest.warns(UserWarning, match="another body"):
        rebuilt = FeatureCache.build(other, ds, task.cache.names, run / "feature_cache.pt")
    assert rebuilt.digest == state_digest(other.encoder) != stored["digest"]
    name = task.cache.names[0]
    assert not np.allclose(rebuilt.features[name], stored["features"][name])


def test_calibrate_then_segment_and_evaluate_through_the_cli(tiny, tiny_compound, tmp_path):
    """--calibrate stores eps with the checkpoint, `ohil segment` uses it by default, and
    `ohil evaluate segmentation` reports every method on held-out videos."""
    runs = {}
    for emb in ("demonstrator", "robot"):
        runs[emb] = tmp_path / f"phase_{emb}"
        r = _ohil(
            "train",
            "phase",
            "--data",
            str(tiny),
            "--embodiment",
            emb,
            "--preset",
            "tiny",
            "--out",
            str(runs[emb]),
            "--calibrate",
            str(tiny_compound),
        )
        # A held-out (test-texture) store is refused for calibration, naming the fix.
        assert r.returncode == 2 and "validation" in r.stderr, r.stderr
    val = tmp_path / "val.h5"
    from ohil.config import get_preset, to_dict
    from ohil.data import generate as gen

    p = get_preset("tiny")
    gen.generate(
        gen.compound_units("order-fulfillment-1", 1, "train", 5),
        gen.Job("compound", to_dict(p.env), 1, "train"),
        val,
        {"seed": 5},
    )
    for emb, run in runs.items():
        r = _ohil(
            "train",
            "phase",
            "--data",
            str(tiny),
            "--embodiment",
            emb,
            "--preset",
            "tiny",
            "--out",
            str(run),
            "--resume",
            "--calibrate",
            str(val),
        )
        assert r.returncode == 0 and "calibrated on 1 validation videos" in r.stdout, r.stderr
        chosen = json.loads((run / "calibration.json").read_text())
        stored = torch.load(run / "best.pt", weights_only=False)["config"]["calibration"]
        assert (stored["eps"], stored["min_tail"]) == (chosen["eps"], chosen["min_tail"])
        row = next(r for r in stored["grid"] if (r["eps"], r["min_tail"]) == (chosen["eps"], chosen["min_tail"]))
        assert (
            chosen["right_count_share"]
            == row["right_count_share"]
            == max(r["right_count_share"] for r in stored["grid"])
        )
    r = _ohil(
        "segment",
        str(tiny_compound),
        "--phase",
        str(runs["robot"]),
        "--out",
        str(tmp_path / "seg"),
        "--demo",
        "task_000000/robot",
    )
    assert r.returncode == 0 and f"(eps {chosen['eps']})" in r.stdout, r.stderr
    out = tmp_path / "segmentation.json"
    r = _ohil(
        "evaluate",
        "segmentation",
        "--demonstrator-phase",
        str(runs["demonstrator"]),
        "--robot-phase",
        str(runs["robot"]),
        "--data",
        str(tiny_compound),
        "--validation",
        str(val),
        "--preset",
        "tiny",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stderr
    result = json.loads(out.read_text())
    row = result["embodiments"]["robot"]
    assert row["learned_eps_source"] == "checkpoint calibration" and row["chosen"]["learned"]["eps"] == chosen["eps"]
    suite = row["suites"]["order-fulfillment-1"]
    assert set(suite) == {"learned_eps_0.03", "learned", "time_only_baseline", "uvd_baseline"}
    assert all(suite[k]["videos"] == 1 for k in suite)


def test_segmentation_reads_only_the_frames(tiny, tiny_compound, tmp_path):
    """The same frames as a bare folder of PNGs (no store, no task, no boundaries) give the
    same segments as the demo read from its store."""
    import h5py
    import imageio.v3 as iio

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
            "3",
            "--out",
            str(run),
        ).returncode
        == 0
    )
    with h5py.File(tiny_compound) as f:
        frames = f["data/task_000000/robot/obs/image"][()]
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(frames):
        iio.imwrite(folder / f"{i:04d}.png", frame)
    found = []
    for source, extra in ((tiny_compound, ["--demo", "task_000000/robot"]), (folder, [])):
        out = tmp_path / f"seg_{len(found)}"
        r = _ohil("segment", str(source), "--phase", str(run), "--out", str(out), "--eps", "0.3", *extra)
        assert r.returncode == 0, r.stderr
        found.append(json.loads((out / "segments.json").read_text()))
    assert found[0]["segments"] == found[1]["segments"] and found[0]["phases"] == found[1]["phases"]
    assert found[0]["true_segments"] and found[1]["true_segments"] is None

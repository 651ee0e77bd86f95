"""Bring your own data: video folders and LeRobot v3 data sets, in and out."""

from __future__ import annotations

import json
import subprocess
import sys

import h5py
import imageio.v3 as iio
import numpy as np
import pytest


def _ohil(*args, ok=True):
    r = subprocess.run([sys.executable, "-m", "ohil.cli", *map(str, args)], capture_output=True, text=True)
    if ok:
        assert r.returncode == 0, r.stderr[-3000:]
    return r


# ------------------------------------------------------------------ synthetic footage
def sweep_video(length: int, rng: np.random.Generator, size: int = 32) -> np.ndarray:
    """A square sweeping left to right over ``length`` frames on a random background: phase = position."""
    bg = rng.integers(0, 120, 3)
    fg = rng.integers(150, 256, 3)
    frames = np.empty((length, size, size, 3), np.uint8)
    frames[:] = bg
    y = int(rng.integers(4, size - 12))
    for t in range(length):
        x = round((t + 1) / length * (size - 8))
        frames[t, y : y + 8, x : x + 8] = fg
    return frames


def write_video_tree(root, rng, subtasks=3, per=4, corrupt=True):
    """DIR/<subtask>/<demo>.{gif,mp4} and one frame folder; plus a corrupt file and a stray text file."""
    lengths = {}
    for s in range(subtasks):
        d = root / f"task_{s}"
        d.mkdir(parents=True)
        for k in range(per):
            length = int(rng.integers(12, 22))
            frames = sweep_video(length, rng)
            if k == 0:
                (d / f"demo_{k}").mkdir()
                for t, f in enumerate(frames):
                    iio.imwrite(d / f"demo_{k}" / f"{t:04d}.png", f)
            elif k % 2:
                iio.imwrite(d / f"demo_{k}.gif", frames, duration=50, loop=0)
            else:
                iio.imwrite(d / f"demo_{k}.mp4", frames, fps=20, codec="libx264", macro_block_size=1)
            lengths[f"task_{s}/demo_{k}"] = length
    if corrupt:
        (root / "task_0" / "broken.mp4").write_bytes(b"\x00\x01 this is not a video" * 10)
        (root / "task_0" / "notes.txt").write_text("not a demo")
    return lengths


def test_import_videos_layout_phases_and_skips(tmp_path):
    rng = np.random.default_rng(0)
    lengths = write_video_tree(tmp_path / "videos", rng)
    out = tmp_path / "imported.h5"
    r = _ohil("import", "videos", tmp_path / "videos", "--out", out, "--image-size", "24")
    assert "broken.mp4" in r.stderr and "notes.txt" in r.stderr and "2 skipped" in r.stdout
    assert "12 demos of 3 subtasks" in r.stdout
    with h5py.File(out) as f:
        assert len(f["data"]) == 12
        for g in f["data"].values():
            src = g.attrs["source"]
            key = "/".join(src.replace(".gif", "").replace(".mp4", "").split("/")[-2:])
            t = lengths[key]
            assert g["obs/image"].shape == (t, 24, 24, 3) and g.attrs["embodiment"] == "demonstrator"
            np.testing.assert_allclose(g["phase"][()], np.arange(1, t + 1) / t, rtol=1e-6)
    config = json.loads((tmp_path / "imported.config.json").read_text())
    assert config["git_rev"] and len(config["summary"]["skipped"]) == 2
    # A video-only data set trains phase predictors but DAML names the missing robot demos.
    r = _ohil("train", "daml", "--data", out, "--out", tmp_path / "d", "--preset", "tiny", ok=False)
    assert r.returncode == 2 and "no robot demonstrations" in r.stderr


def test_import_videos_errors_are_clear(tmp_path):
    r = _ohil("import", "videos", tmp_path / "missing", "--out", tmp_path / "x.h5", ok=False)
    assert r.returncode == 2 and "no such folder" in r.stderr
    (tmp_path / "empty" / "s").mkdir(parents=True)
    (tmp_path / "empty" / "s" / "bad.gif").write_bytes(b"GIF89a nope")
    r = _ohil("import", "videos", tmp_path / "empty", "--out", tmp_path / "x.h5", ok=False)
    assert r.returncode == 2 and "no readable demonstration" in r.stderr and "bad.gif" in r.stderr
    assert not (tmp_path / "x.h5").exists()


@pytest.mark.slow
def test_phase_predictor_on_footage_we_did_not_generate(tmp_path):
    """Import sweep videos, train a phase predictor, segment a video of three joined ones."""
    rng = np.random.default_rng(1)
    write_video_tree(tmp_path / "videos", rng, subtasks=4, per=5, corrupt=False)
    data = tmp_path / "sweeps.h5"
    _ohil("import", "videos", tmp_path / "videos", "--out", data, "--image-size", "32")
    run = tmp_path / "phase"
    _ohil(
        "train",
        "phase",
        "--data",
        data,
        "--embodiment",
        "demonstrator",
        "--preset",
        "quickstart",
        "--steps",
        300,
        "--body-steps",
        150,
        "--out",
        run,
        "--threads",
        2,
    )
    parts = [sweep_video(n, rng) for n in (18, 14, 20)]
    long_video = tmp_path / "joined.mp4"
    iio.imwrite(long_video, np.concatenate(parts), fps=20, codec="libx264", macro_block_size=1)
    _ohil("segment", long_video, "--phase", run, "--out", tmp_path / "seg", "--eps", "0.03", "--min-tail", 4)
    summary = json.loads((tmp_path / "seg" / "segments.json").read_text())
    assert (tmp_path / "seg" / "phase.png").exists()
    assert len(summary["segments"]) == 3, summary["phases"]
    for found, true in zip(summary["boundaries"], (18, 32), strict=False):
        assert abs(found - true) <= 3, summary


# ------------------------------------------------------------------ LeRobot v3
def test_lerobot_round_trip_of_primitives(tiny, tmp_path):
    lr = tmp_path / "lerobot"
    _ohil("export", "lerobot", tiny, "--out", lr)
    info = json.loads((lr / "meta" / "info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["features"]["action"]["shape"] == [4]
    for rel in (
        "meta/tasks.parquet",
        "meta/stats.json",
        "meta/episodes/chunk-000/file-000.parquet",
        "data/chunk-000/file-000.parquet",
        "videos/observation.images.image/chunk-000/file-000.mp4",
    ):
        assert (lr / rel).exists(), rel
    r = _ohil("export", "lerobot", tiny, "--out", lr, ok=False)
    assert r.returncode == 2 and "already exists" in r.stderr

    back = tmp_path / "back.h5"
    _ohil("import", "lerobot", lr, "--out", back, "--image-size", "32")
    with h5py.File(tiny) as a, h5py.File(back) as b:
        robot = [a["data"][n] for n in sorted(a["data"]) if a["data"][n].attrs["embodiment"] == "robot"]
        assert len(b["data"]) == len(robot)
        valid_a = {a["data"][n.decode()].attrs["subtask"] for n in a["mask/valid"][()]}
        valid_b = {b["data"][n.decode()].attrs["subtask_name"] for n in b["mask/valid"][()]}
        pairs = {}
        for g, h in zip(robot, (b["data"][n] for n in sorted(b["data"])), strict=True):
            np.testing.assert_array_equal(g["actions"][()], h["actions"][()])
            np.testing.assert_array_equal(g["obs/state"][()], h["obs/state"][()])
            np.testing.assert_allclose(g["phase"][()], h["phase"][()], rtol=1e-6)
            err = np.abs(g["obs/image"][()].astype(float) - h["obs/image"][()]).mean()
            assert err < 8, err  # H.264 at crf 10 on 32x32 frames
            assert h.attrs["primitive"] == g.attrs["primitive"]
            pairs.setdefault(int(g.attrs["subtask"]), set()).add(h.attrs["subtask_name"])
        assert all(len(v) == 1 for v in pairs.values())  # subtasks map one to one
        assert {next(iter(pairs[s])) for s in valid_a} == valid_b


def test_lerobot_round_trip_keeps_compound_boundaries(tiny_compound, tmp_path):
    lr = tmp_path / "lr"
    _ohil("export", "lerobot", tiny_compound, "--out", lr, "--embodiment", "demonstrator")
    info = json.loads((lr / "meta" / "info.json").read_text())
    assert "action" not in info["features"] and info["robot_type"] == "demonstrator"
    back = tmp_path / "back.h5"
    _ohil("import", "lerobot", lr, "--out", back, "--image-size", "32")
    with h5py.File(tiny_compound) as a, h5py.File(back) as b:
        task = next(iter(a["data"].values()))["demonstrator"]
        boundaries = [list(s) for s in json.loads(task.attrs["boundaries"])]
        found = [list(b["data"][n].attrs["source_frames"]) for n in sorted(b["data"])]
        assert found == boundaries
        assert all(b["data"][n].attrs["embodiment"] == "demonstrator" for n in b["data"])
        for n, (s, e) in zip(sorted(b["data"]), boundaries, strict=True):
            np.testing.assert_allclose(b["data"][n]["phase"][()], np.arange(1, e - s + 1) / (e - s), rtol=1e-6)


def write_independent_v3(root, episodes=6, tasks=2, action_dim=7, state_dim=5, size=(40, 48), fps=10, seed=0):
    """A LeRobot v3.0 data set written straight from the documented schema (not by our exporter)."""
    import av
    import pyarrow as pa
    import pyarrow.parquet as pq

    rng = np.random.default_rng(seed)
    lengths = rng.integers(8, 14, episodes)
    task_of = np.arange(episodes) % tasks
    (root / "meta" / "episodes" / "chunk-000").mkdir(parents=True)
    (root / "data" / "chunk-000").mkdir(parents=True)
    vdir = root / "videos" / "observation.images.front" / "chunk-000"
    vdir.mkdir(parents=True)
    frames = [np.full((n, *size, 3), 40 + 60 * task_of[i], np.uint8) for i, n in enumerate(lengths)]
    with av.open(str(vdir / "file-000.mp4"), "w") as c:
        s = c.add_stream("libx264", rate=fps)
        s.height, s.width, s.pix_fmt = size[0], size[1], "yuv420p"
        for f in np.concatenate(frames):
            for p in s.encode(av.VideoFrame.from_ndarray(f, format="rgb24")):
                c.mux(p)
        for p in s.encode():
            c.mux(p)
    total = int(lengths.sum())
    actions = rng.normal(size=(total, action_dim)).astype(np.float32)
    states = rng.normal(size=(total, state_dim)).astype(np.float32)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    pq.write_table(
        pa.table(
            {
                "observation.state": pa.array(list(states), pa.list_(pa.float32())),
                "action": pa.array(list(actions), pa.list_(pa.float32())),
                "timestamp": np.concatenate([np.arange(n) / fps for n in lengths]).astype(np.float32),
                "frame_index": np.concatenate([np.arange(n) for n in lengths]),
                "episode_index": np.repeat(np.arange(episodes), lengths),
                "index": np.arange(total),
                "task_index": np.repeat(task_of, lengths),
            }
        ),
        root / "data" / "chunk-000" / "file-000.parquet",
    )
    key = "videos/observation.images.front"
    pq.write_table(
        pa.table(
            {
                "episode_index": np.arange(episodes),
                "tasks": [[f"task number {t}"] for t in task_of],
                "length": lengths,
                "data/chunk_index": np.zeros(episodes, int),
                "data/file_index": np.zeros(episodes, int),
                "dataset_from_index": starts,
                "dataset_to_index": starts + lengths,
                f"{key}/chunk_index": np.zeros(episodes, int),
                f"{key}/file_index": np.zeros(episodes, int),
                f"{key}/from_timestamp": starts / fps,
                f"{key}/to_timestamp": (starts + lengths) / fps,
            }
        ),
        root / "meta" / "episodes" / "chunk-000" / "file-000.parquet",
    )
    pq.write_table(
        pa.table({"task_index": np.arange(tasks), "task": [f"task number {t}" for t in range(tasks)]}),
        root / "meta" / "tasks.parquet",
    )
    info = {
        "codebase_version": "v3.0",
        "robot_type": "test_arm",
        "fps": fps,
        "total_episodes": episodes,
        "total_frames": total,
        "total_tasks": tasks,
        "chunks_size": 1000,
        "data_path": "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet",
        "video_path": "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4",
        "features": {
            "observation.images.front": {
                "dtype": "video",
                "shape": [*size, 3],
                "names": ["height", "width", "channels"],
            },
            "observation.state": {"dtype": "float32", "shape": [state_dim]},
            "action": {"dtype": "float32", "shape": [action_dim]},
        },
    }
    (root / "meta" / "info.json").write_text(json.dumps(info))
    return lengths, actions, task_of


def test_independent_lerobot_sample_imports_and_trains_daml(tmp_path):
    root = tmp_path / "their_robot"
    lengths, actions, task_of = write_independent_v3(root)
    out = tmp_path / "theirs.h5"
    r = _ohil("import", "lerobot", root, "--out", out, "--image-size", "32", "--valid-fraction", "0")
    assert "6 demos of 2 subtasks" in r.stdout
    with h5py.File(out) as f:
        demos = [f["data"][n] for n in sorted(f["data"])]
        start = 0
        for g, n, t in zip(demos, lengths, task_of, strict=True):
            assert g["obs/image"].shape == (n, 32, 32, 3) and g["obs/state"].shape == (n, 5)
            np.testing.assert_array_equal(g["actions"][()], actions[start : start + n])
            assert g.attrs["subtask_name"] == f"task number {t}" and g.attrs["embodiment"] == "robot"
            # Colour encodes the task (within compression), cropped 40x48 -> 40x40 -> 32x32.
            assert abs(float(g["obs/image"][()].mean()) - (40 + 60 * t)) < 6
            start += n
    run = tmp_path / "daml"
    _ohil(
        "train",
        "daml",
        "--data",
        out,
        "--demo-embodiment",
        "robot",
        "--inner-loss",
        "bc",
        "--preset",
        "tiny",
        "--out",
        run,
        "--steps",
        3,
        "--threads",
        1,
    )
    config = json.loads((run / "config.json").read_text())
    policy = config["task"]["learner"]["policy"]
    assert policy["action_dim"] == 7 and policy["state_dim"] == 5 and policy["pose_dim"] == 4


def test_lerobot_import_refuses_other_versions_and_missing_parts(tmp_path):
    root = tmp_path / "old"
    (root / "meta").mkdir(parents=True)
    (root / "meta" / "info.json").write_text(json.dumps({"codebase_version": "v2.1", "features": {}}))
    r = _ohil("import", "lerobot", root, "--out", tmp_path / "x.h5", ok=False)
    assert r.returncode == 2 and "v2.1" in r.stderr and "convert_dataset_v21_to_v30" in r.stderr
    r = _ohil("import", "lerobot", tmp_path / "nothing", "--out", tmp_path / "x.h5", ok=False)
    assert r.returncode == 2 and "meta/info.json" in r.stderr
    write_independent_v3(tmp_path / "ok")
    (tmp_path / "ok" / "videos" / "observation.images.front" / "chunk-000" / "file-000.mp4").write_bytes(b"junk")
    r = _ohil("import", "lerobot", tmp_path / "ok", "--out", tmp_path / "x.h5", ok=False)
    assert r.returncode == 2 and "file-000.mp4" in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "x.h5").exists()


def test_lerobot_import_lists_segments_too_short_to_keep(tiny_compound, tmp_path):
    """A one-frame segment (a subtask_index blip) is skipped and named, not dropped silently."""
    import pyarrow.parquet as pq

    lr = tmp_path / "lr"
    _ohil("export", "lerobot", tiny_compound, "--out", lr, "--embodiment", "demonstrator")
    path = lr / "data" / "chunk-000" / "file-000.parquet"
    table = pq.read_table(path)
    sub = table.column("subtask_index").to_pylist()
    sub[3] = 99  # frame 3 alone in a subtask of its own
    table = table.set_column(table.column_names.index("subtask_index"), "subtask_index", [sub])
    pq.write_table(table, path)
    from ohil.data.lerobot_read import import_lerobot

    summary = import_lerobot(lr, tmp_path / "back.h5", (32, 32))
    assert any("[3, 4)" in s["path"] and "1 frame" in s["reason"] for s in summary["skipped"]), summary["skipped"]
    # The import's own output validates (imported demos carry no simulator task).
    from ohil.data.inspect import validate

    assert validate(tmp_path / "back.h5")["demos"] == summary["demos"]


def test_an_imported_lerobot_set_exports_at_its_own_fps_and_robot_type(tmp_path):
    """Re-exporting an imported store keeps the source's fps and robot_type (issue 24: it wrote
    the simulator's 40 fps and "sawyer", so time ran 2.67x too fast)."""
    root = tmp_path / "their_robot"
    write_independent_v3(root, fps=15)
    back = tmp_path / "theirs.h5"
    _ohil("import", "lerobot", root, "--out", back, "--image-size", "32", "--valid-fraction", "0")
    again = tmp_path / "again"
    _ohil("export", "lerobot", back, "--out", again)
    info = json.loads((again / "meta" / "info.json").read_text())
    assert info["fps"] == 15 and info["robot_type"] == "test_arm", info
    assert info["features"]["observation.images.image"]["info"]["video.fps"] == 15


def test_full_chroma_export_keeps_colours_that_420_loses(tmp_path):
    """yuv444p (--pix-fmt) keeps every pixel's colour at crf 0; yuv420p, the default, halves chroma."""
    from ohil.data.lerobot_write import LeRobotEpisode, write_lerobot
    from ohil.video import read_frames

    rng = np.random.default_rng(0)
    images = rng.integers(0, 256, (6, 32, 32, 3)).astype(np.uint8)
    ep = LeRobotEpisode(images, "t", ["t"] * 6, np.zeros((6, 4), np.float32), np.zeros((6, 4), np.float32))
    err = {}
    for fmt in ("yuv420p", "yuv444p"):
        out = tmp_path / fmt
        write_lerobot([ep], out, fps=10, crf=0, pix_fmt=fmt)
        info = json.loads((out / "meta" / "info.json").read_text())
        assert info["features"]["observation.images.image"]["info"]["video.pix_fmt"] == fmt
        video = next((out / "videos").rglob("*.mp4"))
        err[fmt] = np.abs(read_frames(video).astype(float) - images).mean()
    assert err["yuv444p"] < 2 < err["yuv420p"], err


def test_import_never_holds_out_a_subtask_that_cannot_serve(tmp_path):
    """Validation needs subtasks of >= 2 robot demos (one to adapt on, one to score): a subtask
    with one demo is never held out (issue 24: with 2 tasks, --valid-fraction 0.1 held out a
    1-demo subtask and `train daml` stopped)."""
    root = tmp_path / "their_robot"
    write_independent_v3(root, episodes=5, tasks=3)  # task 2 has one demo, tasks 0 and 1 two each
    for seed in range(4):
        out = tmp_path / f"theirs{seed}.h5"
        _ohil("import", "lerobot", root, "--out", out, "--image-size", "32", "--seed", str(seed))
        with h5py.File(out) as f:
            held = {f["data"][n.decode()].attrs["subtask_name"] for n in f["mask/valid"][()]}
        assert held and "task number 2" not in held, held


def test_a_split_without_usable_subtasks_says_so(tmp_path):
    import pytest

    from ohil.data.dataset import MetaBatchSampler, PrimitiveDataset

    root = tmp_path / "their_robot"
    write_independent_v3(root, episodes=3, tasks=3)  # one demo each: nothing can serve
    out = tmp_path / "theirs.h5"
    _ohil("import", "lerobot", root, "--out", out, "--image-size", "32")
    with pytest.raises(ValueError) as info:
        MetaBatchSampler(PrimitiveDataset(out), 2, "robot", frames=4, split="train")
    message = str(info.value)
    assert "training" in message and ">= 2 robot demos" in message and "--valid-fraction 0" in message, message


def test_import_takes_an_explicit_primitive_kind_per_task_string(tmp_path):
    """The kind is guessed from a task string's first word ("push the blue block" is push);
    --primitive "TASK=KIND" says it outright, and a mapping that names no task is refused."""
    root = tmp_path / "their_robot"
    write_independent_v3(root)
    out = tmp_path / "theirs.h5"
    _ohil("import", "lerobot", root, "--out", out, "--image-size", "32", "--primitive", "task number 0=push")
    with h5py.File(out) as f:
        kinds = {g.attrs["subtask_name"]: g.attrs["primitive"] for g in f["data"].values()}
    assert kinds == {"task number 0": "push", "task number 1": "unknown"}, kinds
    r = _ohil("import", "lerobot", root, "--out", tmp_path / "x.h5", "--primitive", "task numbr 0=push", ok=False)
    assert r.returncode == 2 and "matches no task" in r.stderr and "task number 0" in r.stderr, r.stderr
    r = _ohil("import", "lerobot", root, "--out", tmp_path / "y.h5", "--primitive", "task number 0=grasp", ok=False)
    assert r.returncode == 2 and "pick-place" in r.stderr, r.stderr


class _TheirArm:
    """A stand-in for a user's own Gymnasium env: a 7-D arm whose camera shows a colour that
    follows the commanded actions; it records every action it is given."""

    def __init__(self, size=(32, 32), state_dim=5, action_dim=7, limit=200):
        import gymnasium as gym

        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, (*size, 3), np.uint8),
                "state": gym.spaces.Box(-np.inf, np.inf, (state_dim,), np.float32),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (action_dim,), np.float32)
        self.size, self.state_dim, self.limit, self.actions = size, state_dim, limit, []

    def _obs(self):
        level = 40 + 10 * (len(self.actions) % 12)
        return {"image": np.full((*self.size, 3), level, np.uint8), "state": np.zeros(self.state_dim, np.float32)}

    def reset(self, seed=None, options=None):
        self.actions = []
        return self._obs(), {}

    def step(self, action):
        assert self.action_space.contains(np.clip(np.asarray(action, np.float32), -1, 1))
        self.actions.append(np.asarray(action))
        return self._obs(), 0.0, False, len(self.actions) >= self.limit, {"success": False}


def test_a_users_own_robot_from_import_to_a_composed_run(tmp_path):
    """The path of docs/own-data.md for a user with their own robot: import their LeRobot
    set, train a phase predictor and DAML on it, then compose from one long demonstration
    (two of their episodes back to back) on their own Gymnasium env through `Composer`."""
    from ohil.compose import Composer
    from ohil.errors import UserError

    root = tmp_path / "their_robot"
    lengths, _, _ = write_independent_v3(root)
    data = tmp_path / "theirs.h5"
    _ohil("import", "lerobot", root, "--out", data, "--image-size", "32", "--valid-fraction", "0")
    common = ("--data", data, "--preset", "tiny", "--steps", 3, "--threads", 1)
    _ohil("train", "phase", "--embodiment", "robot", "--out", tmp_path / "phase", *common)
    _ohil("train", "daml", "--demo-embodiment", "robot", "--inner-loss", "bc", "--out", tmp_path / "daml", *common)

    with h5py.File(data) as f:
        first, second = (f["data"][n] for n in sorted(f["data"])[:2])
        demo = {
            k: np.concatenate([g[path][()] for g in (first, second)])
            for k, path in (("image", "obs/image"), ("state", "obs/state"), ("action", "actions"))
        }
    composer = Composer.load(tmp_path / "daml", robot_phase=tmp_path / "phase")
    env = _TheirArm()
    obs, _ = env.reset()
    result = composer.run(env, obs, demo, "robot", eps=0.05, budget_multiple=2.0)

    t = len(demo["image"])
    assert result.segments and result.segments[0][0] == 0 and result.segments[-1][1] == t
    assert all(s < e for s, e in result.segments)
    budget = composer.budget("robot", 2.0)
    assert len(env.actions) == result.switch_steps[-1] <= sum(budget(e - s) for s, e in result.segments)
    assert all(a.shape == (7,) and np.isfinite(a).all() for a in env.actions)
    assert len(result.robot_phases) == len(result.switch_steps) and not result.success

    with pytest.raises(UserError, match="demonstrator"):
        composer.run(env, env.reset()[0], demo, "demonstrator")
    with pytest.raises(UserError, match="state and action"):
        composer.adapter({"image": demo["image"]})
    with pytest.raises(UserError, match="--embodiment demonstrator"):
        Composer.load(tmp_path / "daml", robot_phase=tmp_path / "phase", demonstrator_phase=tmp_path / "phase")

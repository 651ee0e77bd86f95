"""Segmenting videos to files (``ohil segment``) and measuring segmentation quality
(``ohil evaluate segmentation``) against the true primitive boundaries."""

from __future__ import annotations

import json
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ohil.data import store
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.segment import IndexedStream, Segmentation, segment, with_min_tail

EPS_GRID = (0.01, 0.02, 0.03, 0.05, 0.08, 0.12)


@dataclass
class Video:
    frames: np.ndarray
    true_segments: list[tuple[int, int]] | None
    label: str


def load_video(source: str | Path, demo: str | None, image_size: tuple[int, int]) -> Video:
    """Frames of a compound demo in a store (``--demo task_000003/demonstrator``), a video
    file or a folder of frames, fitted to ``image_size`` (centre crop, then area resize)."""
    from ohil.video import fit_frames, read_frames

    source = Path(source)
    if source.suffix == ".h5":
        demo = demo or "task_000000/demonstrator"
        with store.open_store(source) as f:
            if demo not in f["data"]:
                raise DataError(f"{source}: no demo {demo!r} (try task_000000/demonstrator or task_000000/robot)")
            g = f["data"][demo]
            frames = g["obs/image"][()]
            truth = [tuple(b) for b in json.loads(g.attrs["boundaries"])] if "boundaries" in g.attrs else None
        return Video(fit_frames(frames, image_size), truth, f"{source.name}:{demo}")
    return Video(fit_frames(read_frames(source), image_size), None, source.name)


class TimeOnlyPhase:
    """Baseline phase predictor: (frames since reset) / (mean training primitive length)."""

    def __init__(self, mean_length: float):
        self.mean_length = float(mean_length)
        self.t = 0

    def reset(self) -> None:
        self.t = 0

    def step(self, frame) -> float:
        self.t += 1
        return self.t / self.mean_length


def plot_segmentation(result: Segmentation, truth: list[tuple[int, int]] | None, path: Path, title: str = "") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 3), dpi=100)
    ax.plot(result.phases, color="tab:blue", label="predicted phase")
    ax.axhline(1 - result.eps, color="tab:gray", ls="--", lw=1, label=f"1 - eps ({1 - result.eps:.2f})")
    for k, b in enumerate(result.boundaries):
        ax.axvline(b - 0.5, color="tab:red", lw=1.5, label="predicted boundary" if k == 0 else None)
    if truth:
        for k, (_, end) in enumerate(truth[:-1]):
            ax.axvline(end - 0.5, color="tab:green", ls=":", lw=2, label="true boundary" if k == 0 else None)
    ax.set_xlabel("frame")
    ax.set_ylabel("phase")
    ax.set_ylim(-0.05, 1.15)
    ax.set_title(title, fontsize=9)
    ax.legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    tmp = path.with_name(f".{path.name}.tmp.png")
    fig.savefig(tmp)
    plt.close(fig)
    tmp.replace(path)


def segment_to_dir(
    source, phase_run, out: Path, eps: float | None = None, demo: str | None = None, min_tail: int | None = None
) -> dict:
    """Segment one video and write ``segments.json``, ``phase.png`` and one strip per segment.

    ``eps``, ``min_tail`` None: the predictor's calibrated values (the paper's 0.03 and 1
    if it was never calibrated).
    Only the frames are read: a store's boundaries are copied to the output for comparison."""
    from ohil.config import save_json
    from ohil.models.phase import load_phase_predictor
    from ohil.provenance import provenance
    from ohil.video import write_frames

    predictor = load_phase_predictor(phase_run)
    eps = predictor.eps if eps is None else eps
    min_tail = predictor.min_tail if min_tail is None else min_tail
    video = load_video(source, demo, predictor.config.image_size)
    with torch.no_grad():
        result = segment(predictor, video.frames, eps, min_tail=min_tail)
    out.mkdir(parents=True, exist_ok=True)
    plot_segmentation(result, video.true_segments, out / "phase.png", f"{video.label} (eps {eps})")
    strips = []
    for k, (s, e) in enumerate(result.segments):
        path = write_frames(out / f"segment_{k:02d}.png", video.frames[s:e])
        strips.append(str(path))
    summary = {
        **provenance(None),
        "input": video.label,
        "phase_predictor": predictor.checkpoint_path,
        "eps": eps,
        "min_tail": min_tail,
        "segments": result.segments,
        "boundaries": result.boundaries,
        "true_segments": video.true_segments,
        "phases": [round(float(p), 4) for p in result.phases],
        "strips": strips,
    }
    save_json(out / "segments.json", summary)
    return summary


# ------------------------------------------------------------------ measured quality
Segmenter = Callable[[Video], list[int]]
"""A video -> its predicted boundaries (end frame, exclusive, of every segment but the last)."""


def boundary_errors(pred: list[int], true: list[int]) -> list[int]:
    """|predicted - true| per true boundary: in order when the counts agree (the k-th
    predicted boundary against the k-th true one), else each true boundary against its
    nearest prediction (an error of 10**6 when nothing was predicted)."""
    if not true:
        return []
    if not pred:
        return [10**6] * len(true)
    if len(pred) == len(true):
        return [abs(int(p) - int(t)) for p, t in zip(sorted(pred), sorted(true), strict=True)]
    return [int(min(abs(p - t) for p in pred)) for t in true]


def true_boundaries(video: Video) -> list[int]:
    return [end for _, end in video.true_segments[:-1]]


def score_videos(segmenter: Segmenter, videos: list[Video]) -> dict:
    """Right-count share, and boundary errors over the right-count videos."""
    right, errors, per_video = 0, [], []
    for v in videos:
        pred, true_b = segmenter(v), true_boundaries(v)
        ok = len(pred) == len(true_b)
        right += ok
        if ok:
            errors += boundary_errors(pred, true_b)
        per_video.append({"video": v.label, "right_count": ok, "predicted": list(pred), "true": true_b})
    return {
        "videos": len(videos),
        "right_count_share": right / max(1, len(videos)),
        "mean_boundary_error_frames": float(np.mean(errors)) if errors else None,
        "worst_boundary_error_frames": int(max(errors)) if errors else None,
        "per_video": per_video,
    }


def choose(
    make: Callable[..., Segmenter], grid: list[dict], videos: list[Video], desc: str | None = None
) -> tuple[dict, list[dict]]:
    """The parameters of ``grid`` whose segmenter gets the most right counts on ``videos``,
    ties broken by the lower mean boundary error, then by the grid's order."""
    from ohil.progress import tqdm

    rows = []
    for params in tqdm(grid, desc=desc or "choose on validation", unit="setting", disable=desc is None):
        s = score_videos(make(**params), videos)
        rows.append({**params, **{k: s[k] for k in ("right_count_share", "mean_boundary_error_frames")}})
    best = min(
        range(len(rows)),
        key=lambda i: (-rows[i]["right_count_share"], rows[i]["mean_boundary_error_frames"] or 1e9, i),
    )
    return dict(grid[best]), rows


# ------------------------------------------------------------------ the segmenters
class FeatureMemo:
    """Per-frame features of each video under one predictor, computed once. Keyed by the
    video object's id, it keeps each video it has seen alive: a freed video's id may be reused
    by the next one loaded (one suite's videos after another's), which would otherwise be handed
    the freed video's features."""

    def __init__(self, predictor):
        self.predictor = predictor
        self._memo: dict[int, tuple[Video, torch.Tensor]] = {}

    def __call__(self, video: Video) -> torch.Tensor:
        key = id(video)
        if key not in self._memo:
            self._memo[key] = (video, self.predictor.frame_features(video.frames))
        return self._memo[key][1]


def phase_segmenter(predictor, memo: FeatureMemo | None = None) -> Callable[..., Segmenter]:
    """``make(eps, min_tail)`` for a learned phase predictor (Algorithm 1's segmentation)."""
    memo = memo or FeatureMemo(predictor)

    streams: dict[tuple[int, float], Segmentation] = {}

    def make(eps: float, min_tail: int = 1) -> Segmenter:
        def run(video: Video) -> list[int]:
            key = (id(video), eps)  # unique: the memo keeps every video it has seen alive
            if key not in streams:  # the stream depends on eps only; min_tail just merges a tail
                feats = memo(video)
                with torch.no_grad():
                    # The same phases as feeding the frames: the encoder has no memory.
                    stream = IndexedStream(lambda i, f=feats: predictor.step_features(f[i]), predictor.reset)
                    streams[key] = segment(stream, range(len(feats)), eps)
            return [end for _, end in with_min_tail(streams[key], min_tail)[:-1]]

        return run

    return make


def time_only_segmenter(mean_length: float) -> Callable[..., Segmenter]:
    """``make(eps, min_tail)`` for the time-only baseline (phase = frames since reset / mean length)."""

    def make(eps: float, min_tail: int = 1) -> Segmenter:
        return lambda video: segment(TimeOnlyPhase(mean_length), video.frames, eps, min_tail=min_tail).boundaries

    return make


def uvd_boundaries(features: np.ndarray, smooth: int = 1, min_interval: int = 1) -> list[int]:
    """Training-free decomposition in the manner of UVD (Zhang et al., ICRA 2024).

    From the last frame as the goal, walk back while the (moving-average smoothed)
    embedding distance to the goal keeps rising; where it stops rising (a local maximum,
    at least ``min_interval`` frames before the goal) the previous primitive ended: that
    frame becomes the next goal. Offline: it reads the whole video.
    """
    x = np.asarray(features, np.float64)
    x = x / np.maximum(np.linalg.norm(x, axis=1, keepdims=True), 1e-8)
    kernel = np.ones(max(1, smooth)) / max(1, smooth)
    bounds, goal = [], len(x) - 1
    while goal > 0:
        d = np.linalg.norm(x[: goal + 1] - x[goal], axis=1)
        if smooth > 1:
            d = np.convolve(np.pad(d, (smooth // 2, smooth - 1 - smooth // 2), mode="edge"), kernel, mode="valid")
        t = goal - 1
        while t > 0 and (goal - t < min_interval or d[t - 1] >= d[t]):
            t -= 1
        if t <= 0:
            break
        bounds.append(t + 1)  # frame t is the earlier primitive's last frame
        goal = t
    return sorted(bounds)


def uvd_segmenter(memo: FeatureMemo, mean_length: float) -> Callable[..., Segmenter]:
    """``make(smooth, min_interval)`` for the UVD-style baseline over a body's features;
    ``min_interval`` is a share of the mean training primitive length (which the robot knows)."""

    def make(smooth: int, min_interval: float) -> Segmenter:
        frames = max(1, round(min_interval * mean_length))
        return lambda video: uvd_boundaries(memo(video).numpy(), smooth, frames)

    return make


UVD_GRID = [{"smooth": s, "min_interval": m} for s in (1, 5, 9, 15) for m in (0.25, 0.5, 0.75, 0.9)]
"""Smoothing window (frames) x minimum interval (share of the mean training primitive length)."""
MIN_TAILS = (1, 4, 8)
"""Final tails shorter than this join the last segment (a video that ends a few frames
after the predictor's crossing ends the same primitive)."""
EPS_ROWS = [{"eps": e, "min_tail": m} for e in EPS_GRID for m in MIN_TAILS]


def phase_mse(predictor, primitive_data: Path, embodiment: str, max_demos: int = 200) -> float:
    from ohil.data.dataset import PrimitiveDataset
    from ohil.models.images import images_to_tensor

    ds = PrimitiveDataset(primitive_data)
    names = ds.demo_names("train", embodiment) + ds.demo_names("valid", embodiment)
    total, count = 0.0, 0
    for name in names[:max_demos]:
        d = ds.read(name)
        if isinstance(predictor, TimeOnlyPhase):
            pred = np.arange(1, len(d["phase"]) + 1) / predictor.mean_length
        else:
            with torch.no_grad():
                pred = predictor(images_to_tensor(d["image"])[None])[0].numpy()
        total += float(((pred - d["phase"]) ** 2).sum())
        count += len(pred)
    return total / count


def load_compound_videos(paths: list[Path], embodiment: str, image_size) -> list[Video]:
    videos = []
    for path in paths:
        with store.open_store(path, kind="compound") as f:
            names = sorted(f["data"])
        videos += [load_video(path, f"{n}/{embodiment}", image_size) for n in names]
    return videos


def _summary(s: dict, params: dict) -> dict:
    return {**params, **s}


def calibrate_phase(run: str | Path, validation: list[Path]) -> dict:
    """Choose a phase predictor's eps on validation compound videos of its embodiment and
    store it in its checkpoint (``config.calibration``), which ``ohil segment`` and
    ``ohil evaluate compound`` then use by default."""
    from ohil.checkpoints import atomic_save, load_checkpoint
    from ohil.models.phase import load_phase_predictor
    from ohil.provenance import provenance

    predictor = load_phase_predictor(run)
    videos = load_compound_videos(validation, predictor.embodiment, predictor.config.image_size)
    for path in validation:
        with store.open_store(path, kind="compound") as f:
            if str(store.root_attr(f, "texture_split")) == "test":
                raise UserError(f"{path}: held-out (test) textures; calibrate on a --split validation store")
    if not videos:
        raise DataError(f"{validation}: no compound videos to calibrate on")
    chosen, rows = choose(phase_segmenter(predictor), EPS_ROWS, videos, desc="calibrate eps")
    ckpt = load_checkpoint(predictor.checkpoint_path)
    path = Path(ckpt.pop("path"))
    best = next(r for r in rows if all(r[k] == v for k, v in chosen.items()))
    ckpt["config"]["calibration"] = {
        "eps": chosen["eps"],
        "min_tail": chosen["min_tail"],
        "grid": rows,
        "validation": [str(p) for p in validation],
        "videos": len(videos),
        "git_rev": provenance(None)["git_rev"],
    }
    atomic_save(ckpt, path)
    summary = {"checkpoint": str(path), "videos": len(videos), **best, "calibration": ckpt["config"]["calibration"]}
    if Path(run).is_dir():
        from ohil.config import save_json

        save_json(Path(run) / "calibration.json", summary)
    return summary


def evaluate_segmentation(
    runs: dict[str, str | Path],
    test_data: list[Path],
    validation_data: list[Path],
    primitive_test_data: Path | None,
) -> dict:
    """For each embodiment, on held-out compound videos of every suite: the learned
    predictor at the paper's eps 0.03 and at its eps chosen on validation videos (stored in
    its checkpoint by ``train phase --calibrate``, else chosen here the same way), beside
    the time-only and the UVD-style baselines, each tuned on the same validation videos."""
    from ohil.models.phase import load_phase_predictor

    out = {"eps_grid": list(EPS_GRID), "uvd_grid": UVD_GRID, "embodiments": {}}
    for embodiment, run in runs.items():
        predictor = load_phase_predictor(run)
        if predictor.embodiment != embodiment:
            raise UserError(f"{run} is a {predictor.embodiment} phase predictor, not a {embodiment} one")
        memo = FeatureMemo(predictor)
        methods = {
            "learned": (phase_segmenter(predictor, memo), EPS_ROWS),
            "time_only_baseline": (time_only_segmenter(predictor.mean_train_length), EPS_ROWS),
            "uvd_baseline": (uvd_segmenter(memo, predictor.mean_train_length), UVD_GRID),
        }
        size = predictor.config.image_size
        val = load_compound_videos(validation_data, embodiment, size)
        chosen, grids = {}, {}
        for name, (make, grid) in methods.items():
            chosen[name], grids[name] = choose(make, grid, val, desc=f"{embodiment} {name}: validation")
        calibration = predictor.calibration
        if calibration is not None:
            chosen["learned"] = {"eps": calibration["eps"], "min_tail": calibration["min_tail"]}
        suites = {}
        from ohil.progress import tqdm

        for path in tqdm(test_data, desc=f"{embodiment}: held-out suites", unit="suite"):
            videos = load_compound_videos([path], embodiment, size)
            with store.open_store(path, kind="compound") as f:
                suite = str(next(iter(f["data"].values())).attrs["suite"])
            paper = {"eps": 0.03, "min_tail": 1}
            rows = {"learned_eps_0.03": _summary(score_videos(methods["learned"][0](**paper), videos), paper)}
            for name, (make, _) in methods.items():
                rows[name] = _summary(score_videos(make(**chosen[name]), videos), chosen[name])
            suites[suite] = rows
        row = {
            "checkpoint": predictor.checkpoint_path,
            "chosen": chosen,
            "learned_eps_source": "checkpoint calibration" if calibration is not None else "chosen here",
            "validation_grids": grids,
            "mean_train_length": predictor.mean_train_length,
            "training_seconds": predictor.training_seconds,
            "suites": suites,
            "mean_over_suites": {
                name: {
                    "right_count_share": float(np.mean([r[name]["right_count_share"] for r in suites.values()])),
                    "mean_boundary_error_frames": _mean_or_none(
                        [r[name]["mean_boundary_error_frames"] for r in suites.values()]
                    ),
                }
                for name in ["learned_eps_0.03", *methods]
            },
        }
        if primitive_test_data is not None:
            row["held_out_phase_mse"] = {
                "learned": phase_mse(predictor, primitive_test_data, embodiment),
                "time_only_baseline": phase_mse(
                    TimeOnlyPhase(predictor.mean_train_length), primitive_test_data, embodiment
                ),
            }
        out["embodiments"][embodiment] = row
    return out


def _mean_or_none(values: list) -> float | None:
    values = [v for v in values if v is not None]
    return float(np.mean(values)) if values else None

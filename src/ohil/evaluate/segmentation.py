"""Segmenting videos to files (``ohil segment``) and measuring segmentation quality
(``ohil evaluate segmentation``) against the true primitive boundaries."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ohil.data import store
from ohil.data.store import DataError
from ohil.segment import Segmentation, segment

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


def segment_to_dir(source, phase_run, out: Path, eps: float = 0.03, demo: str | None = None, min_tail: int = 1) -> dict:
    """Segment one video and write ``segments.json``, ``phase.png`` and one strip per segment."""
    from ohil.config import save_json
    from ohil.models.phase import load_phase_predictor
    from ohil.provenance import provenance
    from ohil.video import write_frames

    predictor = load_phase_predictor(phase_run)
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
def boundary_errors(pred: list[int], true: list[int]) -> list[int]:
    """|predicted - true| per true boundary, matching each to the nearest prediction."""
    if not true:
        return []
    if not pred:
        return [10**6] * len(true)
    return [int(min(abs(p - t) for p in pred)) for t in true]


def score_videos(predictor, videos: list[Video], eps: float) -> dict:
    right, errors, worst, per_video = 0, [], 0, []
    for v in videos:
        with torch.no_grad():
            res = segment(predictor, v.frames, eps)
        true_b = [end for _, end in v.true_segments[:-1]]
        ok = len(res.segments) == len(v.true_segments)
        right += ok
        errs = boundary_errors(res.boundaries, true_b)
        if ok:
            errors += errs
            worst = max([worst, *errs])
        per_video.append({"video": v.label, "right_count": ok, "predicted": res.boundaries, "true": true_b})
    return {
        "videos": len(videos),
        "right_count_share": right / max(1, len(videos)),
        "mean_boundary_error_frames": float(np.mean(errors)) if errors else None,
        "worst_boundary_error_frames": int(worst) if errors else None,
        "per_video": per_video,
    }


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


def _choose_eps(predictor, videos: list[Video]) -> tuple[float, list[dict]]:
    rows = []
    for eps in EPS_GRID:
        s = score_videos(predictor, videos, eps)
        rows.append(
            {
                "eps": eps,
                "right_count_share": s["right_count_share"],
                "mean_boundary_error_frames": s["mean_boundary_error_frames"],
            }
        )
    best = max(rows, key=lambda r: (r["right_count_share"], -(r["mean_boundary_error_frames"] or 1e9)))
    return best["eps"], rows


def evaluate_segmentation(
    runs: dict[str, str | Path],
    test_data: list[Path],
    validation_data: list[Path],
    primitive_test_data: Path | None,
) -> dict:
    """For each embodiment: eps chosen on validation videos, then test-set segmentation and
    held-out phase MSE, for the learned predictor and the time-only baseline."""
    from ohil.models.phase import load_phase_predictor
    from ohil.train.loop import load_checkpoint

    out = {"eps_grid": list(EPS_GRID), "embodiments": {}}
    for embodiment, run in runs.items():
        predictor = load_phase_predictor(run)
        if predictor.embodiment != embodiment:
            raise ValueError(f"{run} is a {predictor.embodiment} phase predictor, not a {embodiment} one")
        mean_length = load_checkpoint(run)["config"]["task"]["mean_train_length"]
        baseline = TimeOnlyPhase(mean_length)
        size = predictor.config.image_size
        val = load_compound_videos(validation_data, embodiment, size)
        chosen, grid = _choose_eps(predictor, val)
        base_eps, base_grid = _choose_eps(baseline, val)
        suites = {}
        for path in test_data:
            videos = load_compound_videos([path], embodiment, size)
            with store.open_store(path, kind="compound") as f:
                suite = str(next(iter(f["data"].values())).attrs["suite"])
            suites[suite] = {
                "learned_eps_0.03": score_videos(predictor, videos, 0.03),
                "learned_chosen_eps": score_videos(predictor, videos, chosen),
                "time_only_baseline": score_videos(baseline, videos, base_eps),
            }
        row = {
            "checkpoint": predictor.checkpoint_path,
            "chosen_eps": chosen,
            "validation_grid": grid,
            "baseline_chosen_eps": base_eps,
            "baseline_validation_grid": base_grid,
            "mean_train_length": mean_length,
            "suites": suites,
        }
        if primitive_test_data is not None:
            row["held_out_phase_mse"] = {
                "learned": phase_mse(predictor, primitive_test_data, embodiment),
                "time_only_baseline": phase_mse(baseline, primitive_test_data, embodiment),
            }
        out["embodiments"][embodiment] = row
    return out

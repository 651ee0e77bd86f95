"""``ohil data info / validate / show``: look inside a data set and check it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ohil.data import store
from ohil.data.store import DataError


def info(path: str | Path) -> dict:
    """Counts, sizes, lengths and splits of a primitive or compound data set."""
    with store.open_store(path) as f:
        attrs = {k: store.root_attr(f, k) for k in f.attrs}
        out = {
            "path": str(path),
            "kind": attrs["kind"],
            "texture_split": attrs.get("texture_split"),
            "image_shape": attrs.get("image_shape"),
            "expert_failures": int(attrs.get("expert_failures", 0)),
            "size_mb": round(Path(path).stat().st_size / 2**20, 2),
            "command": attrs.get("command"),
            "git_rev": attrs.get("git_rev"),
            "seed": attrs.get("seed"),
        }
        if attrs["kind"] == "scenes":
            occupied = f["data/occupied"][()]
            out["scenes"] = int(len(occupied))
            out["frames"] = int(len(occupied))
            out["scenes_by_objects_in_bin"] = {
                str(n): int((occupied.sum(1) == n).sum()) for n in range(occupied.shape[1] + 1)
            }
            return out
        groups = list(f["data"].values())
        if attrs["kind"] == "primitives":
            by = {}
            for g in groups:
                key = f"{g.attrs['primitive']}/{g.attrs['embodiment']}"
                by.setdefault(key, []).append(int(g.attrs["length"]))
            out["demos"] = len(groups)
            out["subtasks"] = len({int(g.attrs["subtask"]) for g in groups})
            out["frames"] = int(sum(int(g.attrs["length"]) for g in groups))
            out["by_primitive_and_embodiment"] = {
                k: {"demos": len(v), "mean_length": float(np.mean(v)), "min": min(v), "max": max(v)}
                for k, v in sorted(by.items())
            }
            out["splits"] = {s: int(len(f["mask"][s])) for s in ("train", "valid") if "mask" in f and s in f["mask"]}
        else:
            out["tasks"] = len(groups)
            out["suites"] = sorted({str(g.attrs["suite"]) for g in groups})
            out["frames"] = int(sum(len(g[e]["phase"]) for g in groups for e in ("demonstrator", "robot")))
        return out


def validate(path: str | Path) -> dict:
    """Every check the loaders rely on; raises :class:`DataError` naming the first problem."""
    path = Path(path)
    with store.open_store(path) as f:
        kind = f.attrs["kind"]
    if kind == "scenes":
        _validate_scenes(path)
        return info(path)
    with store.open_store(path) as f:
        h, w, _ = store.root_attr(f, "image_shape")
        groups = f["data"]
        if not len(groups):
            raise DataError(f"{path}: the data set holds no demonstrations")
        for g in groups.values():
            episodes = [g[e] for e in ("demonstrator", "robot")] if kind == "compound" else [g]
            for ep in episodes:
                where = f"{path}: {ep.name}"
                for key in ("obs/image", "phase"):
                    if key not in ep:
                        raise DataError(f"{where} lacks {key}; regenerate the data")
                image, phase = ep["obs/image"], ep["phase"][()]
                if image.dtype != np.uint8 or image.shape[1:] != (h, w, 3):
                    raise DataError(
                        f"{where}: images are {image.shape[1:]} {image.dtype}, expected ({h}, {w}, 3) uint8"
                    )
                if len(phase) != len(image) or len(image) == 0:
                    raise DataError(f"{where}: {len(image)} images but {len(phase)} phase labels")
                if not np.all(np.isfinite(phase)) or np.any(phase <= 0) or np.any(phase > 1 + 1e-6):
                    raise DataError(f"{where}: phase labels outside (0, 1]")
                if "actions" in ep:
                    actions = ep["actions"][()]
                    if len(actions) != len(image) or not np.all(np.isfinite(actions)):
                        raise DataError(f"{where}: actions missing, misaligned or non-finite")
                if kind == "primitives":
                    t = len(phase)
                    if not np.allclose(phase, np.arange(1, t + 1) / t, atol=1e-5):
                        raise DataError(f"{where}: phase labels are not t/T")
        if kind == "primitives":
            train = {n.decode() for n in f["mask/train"][()]}
            valid = {n.decode() for n in f["mask/valid"][()]}
            missing = sorted((train | valid) - set(groups))
            if missing:
                raise DataError(
                    f"{path}: mask/train or mask/valid names {len(missing)} demo(s) the file does not hold "
                    f"(first: {missing[0]}); the file is inconsistent: regenerate it"
                )
            if train & valid:
                raise DataError(f"{path}: demos in both mask/train and mask/valid")
            sub = {
                s: {int(groups[n].attrs["subtask"]) for n in names} for s, names in (("train", train), ("valid", valid))
            }
            if sub["train"] & sub["valid"]:
                raise DataError(f"{path}: subtasks split across train and valid")
            if (train | valid) != set(groups):
                raise DataError(f"{path}: masks do not cover every demo")
            split = f.attrs.get("texture_split")
            for n in groups:
                if "task" not in groups[n].attrs:
                    continue  # imported demos (videos, LeRobot) carry no simulator task: no texture split
                if _outside_split(groups[n].attrs["task"], split):
                    raise DataError(f"{path}: demo {n} uses textures outside the {split!r} split")
    return info(path)


def _validate_scenes(path: Path) -> None:
    from ohil.data.scenes import read_scenes

    scenes = read_scenes(path)
    image = scenes["image"]
    if image.dtype != np.uint8 or image.ndim != 4 or image.shape[-1] != 3:
        raise DataError(f"{path}: images are {image.shape[1:]} {image.dtype}, expected (H, W, 3) uint8")
    if not all(np.all(np.isfinite(scenes[k])) for k in ("state", "descriptor", "centre")):
        raise DataError(f"{path}: non-finite states, descriptors or centres; regenerate it")
    with store.open_store(path) as f:
        for i, text in enumerate(f["data/task"][()]):
            if _outside_split(text, scenes["texture_split"]):
                raise DataError(f"{path}: scene {i} uses textures outside the {scenes['texture_split']!r} split")


def _outside_split(task_json: str, split: str) -> bool:
    """Whether a stored task (JSON) uses a texture outside the texture split ``split``."""
    from ohil.sim.textures import split_of

    task = json.loads(task_json)
    ids = [o["texture"] for o in task["objects"]] + list(task["receptacle_textures"])
    return any(split_of(t) != split for t in ids)


def show(path: str | Path, demo: str, out: str | Path, size: int = 128) -> Path:
    """Write a demo as a GIF or PNG strip with its phase drawn as a bar along the bottom."""
    from ohil.video import write_frames

    with store.open_store(path) as f:
        groups = f["data"]
        if demo.isdigit():
            demo = sorted(groups)[int(demo)] if int(demo) < len(groups) else demo
        if "/" in demo:
            top, emb = demo.split("/", 1)
            g = groups[top][emb] if top in groups and emb in groups[top] else None
        else:
            g = groups.get(demo)
        if g is None or "obs" not in g:
            raise DataError(f"{path}: no demo {demo!r}; `ohil data info {path}` lists them (e.g. demo_000000)")
        images, phase = g["obs/image"][()], g["phase"][()]
    scale = max(1, size // images.shape[1])
    frames = np.repeat(np.repeat(images, scale, axis=1), scale, axis=2)
    bar = max(2, frames.shape[1] // 16)
    for t, p in enumerate(phase):
        frames[t, -bar:] = (40, 40, 40)
        frames[t, -bar:, : int(round(p * frames.shape[2]))] = (255, 200, 0)
    return write_frames(out, frames)


def render_expert_episode(env_name: str, embodiment: str, seed: int, out: Path, size: int, split: str) -> dict:
    """Run the scripted expert once in ``env_name`` and write its frames to ``out`` (GIF, MP4 or PNG strip)."""
    from ohil import sim
    from ohil.experts import run_expert
    from ohil.video import write_frames

    env = sim.make(env_name, embodiment=embodiment, image_size=(size, size), texture_split=split)
    try:
        ep = run_expert(env, seed=seed)
    finally:
        env.close()
    write_frames(out, ep.images)
    return {
        "env": env_name,
        "embodiment": embodiment,
        "seed": seed,
        "success": ep.success,
        "frames": len(ep.images),
        "boundaries": ep.boundaries,
        "out": str(out),
    }

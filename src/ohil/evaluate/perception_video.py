"""What the perception saw during a rollout, as a GIF: its heat map over each frame, with the
estimated positions (crosses) and the true ones (circles) drawn through the camera.

The true positions come from the simulator and are drawn to score, never given to the policy.
Colours: the target object red, the receptacle yellow, the goal cyan. The heat map shown is
the one the controller is using: the target's during the reach (before the first gripper
close), then the receptacle's; the goal's on a push.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw

SCALE = 4
COLOURS = {"object": (255, 60, 60), "receptacle": (255, 220, 0), "goal": (0, 230, 255)}


def _points(learner, vector: np.ndarray) -> dict[str, np.ndarray]:
    """Image positions (u, v) of an (8,) privileged-layout vector's object, receptacle and goal."""
    p = learner.perception
    v = torch.as_tensor(vector, dtype=torch.float32)
    ctx_z = float(p.config.receptacle_z)
    world = torch.stack(
        [v[0:3], torch.cat([v[3:5], torch.tensor([ctx_z])]), torch.cat([v[5:7], torch.tensor([ctx_z])])]
    )
    uv = p.project(world).numpy()
    push = vector[7] > 0.5
    names = ("receptacle", "goal") if push else ("object", "receptacle")
    return {n: uv[("object", "receptacle", "goal").index(n)] for n in names}


def perception_frame(frame: np.ndarray, seen: dict, learner, reaching: bool) -> np.ndarray:
    """One upscaled frame with the active heat map and the estimated and true points."""
    h, w = frame.shape[:2]
    push = seen["truth"][7] > 0.5
    channel = 2 if push else (0 if reaching else 1)
    heat = seen["heatmaps"][channel]
    heat = heat / max(float(heat.max()), 1e-9)
    heat = np.kron(heat, np.ones((SCALE * h // heat.shape[0], SCALE * w // heat.shape[1])))
    img = np.kron(frame, np.ones((SCALE, SCALE, 1), np.uint8)).astype(np.float32)
    alpha = 0.6 * heat[..., None]
    img = img * (1 - alpha) + np.array([255.0, 0.0, 255.0]) * alpha
    pil = Image.fromarray(img.clip(0, 255).astype(np.uint8))
    draw = ImageDraw.Draw(pil)
    if "crop_centres" in seen and channel < len(seen["crop_centres"]):  # the second look's crop (white)
        half = learner.perception.config.refine
        x, y = seen["crop_centres"][channel] * SCALE
        r = half * SCALE
        draw.rectangle([x - r, y - r, x + r, y + r], outline=(255, 255, 255), width=1)
    for (name, uv), (_, true_uv) in zip(
        _points(learner, seen["estimate"]).items(), _points(learner, seen["truth"]).items(), strict=True
    ):
        c = COLOURS[name]
        x, y = uv * SCALE
        draw.line([x - 5, y - 5, x + 5, y + 5], fill=c, width=2)
        draw.line([x - 5, y + 5, x + 5, y - 5], fill=c, width=2)
        x, y = true_uv * SCALE
        draw.ellipse([x - 5, y - 5, x + 5, y + 5], outline=c, width=2)
    return np.asarray(pil)


def write_perception_gif(path: Path, frames: list[np.ndarray], seen: list[dict], learner) -> None:
    """The rollout's frames (one per step seen) with what the perception made of each."""
    from ohil.video import write_frames

    closes = [i for i, s in enumerate(seen) if s["grip"] > 0]
    first = closes[0] if closes else len(seen)
    out = [perception_frame(frames[i], s, learner, i < first) for i, s in enumerate(seen)]
    write_frames(path, np.asarray(out))


def write_understanding_png(path: Path, demo_images: np.ndarray, frame: np.ndarray, seen: dict, learner) -> None:
    """What a one-shot learner took from its demo: the demo's frames it reads (evenly spaced,
    first to last) beside the heat map that the adapted perception gives on the rollout's
    first frame, with its estimated (crosses) and true (circles) positions."""
    from ohil.models.demo_encoder import frame_indices
    from ohil.video import write_frames

    count = getattr(getattr(learner.config, "encoder", None), "frames", None) or getattr(
        learner.config, "demo_frames", 4
    )
    demo = np.asarray(demo_images)[frame_indices(len(demo_images), count)]
    demo = [np.kron(f, np.ones((SCALE, SCALE, 1), np.uint8)) for f in demo]
    rollout = perception_frame(frame, seen, learner, reaching=True)
    gap = np.full((rollout.shape[0], 8, 3), 255, np.uint8)  # a white bar between demo and rollout
    write_frames(path, np.concatenate([*demo, gap, rollout], axis=1)[None])

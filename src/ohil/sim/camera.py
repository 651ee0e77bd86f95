"""The fixed cameras as pinhole models: where a world point lands in the image, and back.

A robot knows its calibrated camera, so these numbers are test-time information, not
privileged state: the perception (``models/perception.py``) uses them to turn a heat map's
peak into a table position, and its training projects the simulator's privileged positions
to label heat maps. The numbers come from the compiled scene (MuJoCo's camera pose and
vertical field of view) and are kept as plain floats, so that the models need no MuJoCo.

>>> cam = camera_model("far")
>>> cam.project(np.array([[0.0, 0.65, 0.0]]), (64, 64))    # (u, v) pixels, v down from the top
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from functools import cache

import numpy as np


@dataclass(frozen=True)
class CameraModel:
    """A pinhole camera: position, orientation (rows: the camera's x right, y up and z
    backward axes in world coordinates, MuJoCo's convention) and vertical field of view."""

    pos: tuple[float, float, float]
    rot: tuple[tuple[float, float, float], ...]
    fovy: float
    """Vertical field of view in degrees."""

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> CameraModel:
        return cls(tuple(d["pos"]), tuple(tuple(r) for r in d["rot"]), float(d["fovy"]))

    def focal(self, size: tuple[int, int]) -> float:
        """Focal length in pixels for an image of ``size`` (height, width)."""
        return size[0] / 2 / np.tan(np.radians(self.fovy) / 2)

    def project(self, points: np.ndarray, size: tuple[int, int]) -> np.ndarray:
        """World points (..., 3) -> image positions (..., 2) as (u, v) pixels: u right from the
        left edge, v down from the top, pixel centres at half-integers."""
        p = (np.asarray(points, np.float64) - self.pos) @ np.asarray(self.rot).T
        f = self.focal(size)
        depth = -p[..., 2]
        return np.stack([size[1] / 2 + f * p[..., 0] / depth, size[0] / 2 - f * p[..., 1] / depth], -1)

    def back_project(self, uv: np.ndarray, size: tuple[int, int], z: np.ndarray | float) -> np.ndarray:
        """Image positions (..., 2) -> the world points (..., 3) on the horizontal plane at
        height ``z`` that they show (the inverse of :meth:`project` on that plane)."""
        uv = np.asarray(uv, np.float64)
        f = self.focal(size)
        ray_cam = np.stack(
            [(uv[..., 0] - size[1] / 2) / f, -(uv[..., 1] - size[0] / 2) / f, -np.ones(uv.shape[:-1])], -1
        )
        ray = ray_cam @ np.asarray(self.rot)
        t = (np.asarray(z) - self.pos[2]) / ray[..., 2]
        return np.asarray(self.pos) + t[..., None] * ray


@cache
def camera_model(name: str) -> CameraModel:
    """The scene's fixed camera ``name`` (``far`` or ``front``), read from the compiled model."""
    import mujoco

    from ohil.sim.scene import build_model

    model = build_model()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    cam = model.camera(name).id
    rot = data.cam_xmat[cam].reshape(3, 3).T  # xmat's columns are the camera axes
    return CameraModel(
        tuple(float(v) for v in data.cam_xpos[cam]),
        tuple(tuple(float(v) for v in r) for r in rot),
        float(model.cam_fovy[cam]),
    )

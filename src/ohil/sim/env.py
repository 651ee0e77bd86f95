"""The Gymnasium environment: one tabletop scene, any task of :mod:`ohil.sim.tasks`.

Observation: ``{"image": (H, W, 3) uint8, "state": (4,) float32}`` where the state is the
end-effector position (metres) and the gripper opening in [0, 1]. Action: ``(dx, dy, dz,
gripper)`` in [-1, 1]; the first three move the mocap target by ``action_scale`` metres
each, the last closes (+1) or opens (-1) the two fingers. Grasps hold by friction alone.

``info`` carries ``success`` (the whole task), ``primitive_index`` (how many primitives
are done, latched, in order), ``primitive_success`` (each primitive's check now),
``wrong_objects`` (non-target objects inside a receptacle) and ``phase``: the ground-truth
phase t/T of the step when the scripted expert chose its action (the expert's
time-parameterised plan knows T in advance, see :mod:`ohil.experts`), None otherwise: a
primitive driven by another policy has no true duration.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import mujoco
import numpy as np

from ohil.config import EnvConfig
from ohil.errors import UserError
from ohil.sim import scene, tasks
from ohil.sim.rendering import make_renderer
from ohil.sim.tasks import Placement, TaskSpec
from ohil.sim.textures import texture

TaskSampler = Callable[[np.random.Generator, str], TaskSpec]

_PARK_OBJECT = [(0.6, 0.3 + 0.1 * i) for i in range(scene.MAX_OBJECTS)]
_PARK_RECEPTACLE = {
    "bin": (scene.PARK_X, 0.86),
    "container0": (-scene.PARK_X, 0.45),
    "container1": (-scene.PARK_X, 0.7),
}
_RECEPTACLE = {"bin": scene.BIN, "container0": scene.CONTAINER, "container1": scene.CONTAINER}
_OBJECT_DENSITY = 600.0
_PARKED_SPEC = tasks.ObjectSpec("box", (0.022, 0.022, 0.025), 0)


class TabletopEnv(gym.Env):
    """Sawyer (or demonstrator) tabletop manipulation with bins, containers and objects."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 40}

    def __init__(self, sampler: TaskSampler, config: EnvConfig | None = None, render_mode: str | None = "rgb_array"):
        self.config = config or EnvConfig()
        if render_mode not in (None, "rgb_array"):
            raise UserError(f"render_mode {render_mode!r} is not supported; use 'rgb_array'")
        self.render_mode = render_mode
        self._sampler = sampler
        self.model = scene.build_model()
        self.data = mujoco.MjData(self.model)
        m = self.model
        self._mocap = m.body_mocapid[m.body("mocap").id]
        self._target_mocap = m.body_mocapid[m.body("bin_target").id]
        self._obj_qpos = [m.jnt_qposadr[m.joint(f"obj{i}_joint").id] for i in range(scene.MAX_OBJECTS)]
        self._obj_qvel = [m.jnt_dofadr[m.joint(f"obj{i}_joint").id] for i in range(scene.MAX_OBJECTS)]
        self._obj_geom = [m.geom(f"obj{i}_geom").id for i in range(scene.MAX_OBJECTS)]
        self._obj_body = [m.body(f"obj{i}").id for i in range(scene.MAX_OBJECTS)]
        self._rec_qpos = {n: m.jnt_qposadr[m.joint(f"{n}_x").id] for n in _RECEPTACLE}
        self._rec_home = {n: m.body(n).pos[:2].copy() for n in _RECEPTACLE}
        self._textures = [m.texture(f"tex_obj{i}").id for i in range(scene.MAX_OBJECTS)] + [
            m.texture(f"tex_{n}").id for n in _RECEPTACLE
        ]
        self._arm_qpos = slice(0, m.jnt_qposadr[m.joint("r_close").id])
        self._home_qpos = self._settle_home()
        self._renderers: dict[tuple[int, int], mujoco.Renderer] = {}
        self._scene_option = mujoco.MjvOption()
        self._scene_option.geomgroup[:] = 0
        visible = (0, 1, scene.ROBOT_GROUP if self.config.embodiment == "robot" else scene.DEMONSTRATOR_GROUP)
        for g in visible:
            self._scene_option.geomgroup[g] = 1
        self._scene_option.sitegroup[:] = 0
        h, w = self.config.image_size
        self.observation_space = gym.spaces.Dict(
            {
                "image": gym.spaces.Box(0, 255, (h, w, 3), np.uint8),
                "state": gym.spaces.Box(np.array([-1, -1, -1, 0], np.float32), np.array([1, 2, 1, 1], np.float32)),
            }
        )
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)
        self.task: TaskSpec | None = None
        self.placement: Placement | None = None
        self._start: dict[str, np.ndarray] = {}
        self._done_primitives = 0
        self._release: dict[int, np.ndarray] = {}
        self._steps = 0
        self.max_steps = 0

    # ----------------------------------------------------------------- set-up
    def _settle_home(self) -> np.ndarray:
        d = self.data
        mujoco.mj_resetData(self.model, d)
        self._park_all()
        for _ in range(60):
            d.mocap_pos[self._mocap] = scene.HAND_INIT
            d.mocap_quat[self._mocap] = [1, 0, 1, 0]
            d.ctrl[:] = [-1, 1]
            mujoco.mj_step(self.model, d, nstep=5)
        return d.qpos[self._arm_qpos].copy()

    def _park_all(self) -> None:
        for i in range(scene.MAX_OBJECTS):
            self._set_object(i, (*_PARK_OBJECT[i], 0.03), 0.0)
        for name in _RECEPTACLE:
            self._set_receptacle(name, _PARK_RECEPTACLE[name])
        self.data.mocap_pos[self._target_mocap] = [scene.PARK_X, 0.86, 0]

    def _set_object(self, i: int, pos, yaw: float) -> None:
        a = self._obj_qpos[i]
        self.data.qpos[a : a + 3] = pos
        self.data.qpos[a + 3 : a + 7] = [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
        self.data.qvel[self._obj_qvel[i] : self._obj_qvel[i] + 6] = 0

    def _set_receptacle(self, name: str, xy) -> None:
        a = self._rec_qpos[name]
        self.data.qpos[a : a + 2] = np.asarray(xy) - self._rec_home[name]

    def _apply_object_spec(self, i: int, spec: tasks.ObjectSpec) -> None:
        m, g, b = self.model, self._obj_geom[i], self._obj_body[i]
        sx, sy, sz = spec.half_size
        if spec.shape == "box":
            m.geom_type[g] = mujoco.mjtGeom.mjGEOM_BOX
            m.geom_size[g] = [sx, sy, sz]
            volume = 8 * sx * sy * sz
        else:
            m.geom_type[g] = mujoco.mjtGeom.mjGEOM_CYLINDER
            m.geom_size[g] = [sx, sz, 0]
            volume = 2 * np.pi * sx * sx * sz
        # Broad-phase bounds must match the new shape, or contacts are missed.
        m.geom_rbound[g] = np.linalg.norm([sx, sy, sz])
        m.geom_aabb[g] = [0, 0, 0, sx, sy, sz]
        mass = float(np.clip(_OBJECT_DENSITY * volume, 0.04, 0.15))
        m.body_mass[b] = mass
        m.body_inertia[b] = mass / 3 * np.array([sy**2 + sz**2, sx**2 + sz**2, sx**2 + sy**2])

    def _set_texture(self, slot: int, texture_id: int) -> None:
        m, t = self.model, self._textures[slot]
        img = texture(texture_id)
        w, h = m.tex_width[t], m.tex_height[t]
        a = m.tex_adr[t]
        m.tex_data[a : a + w * h * 3] = np.tile(img, (h // img.shape[0], w // img.shape[1], 1)).reshape(-1)
        for key, r in self._renderers.items():
            if key[0] != "segmentation":
                _upload_texture(r, m, t)

    # ----------------------------------------------------------------- gym API
    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None):
        """Start an episode.

        Args:
            seed: seeds the env's own generator (the only randomness it uses).
            options: ``task`` (a :class:`TaskSpec` to keep, e.g. for trials of one task) and
                ``placement`` (a :class:`Placement` to start from); each is sampled if absent.
        """
        super().reset(seed=seed)
        options = options or {}
        rng = self.np_random
        self.task = options.get("task") or self._sampler(rng, self.config.texture_split)
        self.placement = options.get("placement") or tasks.sample_placement(rng, self.task)
        self._place(self.task, self.placement)
        self._done_primitives = 0
        self._release = {}
        self._steps = 0
        self.max_steps = self.config.max_steps_per_primitive * len(self.task.primitives)
        return self._observation(), self._info()

    def _place(self, task: TaskSpec, p: Placement) -> None:
        m, d = self.model, self.data
        mujoco.mj_resetData(m, d)
        d.qpos[self._arm_qpos] = self._home_qpos
        self._park_all()
        for i in range(scene.MAX_OBJECTS):
            # Unused slots get a fixed shape too, so an episode never depends on the last one.
            spec = task.objects[i] if i < len(task.objects) else _PARKED_SPEC
            self._apply_object_spec(i, spec)
            self._set_texture(i, spec.texture)
        for k, tex in enumerate(task.receptacle_textures):
            self._set_texture(scene.MAX_OBJECTS + k, tex)
        for name, xy in p.receptacles.items():
            self._set_receptacle(name, xy)
        if p.bin_target is not None:
            d.mocap_pos[self._target_mocap] = [*p.bin_target, 0.0]
        holder = task.holder
        for i, spec in enumerate(task.objects):
            if i in p.inside:
                rec = _RECEPTACLE[holder]
                xy = p.receptacles[holder] + p.inside[i]
                self._set_object(i, (*xy, scene.FLOOR_THICKNESS + spec.half_size[2] + 0.002), p.objects[i, 2])
                del rec
            else:
                self._set_object(i, (*p.objects[i, :2], spec.half_size[2] + 0.001), p.objects[i, 2])
        mujoco.mj_forward(m, d)
        # Glide the hand from its home pose to the start, then let everything settle.
        start = np.clip(p.hand, scene.MOCAP_LOW, scene.MOCAP_HIGH)
        for k in range(1, 21):
            d.mocap_pos[self._mocap] = scene.HAND_INIT + (start - scene.HAND_INIT) * min(1.0, k / 14)
            d.mocap_quat[self._mocap] = [1, 0, 1, 0]
            d.ctrl[:] = [-1, 1]
            mujoco.mj_step(m, d, nstep=self.config.frame_skip)
        d.qvel[:] = 0
        mujoco.mj_forward(m, d)
        self._start = {n: self.receptacle_xy(n) for n in _RECEPTACLE}

    def step(self, action, *, render: bool = True):
        """One control step; ``render=False`` skips the image (it comes back black)."""
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (4,):
            raise UserError(f"action must have shape (4,) = (dx, dy, dz, gripper), got {action.shape}")
        if self.task is None:
            raise RuntimeError("call reset() before step()")
        if not np.all(np.isfinite(action)):
            raise UserError(f"action has non-finite values: {action}")
        a = np.clip(action, -1.0, 1.0)
        d = self.data
        d.mocap_pos[self._mocap] = np.clip(
            d.mocap_pos[self._mocap] + a[:3] * self.config.action_scale, scene.MOCAP_LOW, scene.MOCAP_HIGH
        )
        d.mocap_quat[self._mocap] = [1, 0, 1, 0]
        d.ctrl[:] = [a[3], -a[3]]
        mujoco.mj_step(self.model, d, nstep=self.config.frame_skip)
        self._steps += 1
        unstable = not np.all(np.isfinite(d.qpos))
        info = self._info()
        info["unstable"] = unstable
        truncated = unstable or self._steps >= self.max_steps
        obs = self._observation() if render and not unstable else self._blank_observation(keep_state=not unstable)
        return obs, float(info["success"]), False, truncated, info

    def render(self):
        size = self.config.render_size or self.config.image_size
        return self.render_image(size)

    def close(self) -> None:
        for r in self._renderers.values():
            r.close()
        self._renderers.clear()

    # ----------------------------------------------------------------- observation
    def render_image(self, size: tuple[int, int]) -> np.ndarray:
        """An RGB frame of the fixed camera at ``(height, width)``."""
        r = self._renderers.get(tuple(size))
        if r is None:
            r = make_renderer(self.model, *size)
            for t in self._textures:
                _upload_texture(r, self.model, t)
            self._renderers[tuple(size)] = r
        r.update_scene(self.data, camera=self.config.camera, scene_option=self._scene_option)
        return r.render()

    def segmentation(self, size: tuple[int, int], hide_embodiment: bool = False) -> np.ndarray:
        """(H, W) int32 geom id seen at each pixel of the fixed camera (-1: none).

        With ``hide_embodiment`` the arm (or the demonstrator's hand) is left out, so the
        objects appear as they would unoccluded (see :mod:`ohil.sim.visibility`).
        """
        key = ("segmentation", *size)
        r = self._renderers.get(key)
        if r is None:
            r = make_renderer(self.model, *size)
            r.enable_segmentation_rendering()
            self._renderers[key] = r
        option = mujoco.MjvOption()
        option.geomgroup[:] = self._scene_option.geomgroup
        option.sitegroup[:] = 0
        if hide_embodiment:
            option.geomgroup[scene.ROBOT_GROUP] = option.geomgroup[scene.DEMONSTRATOR_GROUP] = 0
        r.update_scene(self.data, camera=self.config.camera, scene_option=option)
        seg = r.render()
        return np.where(seg[..., 1] == int(mujoco.mjtObj.mjOBJ_GEOM), seg[..., 0], -1).astype(np.int32)

    def privileged_state(self, k: int | None = None, release: bool = False) -> np.ndarray:
        """(8,) float32 privileged state for primitive ``k`` (default: the first not done).

        ``[object xyz, receptacle xy, goal xy, is_push]``: the pick's target object (zeros for
        a push), the receptacle it goes into (or the one to push), and where that receptacle
        must end (itself for a pick; the bin's marker, or 10 cm to the left of a container's
        start (its success shift), for a push). What the oracle-state rung of the ladder reads; never an input
        of the visual policies.

        ``release``: a pick's receptacle and goal are its :meth:`release_point` as it stood
        when the pick became the primitive to do (the episode's start for the first), not the
        receptacle's centre: the spot the expert drops the object on, which the centre does not
        say once something is inside.
        """
        task = self.task
        k = min(self._done_primitives, len(task.primitives) - 1) if k is None else k
        p = task.primitives[k]
        rec = self.receptacle_xy(p.receptacle)
        if p.kind == "pick-place":
            if release:
                if k not in self._release:  # asked before the pick started (a k ahead of the env)
                    self._release[k] = self.release_point(p.receptacle)
                rec = self._release[k]
            obj, goal, push = self.object_pos(p.obj), rec, 0.0
        elif p.displaced_goal:
            obj, goal, push = np.zeros(3), self._start[p.receptacle] - [tasks.CONTAINER_SUCCESS_SHIFT, 0.0], 1.0
        else:
            obj, goal, push = np.zeros(3), self.bin_target(), 1.0
        return np.r_[obj, rec, goal, push].astype(np.float32)

    def object_geom(self, i: int) -> int:
        """The geom id of object slot ``i``."""
        return self._obj_geom[i]

    def robot_state(self) -> np.ndarray:
        """(4,) float32: end-effector xyz and gripper opening in [0, 1]."""
        d = self.data
        gap = np.linalg.norm(d.body("rightclaw").xpos - d.body("leftclaw").xpos)
        return np.r_[d.body("hand").xpos, np.clip(gap / 0.1, 0.0, 1.0)].astype(np.float32)

    def _observation(self) -> dict[str, np.ndarray]:
        return {"image": self.render_image(self.config.image_size), "state": self.robot_state()}

    def _blank_observation(self, keep_state: bool = False) -> dict[str, np.ndarray]:
        h, w = self.config.image_size
        state = self.robot_state() if keep_state else np.zeros(4, np.float32)
        return {"image": np.zeros((h, w, 3), np.uint8), "state": state}

    # ----------------------------------------------------------------- privileged state
    def object_pos(self, i: int) -> np.ndarray:
        a = self._obj_qpos[i]
        return self.data.qpos[a : a + 3].copy()

    def receptacle_xy(self, name: str) -> np.ndarray:
        a = self._rec_qpos[name]
        return self._rec_home[name] + self.data.qpos[a : a + 2]

    def hand_target(self) -> np.ndarray:
        """The mocap position the hand is welded to."""
        return self.data.mocap_pos[self._mocap].copy()

    def bin_target(self) -> np.ndarray:
        return self.data.mocap_pos[self._target_mocap][:2].copy()

    def release_point(self, receptacle: str) -> np.ndarray:
        """Where a pick into ``receptacle`` releases its object, as things stand now: the
        quadrant spot farthest from what is already inside. An empty container gets its
        centre; the bin, which takes up to three objects, is filled spot by spot so objects
        do not land on each other, and an empty bin gets the spot nearest the hand. The
        expert's plan reads it when the pick starts."""
        centre = self.receptacle_xy(receptacle)
        occupied = [self.object_pos(i)[:2] for i in range(len(self.task.objects)) if self.inside(i, receptacle)]
        if receptacle != "bin" and not occupied:
            return centre
        candidates = centre + tasks.INSIDE_SLOTS * tasks.slot_offset(receptacle)
        if not occupied:
            gaps = -np.linalg.norm(candidates - self.hand_target()[:2], axis=1)
        else:
            gaps = np.min(np.linalg.norm(candidates[:, None] - np.array(occupied)[None], axis=-1), axis=1)
        return candidates[int(np.argmax(gaps))]

    def inside(self, i: int, name: str) -> bool:
        """Object ``i`` rests within receptacle ``name`` (centre inside the walls, below the rim)."""
        r = _RECEPTACLE[name]
        p = self.object_pos(i)
        rel = np.abs(p[:2] - self.receptacle_xy(name))
        return bool(np.all(rel < r.half_inner) and p[2] < r.wall_height + self.task.objects[i].half_size[2] + 0.01)

    def primitive_done(self, k: int) -> bool:
        """Whether primitive ``k``'s check holds in the current state."""
        p = self.task.primitives[k]
        if p.kind == "pick-place":
            return self.inside(p.obj, p.receptacle)
        if p.receptacle == "bin":
            return bool(np.linalg.norm(self.receptacle_xy("bin") - self.bin_target()) < tasks.BIN_SUCCESS_RADIUS)
        return bool(self._start[p.receptacle][0] - self.receptacle_xy(p.receptacle)[0] >= tasks.CONTAINER_SUCCESS_SHIFT)

    def wrong_objects(self) -> int:
        """Objects inside a receptacle they were not asked into."""
        wanted = {i: self.task.holder for i in self.task.preplaced}
        wanted.update({p.obj: p.receptacle for p in self.task.primitives if p.kind == "pick-place"})
        used = [n for n in _RECEPTACLE if n == "bin"] if self.task.layout == "bin" else ["container0", "container1"]
        return sum(1 for i in range(len(self.task.objects)) for n in used if self.inside(i, n) and wanted.get(i) != n)

    def _success(self, each: list[bool]) -> bool:
        task = self.task
        if not all(each) or self.wrong_objects():
            return False
        if not all(self.inside(i, task.holder) for i in task.preplaced):
            return False
        for p in task.primitives:
            if p.kind == "push" and p.receptacle != "bin":
                other = tasks.other_container(p.receptacle)
                moved = np.linalg.norm(self.receptacle_xy(other) - self._start[other])
                if moved >= tasks.CONTAINER_UNMOVED:
                    return False
        return True

    def _info(self) -> dict[str, Any]:
        each = [self.primitive_done(k) for k in range(len(self.task.primitives))]
        while self._done_primitives < len(each) and each[self._done_primitives]:
            self._done_primitives += 1
        k = self._done_primitives
        if k < len(each) and k not in self._release and self.task.primitives[k].kind == "pick-place":
            self._release[k] = self.release_point(self.task.primitives[k].receptacle)  # as the pick starts
        return {
            "success": self._success(each),
            "primitive_index": self._done_primitives,
            "num_primitives": len(each),
            "primitive_success": tuple(each),
            "wrong_objects": self.wrong_objects(),
        }


def _upload_texture(renderer: mujoco.Renderer, model: mujoco.MjModel, texture_id: int) -> None:
    # mujoco.Renderer has no public upload; its context must be current for mjr_uploadTexture.
    if renderer._gl_context is not None:  # noqa: SLF001
        renderer._gl_context.make_current()  # noqa: SLF001
    mujoco.mjr_uploadTexture(model, renderer._mjr_context, texture_id)  # noqa: SLF001

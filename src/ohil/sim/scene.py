"""The MuJoCo scene: Meta-World's Sawyer and table, plus our bin, containers and objects.

One model serves every task: it always holds the pushable bin, two pushable containers,
``MAX_OBJECTS`` graspable objects and the bin's target marker. A task uses what it needs
and parks the rest on the far ends of the table, outside the camera's view. Object shapes
(box or cylinder), sizes and textures are changed per episode in the compiled model
(:mod:`ohil.sim.env` does it), so nothing is recompiled between episodes.

Geom groups decide what each embodiment shows: 0-1 the world, 2 the Sawyer, 3 the
demonstrator's own body (a hand with a sleeve), 4-5 invisible collision geometry.
"""

from __future__ import annotations

import copy
import importlib.util
from dataclasses import dataclass
from functools import cache
from pathlib import Path

import mujoco
import numpy as np

from ohil.sim.textures import TEXTURE_SIZE

MAX_OBJECTS = 5
NUM_CONTAINERS = 2
ROBOT_GROUP = 2
DEMONSTRATOR_GROUP = 3

HAND_INIT = np.array([0.0, 0.6, 0.2])
MOCAP_LOW = np.array([-0.32, 0.40, 0.03])
MOCAP_HIGH = np.array([0.32, 0.88, 0.30])


@dataclass(frozen=True)
class Receptacle:
    """An open box on two slide joints: what objects go into and what gets pushed."""

    name: str
    half_inner: float
    """Half the inner side length, metres."""
    wall_height: float
    wall_thickness: float
    mass: float


BIN = Receptacle("bin", half_inner=0.075, wall_height=0.045, wall_thickness=0.008, mass=0.8)
CONTAINER = Receptacle("container", half_inner=0.05, wall_height=0.03, wall_thickness=0.008, mass=0.5)
FLOOR_THICKNESS = 0.006

# Far ends of the table, outside the camera's view, where unused things wait.
PARK_X = 0.58


def metaworld_assets() -> Path:
    """The folder of MJCF files and meshes inside the installed ``metaworld`` package."""
    spec = importlib.util.find_spec("metaworld")
    if spec is None or spec.origin is None:
        raise RuntimeError("the `metaworld` package is not installed: `pip install metaworld==3.1.1`")
    path = Path(spec.origin).parent / "assets"
    if not (path / "objects" / "assets" / "xyz_base.xml").exists():
        raise RuntimeError(f"metaworld is installed but its Sawyer assets are missing under {path}")
    return path


def _receptacle_xml(name: str, r: Receptacle, pos: tuple[float, float]) -> str:
    h, t, w = r.half_inner, r.wall_thickness, r.wall_height
    outer = h + t
    geoms = [
        f'<geom name="{name}_floor" type="box" size="{outer} {outer} {FLOOR_THICKNESS / 2}" '
        f'pos="0 0 {FLOOR_THICKNESS / 2}" material="mat_{name}"/>'
    ]
    for k, (x, y, sx, sy) in enumerate(
        [
            (h + t / 2, 0, t / 2, outer),
            (-h - t / 2, 0, t / 2, outer),
            (0, h + t / 2, h, t / 2),
            (0, -h - t / 2, h, t / 2),
        ]
    ):
        geoms.append(
            f'<geom name="{name}_wall{k}" type="box" size="{sx} {sy} {w / 2}" pos="{x} {y} {w / 2}" '
            f'material="mat_{name}"/>'
        )
    inertia = r.mass * (2 * outer) ** 2 / 6
    return f"""
    <body name="{name}" pos="{pos[0]} {pos[1]} 0">
      <joint name="{name}_x" type="slide" axis="1 0 0" damping="30" frictionloss="0.4" limited="false"/>
      <joint name="{name}_y" type="slide" axis="0 1 0" damping="30" frictionloss="0.4" limited="false"/>
      <inertial pos="0 0 {w / 3}" mass="{r.mass}" diaginertia="{inertia} {inertia} {inertia}"/>
      {"".join(geoms)}
    </body>"""


def _object_xml(i: int) -> str:
    return f"""
    <body name="obj{i}" pos="{PARK_X} {0.3 + 0.1 * i} 0.03">
      <freejoint name="obj{i}_joint"/>
      <inertial pos="0 0 0" mass="0.08" diaginertia="2e-5 2e-5 2e-5"/>
      <geom name="obj{i}_geom" type="box" size="0.022 0.022 0.025" material="mat_obj{i}"
            friction="1.5 0.02 0.002" condim="4" solimp="0.99 0.99 0.01" solref="0.01 1"/>
    </body>"""


def _scene_xml() -> str:
    mw = metaworld_assets()
    tex_slots = [f"obj{i}" for i in range(MAX_OBJECTS)] + ["bin"] + [f"container{i}" for i in range(NUM_CONTAINERS)]
    textures = "\n".join(
        f'<texture name="tex_{s}" type="cube" builtin="flat" width="{TEXTURE_SIZE}" height="{TEXTURE_SIZE}" '
        f'rgb1="1 1 1" rgb2="1 1 1"/>\n<material name="mat_{s}" texture="tex_{s}" specular="0.1" shininess="0.1"/>'
        for s in tex_slots
    )
    receptacles = _receptacle_xml("bin", BIN, (PARK_X, 0.75)) + "".join(
        _receptacle_xml(f"container{i}", CONTAINER, (-PARK_X, 0.45 + 0.25 * i)) for i in range(NUM_CONTAINERS)
    )
    objects = "".join(_object_xml(i) for i in range(MAX_OBJECTS))
    return f"""
<mujoco model="ohil_tabletop">
  <compiler meshdir="{mw}/sawyer_xyz" texturedir="{mw}/sawyer_xyz"/>
  <include file="{mw}/scene/basic_scene.xml"/>
  <include file="{mw}/objects/assets/xyz_base_dependencies.xml"/>
  <visual><global offwidth="640" offheight="640"/></visual>
  <asset>
    {textures}
  </asset>
  <worldbody>
    <include file="{mw}/objects/assets/xyz_base.xml"/>
    <camera name="front" mode="fixed" pos="0 0.95 0.85" xyaxes="-1 0 0 0 -0.939 0.343" fovy="35"/>
    <camera name="far" mode="fixed" pos="0 1.786 0.68" xyaxes="-1 0 0 0 -0.515 0.857" fovy="21"/>
    <body name="bin_target" mocap="true" pos="{PARK_X} 0.75 0">
      <geom name="bin_target_ring" type="cylinder" size="0.05 0.0008" pos="0 0 0.0008" rgba="0.1 0.1 0.1 1"
            contype="0" conaffinity="0" group="1"/>
      <geom name="bin_target_dot" type="cylinder" size="0.03 0.0012" pos="0 0 0.0012" rgba="1 1 1 1"
            contype="0" conaffinity="0" group="1"/>
    </body>
    {receptacles}
    {objects}
  </worldbody>
  <actuator>
    <position ctrllimited="true" ctrlrange="-1 1" joint="r_close" kp="400" user="1"/>
    <position ctrllimited="true" ctrlrange="-1 1" joint="l_close" kp="400" user="1"/>
  </actuator>
  <equality>
    <weld body1="mocap" body2="hand" solref="0.02 1"/>
  </equality>
</mujoco>"""


def _add_demonstrator_body(spec: mujoco.MjSpec) -> None:
    """A hand in a blue sleeve, drawn over the Sawyer's gripper (group 3, no collisions).

    The hand body frame has local +x pointing down in the world, the fingers spread along y.
    """
    skin = [0.93, 0.72, 0.58, 1.0]
    sleeve = [0.16, 0.26, 0.72, 1.0]
    visual = dict(contype=0, conaffinity=0, group=DEMONSTRATOR_GROUP, density=0)
    hand = spec.body("hand")
    hand.add_geom(
        name="demo_palm",
        type=mujoco.mjtGeom.mjGEOM_BOX,
        size=[0.018, 0.06, 0.03],
        pos=[-0.062, 0, 0],
        rgba=skin,
        **visual,
    )
    hand.add_geom(
        name="demo_forearm",
        type=mujoco.mjtGeom.mjGEOM_CAPSULE,
        fromto=[-0.09, 0, 0, -0.36, 0, 0],
        size=[0.03, 0, 0],
        rgba=sleeve,
        **visual,
    )
    for side in ("rightpad", "leftpad"):
        spec.body(side).add_geom(
            name=f"demo_{side}_finger",
            type=mujoco.mjtGeom.mjGEOM_CAPSULE,
            fromto=[0.04, 0, 0, -0.035, 0, 0],
            size=[0.011, 0, 0],
            rgba=skin,
            **visual,
        )


@cache
def _compiled() -> mujoco.MjModel:
    """Compile once per process; :func:`build_model` hands out copies."""
    spec = mujoco.MjSpec.from_string(_scene_xml())
    _add_demonstrator_body(spec)
    model = spec.compile()
    # Weld the hand to the mocap body with no offset (as Meta-World's reset_mocap_welds).
    for i in range(model.neq):
        if model.eq_type[i] == mujoco.mjtEq.mjEQ_WELD:
            model.eq_data[i] = [0, 0, 0, 0, 0, 0, -1, 0, 0, 0, 5]
    robot_root = model.body("base").id
    for g in range(model.ngeom):
        body = model.geom_bodyid[g]
        while body not in (0, robot_root):
            body = model.body_parentid[body]
        if body == robot_root and model.geom_group[g] < 4 and not model.geom(g).name.startswith("demo_"):
            model.geom_group[g] = ROBOT_GROUP
    # Shadows, reflections and multisampling off: ~8 ms instead of ~80 ms a 64x64 frame.
    model.light_castshadow[:] = 0
    model.mat_reflectance[:] = 0
    model.vis.quality.offsamples = 0
    return model


def build_model() -> mujoco.MjModel:
    """A fresh copy of the scene (episodes edit shapes, sizes and textures in place)."""
    return copy.copy(_compiled())

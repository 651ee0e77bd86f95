"""What a task is (objects, primitives) and where things start (placements), as plain data.

A :class:`TaskSpec` fixes *what*: which objects exist (shape, size, texture), the bin and
container textures, and the sequence of primitives. A :class:`Placement` fixes *where*:
positions of everything at reset. One task can be reset to many placements, which is how
a trial starts "from a new placement of the same objects". Both are sampled only from a
``numpy.random.Generator`` handed in, never from global state.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ohil.errors import UserError
from ohil.sim import scene
from ohil.sim.textures import split_ids

SHAPES = ("box", "cylinder")
LAYOUTS = ("bin", "containers")
RECEPTACLES = ("bin", "container0", "container1")
PRIMITIVE_KINDS = ("pick-place", "push")

# Where things may start, metres in the world frame (the table top is z = 0).
# Objects keep clear of the receptacles by more than a finger pad's reach (5.6 cm along y).
OBJECT_REGION = {"bin": ((-0.21, 0.21), (0.475, 0.58)), "containers": ((-0.21, 0.21), (0.465, 0.52))}
BIN_REGION = ((-0.10, 0.10), (0.73, 0.77))
BIN_PUSH_DISTANCE = (0.10, 0.15)
CONTAINER_SLOTS = (((-0.12, -0.03), (0.655, 0.675)), ((0.06, 0.14), (0.80, 0.83)))
CONTAINER_PUSH = 0.14
"""How far the expert pushes a container toward the robot's left (-x)."""
MIN_OBJECT_GAP = 0.075
BIN_SUCCESS_RADIUS = 0.05
CONTAINER_SUCCESS_SHIFT = 0.10
CONTAINER_UNMOVED = 0.05


@dataclass(frozen=True)
class ObjectSpec:
    """One graspable object."""

    shape: str
    """``box`` or ``cylinder``."""
    half_size: tuple[float, float, float]
    """Half extents (x, y, z), metres; a cylinder uses (radius, radius, half height)."""
    texture: int
    """Texture id in the bank (:mod:`ohil.sim.textures`)."""

    def __post_init__(self) -> None:
        if self.shape not in SHAPES:
            raise UserError(f"unknown object shape {self.shape!r}; choose from {SHAPES}")


@dataclass(frozen=True)
class Primitive:
    """One step of a task: put ``obj`` into ``receptacle``, or push ``receptacle``."""

    kind: str
    receptacle: str
    obj: int | None = None
    """Index into ``TaskSpec.objects`` (pick-place only)."""

    def __post_init__(self) -> None:
        if self.kind not in PRIMITIVE_KINDS:
            raise UserError(f"unknown primitive {self.kind!r}; choose from {PRIMITIVE_KINDS}")
        if self.receptacle not in RECEPTACLES:
            raise UserError(f"unknown receptacle {self.receptacle!r}; choose from {RECEPTACLES}")
        if (self.kind == "pick-place") != (self.obj is not None):
            raise UserError("a pick-place primitive names an object; a push names none")

    @property
    def displaced_goal(self) -> bool:
        """Whether the goal is a bare spot beside where the receptacle stood (a container push)
        rather than a marker the scene shows (the bin's) or the receptacle itself (a pick)."""
        return self.kind == "push" and self.receptacle != "bin"


@dataclass(frozen=True)
class TaskSpec:
    """What the task is: its objects and its primitives, in order."""

    layout: str
    objects: tuple[ObjectSpec, ...]
    primitives: tuple[Primitive, ...]
    receptacle_textures: tuple[int, int, int]
    """Textures of the bin, container0 and container1."""
    preplaced: tuple[int, ...] = ()
    """Objects that start inside the receptacle of the first primitive (states that earlier
    primitives of a compound task leave behind)."""
    preplaced_in: str | None = None
    """The receptacle pre-placed objects start in; None means the first primitive's."""
    start_above: str | None = None
    """A receptacle the gripper starts above (as after a placement), or None for anywhere."""
    name: str = ""

    def __post_init__(self) -> None:
        if self.layout not in LAYOUTS:
            raise UserError(f"unknown layout {self.layout!r}; choose from {LAYOUTS}")
        if not 1 <= len(self.objects) <= scene.MAX_OBJECTS:
            raise UserError(f"a task has 1 to {scene.MAX_OBJECTS} objects, not {len(self.objects)}")
        for p in self.primitives:
            if p.obj is not None and not 0 <= p.obj < len(self.objects):
                raise UserError(f"primitive names object {p.obj}, but the task has {len(self.objects)}")
            if (p.receptacle == "bin") != (self.layout == "bin"):
                raise UserError(f"receptacle {p.receptacle!r} is not part of the {self.layout!r} layout")

    @property
    def holder(self) -> str:
        """The receptacle the pre-placed objects start in."""
        return self.preplaced_in or self.primitives[0].receptacle

    @property
    def targets(self) -> tuple[int, ...]:
        """Objects that must end up inside a receptacle (placed now or before)."""
        return tuple(self.preplaced) + tuple(p.obj for p in self.primitives if p.obj is not None)


@dataclass
class Placement:
    """Where everything starts, metres in the world frame."""

    objects: np.ndarray
    """(n, 3) object positions (x, y, yaw)."""
    receptacles: dict[str, np.ndarray]
    """Name -> (x, y) of each receptacle the layout uses."""
    bin_target: np.ndarray | None
    """(x, y) of the bin's target marker, or None in the containers layout."""
    hand: np.ndarray
    """(3,) starting end-effector position."""
    inside: dict[int, np.ndarray] = field(default_factory=dict)
    """Pre-placed object -> (x, y) offset from its receptacle's centre."""


def sample_object(rng: np.random.Generator, texture: int) -> ObjectSpec:
    shape = SHAPES[int(rng.integers(len(SHAPES)))]
    height = float(rng.uniform(0.02, 0.03))
    if shape == "box":
        half = (float(rng.uniform(0.02, 0.028)), float(rng.uniform(0.02, 0.028)), height)
    else:
        r = float(rng.uniform(0.02, 0.027))
        half = (r, r, height)
    return ObjectSpec(shape, half, texture)


def sample_textures(rng: np.random.Generator, split: str, n: int) -> list[int]:
    """``n`` distinct texture ids from the ``train``, ``validation`` or ``test`` split."""
    ids = split_ids()[split]
    return [int(ids[i]) for i in rng.choice(len(ids), n, replace=False)]


def _objects(rng: np.random.Generator, split: str, n: int) -> tuple[tuple[ObjectSpec, ...], tuple[int, int, int]]:
    tex = sample_textures(rng, split, n + 3)
    return tuple(sample_object(rng, t) for t in tex[:n]), (tex[n], tex[n + 1], tex[n + 2])


def order_fulfillment(rng: np.random.Generator, split: str, k: int, num_objects: int) -> TaskSpec:
    """Put objects 0..k-1 into the bin, among distractors, then push the bin to its target."""
    objects, rtex = _objects(rng, split, num_objects)
    prims = tuple(Primitive("pick-place", "bin", i) for i in range(k)) + (Primitive("push", "bin"),)
    return TaskSpec("bin", objects, prims, rtex, name=f"order-fulfillment-{k}")


def serving(rng: np.random.Generator, split: str, same: bool, num_objects: int = 3) -> TaskSpec:
    """Place object 0 into one container, then push that one (``same``) or the other."""
    objects, rtex = _objects(rng, split, num_objects)
    c = int(rng.integers(2))
    pushed = c if same else 1 - c
    prims = (Primitive("pick-place", f"container{c}", 0), Primitive("push", f"container{pushed}"))
    return TaskSpec("containers", objects, prims, rtex, name="serving-same" if same else "serving-different")


def pick_place_primitive(rng: np.random.Generator, split: str) -> TaskSpec:
    """One pick & place among 2-3 distractors, from a state a compound task can be in."""
    if rng.random() < 0.6:
        n_in = int(rng.integers(0, 3))
        n_table = int(rng.integers(3, 5)) if n_in < 2 else 3
        objects, rtex = _objects(rng, split, n_table + n_in)
        target = int(rng.integers(n_table))
        preplaced = tuple(range(n_table, n_table + n_in))
        start = "bin" if n_in and rng.random() < 0.7 else None
        prims = (Primitive("pick-place", "bin", target),)
        return TaskSpec("bin", objects, prims, rtex, preplaced=preplaced, start_above=start, name="pick-place")
    objects, rtex = _objects(rng, split, int(rng.integers(3, 5)))
    target = int(rng.integers(len(objects)))
    c = f"container{int(rng.integers(2))}"
    return TaskSpec("containers", objects, (Primitive("pick-place", c, target),), rtex, name="pick-place")


def push_primitive(rng: np.random.Generator, split: str) -> TaskSpec:
    """Push the bin to its target, or a container to the left, after 0-3 placements."""
    if rng.random() < 0.6:
        n_in = int(rng.integers(0, 4))
        n_table = int(rng.integers(1, 3))
        objects, rtex = _objects(rng, split, n_table + n_in)
        preplaced = tuple(range(n_table, n_table + n_in))
        start = "bin" if n_in and rng.random() < 0.7 else None
        prims = (Primitive("push", "bin"),)
        return TaskSpec("bin", objects, prims, rtex, preplaced=preplaced, start_above=start, name="push")
    n_in = int(rng.integers(0, 2))
    objects, rtex = _objects(rng, split, int(rng.integers(2, 4)))
    c = int(rng.integers(2))
    # A pre-placed object sits in the pushed container ("same") or in the other one.
    holder = f"container{c if rng.random() < 0.5 else 1 - c}"
    return TaskSpec(
        "containers",
        objects,
        (Primitive("push", f"container{c}"),),
        rtex,
        preplaced=(len(objects) - 1,) if n_in else (),
        preplaced_in=holder if n_in else None,
        start_above=holder if n_in and rng.random() < 0.7 else None,
        name="push",
    )


def _sample_points(
    rng: np.random.Generator, n: int, region: tuple[tuple[float, float], tuple[float, float]], gap: float
) -> np.ndarray:
    (x0, x1), (y0, y1) = region
    for _ in range(1000):
        pts = np.column_stack([rng.uniform(x0, x1, n), rng.uniform(y0, y1, n)])
        d = np.linalg.norm(pts[:, None] - pts[None], axis=-1) + np.eye(n) * 1e9
        if n < 2 or d.min() >= gap:
            return pts
    raise RuntimeError(f"cannot place {n} objects {gap} m apart in {region}")


INSIDE_SLOTS = np.array([[-1, -1], [1, 1], [-1, 1], [1, -1]], dtype=float)
"""Quadrant spots inside a receptacle, in units of :func:`slot_offset`."""


def other_container(receptacle: str) -> str:
    """The container of a two-container scene that ``receptacle`` (``container0`` or ``container1``) is not."""
    return "container1" if receptacle == "container0" else "container0"


def slot_offset(receptacle: str) -> float:
    """Distance along x and y from a receptacle's centre to its quadrant spots."""
    r = scene.BIN if receptacle == "bin" else scene.CONTAINER
    return r.half_inner - 0.035


def sample_placement(rng: np.random.Generator, spec: TaskSpec) -> Placement:
    """A fresh placement of ``spec``'s objects, receptacles and the gripper."""
    on_table = [i for i in range(len(spec.objects)) if i not in spec.preplaced]
    pts = _sample_points(rng, len(on_table), OBJECT_REGION[spec.layout], MIN_OBJECT_GAP)
    objects = np.zeros((len(spec.objects), 3))
    for i, p in zip(on_table, pts, strict=True):
        objects[i, :2] = p
    objects[:, 2] = rng.uniform(-0.3, 0.3, len(spec.objects))
    receptacles: dict[str, np.ndarray] = {}
    bin_target = None
    if spec.layout == "bin":
        b = np.array([rng.uniform(*BIN_REGION[0]), rng.uniform(*BIN_REGION[1])])
        receptacles["bin"] = b
        step = rng.uniform(*BIN_PUSH_DISTANCE)
        sign = 1.0 if b[0] + step <= 0.22 and (b[0] - step < -0.22 or rng.random() < 0.5) else -1.0
        bin_target = b + np.array([sign * step, rng.uniform(-0.02, 0.02)])
    else:
        order = rng.permutation(2)
        for name, slot in zip(("container0", "container1"), order, strict=True):
            (x0, x1), (y0, y1) = CONTAINER_SLOTS[slot]
            receptacles[name] = np.array([rng.uniform(x0, x1), rng.uniform(y0, y1)])
    inside = {}
    slots = rng.permutation(len(INSIDE_SLOTS))
    for k, i in enumerate(spec.preplaced):
        inside[i] = INSIDE_SLOTS[slots[k]] * slot_offset(spec.holder) + rng.uniform(-0.004, 0.004, 2)
    above = spec.start_above
    if above is not None:
        hand = np.r_[receptacles[above] + rng.uniform(-0.02, 0.02, 2), rng.uniform(0.12, 0.2)]
    else:
        hand = np.array([rng.uniform(-0.18, 0.18), rng.uniform(0.5, 0.75), rng.uniform(0.12, 0.22)])
    return Placement(objects, receptacles, bin_target, hand, inside)

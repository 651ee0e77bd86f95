"""Training perceive-then-act (``ohil train conditioned``, the default body) through the shared loop.

Every frame of the training split's robot demos is decoded once into memory with its robot
state, action, privileged state (a training signal only: it labels the heat maps and the
positions) and the task's descriptor. A step draws a batch of frames and minimises the
perception's loss (heat-map cross-entropy plus position MSE,
:meth:`~ohil.models.perception.Perception.loss`) and, unless the controller is frozen, the
controller's behaviour cloning: on the true positions (``privileged``), or on those and on
the perception's own estimates (``estimates``, from ``controller_start`` of the run on), so
that it learns to act on what the perception will give it. The controller starts from an
``ohil train oracle`` checkpoint (``controller``) or from nothing.

Validation runs on a fixed sample of frames of ``validation_data`` (a store made on the
validation textures: ``ohil generate primitives --split validation``), else of the data's own
validation subtasks; its metrics are the perception's loss and the median error of each
coordinate, in cm: the target object's on the frames before the grasp, the receptacle's on
the frames after it (and on pushes).
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ohil.config import BCConfig, to_dict
from ohil.data.dataset import PrimitiveDataset
from ohil.data.store import DataError
from ohil.errors import UserError
from ohil.learners.oracle import OracleConfig
from ohil.learners.perception import PerceiveActConfig, PerceiveActPolicy
from ohil.models.images import images_to_tensor
from ohil.models.perception import POSITION_LOSSES, PerceptionConfig
from ohil.train.bc import Frames

VAL_FRAMES = 2048
CONTROLLER_MODES = ("frozen", "privileged", "estimates", "errors")
GOAL_FRAMES = ("all", "still")


@dataclass
class PerceptionOptions:
    """What ``ohil train conditioned`` takes beyond the preset's BC settings."""

    controller: str | None = None
    """An ``ohil train oracle`` checkpoint (or run folder) to start the controller from; None:
    train it from nothing on the true positions."""
    controller_mode: str | None = None
    """``frozen`` (the loaded controller as it is), ``privileged`` (BC on the true positions),
    ``estimates`` (BC on the true positions and on the perception's estimates) or ``errors``
    (the perception frozen; BC on the true positions and on the true positions plus the
    perception's own errors on the frames of ``error_data``, out of fold); None: frozen with a
    ``controller``, else privileged."""
    controller_start: float = 0.5
    """Share of the run after which ``estimates`` mode trains on the estimates too."""
    validation_data: str | None = None
    """A primitive store on the validation textures to validate on; None: the data's own
    validation subtasks."""
    heatmap_weight: float = 1.0
    """Weight of the heat-map cross-entropy beside the position MSE (in decimetres)."""
    filters: int = 32
    """Conv filters per layer."""
    window: int = 0
    """Half-width (heat-map pixels) of the local soft-argmax around each peak; 0: global."""
    init: str | None = None
    """A ``train conditioned`` (perception) run or checkpoint to start both networks from
    (e.g. to fine-tune its controller on its own estimates); with ``controller`` too, the
    perception alone comes from it and the controller from ``controller``; None: from scratch."""
    colour_augment: bool = False
    """Permute each training frame's colour channels and scale its brightness, and the
    descriptor's colour statistics with it (so that image and descriptor still agree): more
    distinct-looking textures from the same data."""
    refine: int = 0
    """Half-width, in image pixels, of the second look's crop around each first estimate
    (:class:`~ohil.models.perception.PerceptionConfig`); 0: no second look."""
    refine_points: int = 3
    """How many heat maps get the second look: 3 (all) or 2 (not the goal)."""
    goal_frames: str = "all"
    """Which push frames train the goal: ``all``, or ``still``: only those where the pushed
    receptacle has not moved yet (what a body that holds the goal from the episode's first
    frame reads; a container's goal, 10 cm beside where it stood, cannot be seen once it moves)."""
    push_share: float = 0.0
    """Share of each batch drawn from push frames (the rest from picks); 0: frames drawn
    uniformly (the default data holds about 7 pick frames to each push frame)."""
    hold: tuple[str, ...] = ()
    """What the trained body holds for the episode (:data:`~ohil.learners.perception.HOLDABLE`);
    recorded in its config, overridable at evaluation."""
    displaced_goal: bool = False
    """A container push's goal as the receptacle's estimate plus a learned offset, chosen by a
    goal-kind head (:attr:`~ohil.models.perception.PerceptionConfig.displaced_goal`)."""
    refine_scale: int = 2
    """Crop pixels per image pixel in the second look (1 with images larger than the trunk's)."""
    trunk_size: int | None = None
    """Square size the first look reads the images at (area-resized); None: the data's own.
    With data rendered larger than this, the second look crops real pixels."""
    freeze_perception: bool = False
    """Keep the ``--init`` perception as it is and train the controller alone (on the true
    positions and, in ``estimates`` mode, on that perception's estimates); the checkpoint is
    then chosen by the controller's BC on the validation frames' estimates."""
    error_data: str | None = None
    """``errors`` mode: a store on textures the perception never trained on (the validation
    textures): the ``--init`` perception estimates its frames once, and each training frame's
    controller input is its true positions plus the error of one of those demos at the same
    point of its episode (a bias that lasts the episode, as the perception's does)."""
    point_weight: float = 0.0
    """Weight of the second look's point loss (smooth L1 in image pixels between each crop's
    expected position and the true point; :meth:`~ohil.models.perception.Perception.loss_of`)."""
    position_loss: str = "mse"
    """How the estimates' error trains the positions: ``mse`` or ``l1`` (in decimetres)."""
    refine_jitter: float = 1.0
    """Standard deviation, in the first look's (trunk) pixels, of the noise on the second look's
    crop centres in training."""
    correction_keypoints: bool = True
    """The correction MLP reads the trunk's keypoints (:attr:`PerceptionConfig.correction_keypoints`)."""
    refine_coords: bool = True
    """The second look reads its crop's coordinates (:attr:`PerceptionConfig.refine_coords`)."""
    film: bool = False
    """The context scales and shifts every trunk layer (:attr:`PerceptionConfig.film`)."""
    relabel: float = 0.0
    """Share of the pick frames of each batch whose target object is relabelled as another
    object on the table, and (in a two-container scene) whose receptacle as the other
    container: that object's descriptor and resting position (from the demo's placement) in
    place of the true ones, so that the heat maps learn to find whatever object the descriptor
    describes, with the same frames' other objects as the distractors (up to four times the
    identity problems of the data; :func:`relabel`: objects before the grasp only). Needs a
    frozen controller (the frame's action is the true target's)."""

    release_point: bool = False
    """Estimate a pick's release point for a controller that reads it
    (:attr:`OracleConfig.release_point`; :attr:`PerceptionConfig.release_slots`): the receptacle
    still found at its centre, a bin head and a slot head trained on each demo's scene (which
    spots hold objects, :func:`~ohil.train.bc.occupied_slots`), and the release rule on top. The
    controller is trained and validated on the release points (:class:`~ohil.train.bc.Frames`'
    ``release``). A ``--controller`` or ``--init`` controller must read the same."""
    train_new: bool = False
    """Train only the parts of the perception that the ``--init`` checkpoint lacks (a slot look
    added to a release-point body); the rest, and the frozen controller, stay as they are."""
    slot_crop: int = 0
    """With ``release_point``: the slot head reads crops this many image pixels each side of each
    spot through convs of its own (:attr:`PerceptionConfig.slot_crop`); 0: the trunk's maps."""
    slot_window: int = 0
    """With ``release_point``: the slot head reads a k x k grid of the trunk's maps, detached,
    around each spot's object middle (:attr:`PerceptionConfig.slot_window`); 0: one sample."""
    slot_share: float = 0.0
    """With ``release_point``: share of each batch drawn from the frames that train the slot head
    (bin picks before their grasp), the rest drawn as without it; 0: none apart."""
    table_state: float = 0.0
    """Share of the pick frames whose target object rests on the table (before the grasp, after
    a drop, in the receptacle) whose robot state, as the perception reads it, is another frame's
    of the same batch (hand xyz and grip opening; :func:`shuffle_table_states`): there the state
    says nothing of where the object is, so that the correction cannot learn to put the target
    in a closed hand, or under the hand, from the state alone. The controller reads the true
    state; 0: every frame's own."""
    table_state_of: str = "state"
    """What :attr:`table_state` takes from the other frame: ``state`` (hand xyz and grip opening)
    or ``grip`` (the grip opening alone; the hand stays the frame's own)."""
    relabel_push: float = 0.0
    """Share of the two-container push frames before the pushed container moves whose receptacle
    (and goal with it) is relabelled as the other container (:func:`relabel_pushes`). Needs a
    frozen controller (the frame's action is the true container's)."""
    keep: tuple[str, ...] = ()
    """Parts of the ``--init`` perception (its submodules, by name: ``slot_look``, ``mlp``, ...)
    kept as they are while the rest trains."""

    def __post_init__(self) -> None:
        from ohil.learners.perception import check_hold

        if self.controller_mode is None:
            self.controller_mode = "frozen" if self.controller is not None or self.init is not None else "privileged"
        if self.controller_mode not in CONTROLLER_MODES:
            raise UserError(f"unknown controller mode {self.controller_mode!r}; choose from {CONTROLLER_MODES}")
        if self.controller_mode == "errors" and (self.error_data is None or self.init is None):
            raise UserError(
                "--controller-mode errors needs --error-data (a store on the validation textures) and --init (the "
                "perception whose errors the controller learns to bear)"
            )
        if self.freeze_perception and (self.init is None or self.controller_mode == "frozen"):
            raise UserError(
                "--freeze-perception keeps an --init perception and trains its controller: add --init and a "
                "controller mode that trains (privileged or estimates)"
            )
        if self.controller_mode == "frozen" and self.controller is None and self.init is None:
            raise UserError(
                "a frozen controller needs --controller (an `ohil train oracle` checkpoint) or --init (a run whose "
                "controller it keeps)"
            )
        if not 0.0 <= self.push_share < 1.0:
            raise UserError(f"push_share must be in [0, 1), got {self.push_share}")
        if self.goal_frames not in GOAL_FRAMES:
            raise UserError(f"unknown --goal-frames {self.goal_frames!r}; choose from {GOAL_FRAMES}")
        self.hold = check_hold(self.hold)
        if not 0.0 <= self.controller_start <= 1.0:
            raise UserError(f"controller_start must be in [0, 1], got {self.controller_start}")
        if self.heatmap_weight < 0 or self.point_weight < 0 or self.filters < 1:
            raise UserError("heatmap_weight and point_weight must be non-negative and filters positive")
        if self.position_loss not in POSITION_LOSSES:
            raise UserError(f"unknown --position-loss {self.position_loss!r}; choose from {POSITION_LOSSES}")
        if self.point_weight and not self.refine:
            raise UserError("--point-weight trains the second look's point: add --refine")
        if self.refine_jitter < 0:
            raise UserError(f"refine_jitter must be >= 0, got {self.refine_jitter}")
        if self.refine < 0:
            raise UserError(f"refine must be >= 0 (0: no second look), got {self.refine}")
        if self.refine_scale < 1 or (self.trunk_size is not None and self.trunk_size < 16):
            raise UserError("refine_scale must be >= 1 and trunk_size >= 16")
        if not 0.0 <= self.relabel <= 1.0:
            raise UserError(f"--relabel is a share of the pick frames, in [0, 1]; got {self.relabel}")
        if self.train_new and (self.init is None or self.controller_mode != "frozen"):
            raise UserError(
                "--train-new trains what a body adds to its --init checkpoint: add --init, and keep the controller "
                "frozen (--controller-mode frozen)"
            )
        self.keep = tuple(self.keep)
        if self.keep and self.init is None:
            raise UserError("--keep keeps parts of an --init perception: add --init")
        if not 0.0 <= self.slot_share <= 1.0 or (self.slot_share and not self.release_point):
            raise UserError(
                f"--slot-share is a share of each batch, in [0, 1], with --release-point; got {self.slot_share}"
            )
        if self.slot_window and not self.release_point:
            raise UserError("--slot-window sets the release point's slot head: add --release-point")
        if self.slot_crop and not self.release_point:
            raise UserError("--slot-crop sets the release point's slot head: add --release-point")
        if not 0.0 <= self.table_state <= 1.0:
            raise UserError(f"--table-state is a share of the pick frames, in [0, 1]; got {self.table_state}")
        if self.table_state_of not in TABLE_STATE_OF:
            raise UserError(f"unknown --table-state-of {self.table_state_of!r}; choose from {TABLE_STATE_OF}")
        if not 0.0 <= self.relabel_push <= 1.0:
            raise UserError(f"--relabel-push is a share of the push frames, in [0, 1]; got {self.relabel_push}")
        if self.relabel_push and self.controller_mode != "frozen":
            raise UserError(
                "--relabel-push trains the perception on containers the demo's actions were not for: keep the "
                "controller frozen (--controller-mode frozen) and train it apart"
            )
        if self.relabel and self.controller_mode != "frozen":
            raise UserError(
                "--relabel trains the perception on targets the demo's actions were not for: keep the controller "
                "frozen (--controller-mode frozen) and train it apart"
            )


NO_PRIVILEGED = (
    "to supervise a perception with (imported data?); train the end-to-end body instead: `ohil train conditioned "
    "--body end-to-end`"
)


def perception_frames(dataset: PrimitiveDataset, splits: tuple[str, ...], release: bool = False) -> Frames:
    """Every frame of some splits' robot demos with its image, privileged positions (a pick's
    release point with ``release``) and whether it comes before the demo's first grasp."""
    return Frames(dataset, splits, images=True, no_privileged=NO_PRIVILEGED, release=release)


@dataclass
class RelabelTable:
    """Per demo of a :class:`~ohil.train.bc.Frames` (its ``demo`` index), the other objects and
    receptacle a pick's frames can be relabelled with (:attr:`PerceptionOptions.relabel`)."""

    objects: np.ndarray
    """(demos, K, 10) the other objects' descriptor parts (:func:`object_descriptor`)."""
    object_positions: np.ndarray
    """(demos, K, 3) their resting centres (placement x, y; half height above the table)."""
    n_objects: np.ndarray
    """(demos,) how many of the K are real (0 for a push)."""
    receptacle: np.ndarray
    """(demos, 6) the other container's descriptor part (zeros where there is none)."""
    receptacle_position: np.ndarray
    """(demos, 2) its x, y."""
    has_receptacle: np.ndarray
    """(demos,) bool: a pick or a push in a two-container scene."""


def relabel_table(dataset: PrimitiveDataset, names: list[str]) -> RelabelTable:
    """The :class:`RelabelTable` of the demos ``names`` (a :class:`Frames`' ``names``, in its
    ``demo`` order), read from each demo's task and placement: a pick's other objects on the table stand where they
    were placed (the expert reaches past them), at their half height above the table (z = 0).
    Objects pre-placed in the bin are left out: a pick never targets them, and the placement
    holds no table position for them."""
    import json

    from ohil.data import store
    from ohil.learners.conditioned import object_descriptor, receptacle_descriptor

    k = 1
    rows = []
    for name in names:
        attrs = dataset.file["data"][name].attrs
        if "placement" not in attrs or "task" not in attrs:
            raise DataError(
                f"{dataset.path}: demo {name} records no task or placement, so --relabel cannot tell where the "
                "scene's other objects stand; train without --relabel, or regenerate the store with `ohil generate "
                "primitives`"
            )
        task = store.task_from_json(attrs["task"])
        placement = json.loads(attrs["placement"])
        p = task.primitives[0]
        objs, rec = [], None
        if p.kind == "pick-place":
            for j, o in enumerate(task.objects):
                if j != p.obj and j not in task.preplaced:  # pre-placed ones stand in the bin
                    objs.append((object_descriptor(o), resting_position(task, placement, j)))
        others = [r for r in placement["receptacles"] if r != p.receptacle and r.startswith("container")]
        if p.receptacle.startswith("container") and others:
            rec = (receptacle_descriptor(task, others[0]), placement["receptacles"][others[0]][:2])
        k = max(k, len(objs))
        rows.append((objs, rec))
    n = len(names)
    table = RelabelTable(
        np.zeros((n, k, 10), np.float32), np.zeros((n, k, 3), np.float32), np.zeros(n, np.int64),
        np.zeros((n, 6), np.float32), np.zeros((n, 2), np.float32), np.zeros(n, bool),
    )  # fmt: skip
    for i, (objs, rec) in enumerate(rows):
        table.n_objects[i] = len(objs)
        for j, (desc, pos) in enumerate(objs):
            table.objects[i, j], table.object_positions[i, j] = desc, pos
        if rec is not None:
            table.receptacle[i], table.receptacle_position[i], table.has_receptacle[i] = rec[0], rec[1], True
    return table


def resting_position(task, placement: dict, j: int) -> tuple[float, float, float]:
    """Object ``j``'s centre as placed on the table (not pre-placed in a receptacle): the
    placement's x, y and its half height above the table top (z = 0), as the privileged state
    has it before anything moves."""
    x, y = placement["objects"][j][:2]
    return float(x), float(y), float(task.objects[j].half_size[2])


def relabel(batch: dict, table: RelabelTable, share: float, rng: np.random.Generator) -> dict:
    """``batch`` with a ``share`` of its pick frames' targets (and, apart, receptacles) swapped
    for another object (container) of the same scene: the descriptor's object part (receptacle
    part) and the privileged position alike. Objects only before the grasp (the reach, where a
    pick finds its target; afterwards the true target rides in the hand, and the correction
    learns that from the robot state), receptacles on every pick frame (they stand still).
    Push frames are left alone (their goal hangs on the receptacle). Adds ``relabelled``
    (N, 2) bool: object, receptacle."""
    demo = batch["demo"]
    n_obj = table.n_objects[demo]
    obj = (rng.random(len(demo)) < share) & (n_obj > 0) & batch["pre_grasp"].astype(bool)
    pick = batch["privileged"][:, 7] < 0.5
    rec = (rng.random(len(demo)) < share) & table.has_receptacle[demo] & pick
    which = (rng.random(len(demo)) * np.maximum(n_obj, 1)).astype(np.int64)
    desc, priv = batch["descriptor"].copy(), batch["privileged"].copy()
    rows = np.nonzero(obj)[0]
    desc[rows, 0:10] = table.objects[demo[rows], which[rows]]
    priv[rows, 0:3] = table.object_positions[demo[rows], which[rows]]
    rows = np.nonzero(rec)[0]
    desc[rows, 10:16] = table.receptacle[demo[rows]]
    priv[rows, 3:5] = table.receptacle_position[demo[rows]]
    out = {**batch, "descriptor": desc, "privileged": priv, "relabelled": np.stack([obj, rec], 1)}
    if "centre" in batch:  # a container's release point is its centre
        out["centre"] = batch["centre"].copy()
        out["centre"][rows, 0:2] = table.receptacle_position[demo[rows]]
    return out


RESTING_M = 0.01
"""A pick's target rests on the table (or a receptacle's floor) while its centre is within this
of its half height above the table top (:attr:`PerceptionOptions.table_state`)."""


TABLE_STATE_OF = {"state": slice(None), "grip": slice(3, 4)}
"""What a table frame takes of another frame's robot state (:attr:`PerceptionOptions.table_state_of`)."""


def shuffle_table_states(batch: dict, share: float, rng: np.random.Generator, of: str = "state") -> dict:
    """``batch`` with ``perception_state``: its robot states, but on a ``share`` of the pick frames
    whose target rests (its centre within :data:`RESTING_M` of its half height, the descriptor's)
    the state (``of="grip"``: the grip opening alone) of another frame of the batch, drawn at
    random. Adds ``table_state`` (N,) bool: the frames changed."""
    desc, priv = batch["descriptor"], batch["privileged"]
    resting = (priv[:, 7] < 0.5) & (priv[:, 2] < desc[:, 9] / 10 + RESTING_M)
    changed = resting & (rng.random(len(priv)) < share)
    states = batch["state"].copy()
    rows = np.nonzero(changed)[0]
    cols = TABLE_STATE_OF[of]
    states[rows, cols] = batch["state"][rng.integers(0, len(priv), len(rows)), cols]
    return {**batch, "perception_state": states, "table_state": changed}


def relabel_pushes(batch: dict, table: RelabelTable, share: float, rng: np.random.Generator) -> dict:
    """``batch`` with a ``share`` of its two-container push frames before the pushed container
    moves (``still``) relabelled as a push of the *other* container: its descriptor part and
    position in place of the true ones, and the goal moved with it (the same displacement from
    the receptacle), so that the receptacle map must find the container the descriptor names
    wherever the hand is (in a push demo the hand always nears the true one). Adds
    ``relabelled_push`` (N,) bool."""
    demo = batch["demo"]
    push = batch["privileged"][:, 7] > 0.5
    changed = (rng.random(len(demo)) < share) & push & batch["still"].astype(bool) & table.has_receptacle[demo]
    rows = np.nonzero(changed)[0]
    desc, priv = batch["descriptor"].copy(), batch["privileged"].copy()
    other = table.receptacle_position[demo[rows]]
    desc[rows, 10:16] = table.receptacle[demo[rows]]
    priv[rows, 5:7] = other + (priv[rows, 5:7] - priv[rows, 3:5])
    priv[rows, 3:5] = other
    out = {**batch, "descriptor": desc, "privileged": priv, "relabelled_push": changed}
    if "centre" in batch:  # a push's receptacle and goal, as the perception is trained on them
        out["centre"] = batch["centre"].copy()
        out["centre"][rows] = priv[rows, 3:7]
    return out


COLOUR_SLOTS = (slice(0, 3), slice(3, 6), slice(10, 13), slice(13, 16))
"""The descriptor's RGB triples: the object's colour mean and std, the receptacle's."""


def colour_augment(images: np.ndarray, descriptors: np.ndarray, rng: np.random.Generator):
    """Each frame's RGB channels in a random order and its brightness scaled by 0.75-1.05,
    with the descriptor's colour means and standard deviations changed alike."""
    n = len(images)
    perms = np.stack([rng.permutation(3) for _ in range(n)])
    scale = rng.uniform(0.75, 1.05, n).astype(np.float32)
    out = np.take_along_axis(images, perms[:, None, None, :], axis=-1).astype(np.float32) * scale[:, None, None, None]
    desc = descriptors.copy()
    for s in COLOUR_SLOTS:
        desc[:, s] = np.take_along_axis(descriptors[:, s], perms, axis=1) * scale[:, None]
    return out.clip(0, 255).astype(np.uint8), desc


def tensors(batch: dict) -> tuple[torch.Tensor, ...]:
    images = images_to_tensor(batch["image"])
    return (images, *(torch.as_tensor(batch[k]) for k in ("state", "descriptor", "privileged", "action")))


def coordinate_errors(
    estimate: torch.Tensor, privileged: torch.Tensor, pre_grasp: torch.Tensor, still: torch.Tensor | None = None
) -> dict[str, np.ndarray]:
    """Absolute errors in cm per coordinate: ``object`` (N_pick_pre_grasp, 3) on pick frames
    before the grasp, ``receptacle`` (N_rest, 2) on the other frames, ``goal`` on push frames
    and (given ``still``) ``goal_still`` on the push frames before the receptacle moves."""
    err = ((estimate[:, :7] - privileged[:, :7]).abs() * 100).numpy()
    push = privileged[:, 7].numpy() > 0.5
    pre = pre_grasp.numpy().astype(bool)
    out = {"object": err[~push & pre, 0:3], "receptacle": err[push | ~pre, 3:5], "goal": err[push, 5:7]}
    if still is not None:
        out["goal_still"] = err[push & still.numpy().astype(bool), 5:7]
    return out


class PerceptionTrainable:
    kind = PerceiveActPolicy.kind

    def __init__(self, dataset: PrimitiveDataset, cfg: BCConfig, seed: int, options: PerceptionOptions):
        from ohil.sim.camera import camera_model
        from ohil.sim.tasks import slot_offset

        dataset.require_robot()
        self.dataset, self.cfg, self.seed, self.options = dataset, cfg, seed, options
        if cfg.shift:
            raise UserError("the perception reads the camera's geometry: train it with --shift 0")
        oracle, self.controller_source = _load_controller(options.controller)
        torch.manual_seed(seed)
        env = dataset.attrs.get("env_config") or {}
        camera = camera_model(env.get("camera", "far"))
        release = options.release_point
        self.train_frames = perception_frames(dataset, ("train",), release)
        relabels = options.relabel or options.relabel_push
        self.relabel_table = relabel_table(dataset, self.train_frames.names) if relabels else None
        if options.validation_data is not None:
            val = PrimitiveDataset(options.validation_data)
            if val.image_shape != dataset.image_shape or (val.attrs.get("env_config") or {}).get("camera") != env.get(
                "camera"
            ):
                raise DataError(
                    f"{val.path}: made with another camera or image size than {dataset.path}; make the validation "
                    "store with the same preset"
                )
            self.val_frames, self.validation_split = perception_frames(val, ("train", "valid"), release), str(val.path)
        elif dataset.demo_names("valid", "robot"):
            self.val_frames, self.validation_split = perception_frames(dataset, ("valid",), release), "valid"
        else:
            warnings.warn(f"{dataset.path}: no validation subtasks; validating on training frames", stacklevel=2)
            self.val_frames, self.validation_split = self.train_frames, "train"
        push = self.train_frames.arrays["privileged"][:, 7] > 0.5
        self.push_idx, self.pick_idx = np.nonzero(push)[0], np.nonzero(~push)[0]
        if options.push_share and not (len(self.push_idx) and len(self.pick_idx)):
            raise DataError(
                f"{dataset.path}: --push-share needs both push and pick & place demos in the training split"
            )
        a = self.train_frames.arrays
        self.slot_idx = np.nonzero(a["bin_pick"] & a["pre_grasp"])[0]
        if options.slot_share and not len(self.slot_idx):
            raise DataError(f"{dataset.path}: --slot-share needs bin picks in the training split, and it has none")
        rng = np.random.default_rng([seed, 1])
        self.val_idx = rng.choice(len(self.val_frames), min(VAL_FRAMES, len(self.val_frames)), replace=False)
        action_scale = tuple(float(v) for v in dataset.action_std("train"))
        controller_cfg = OracleConfig(
            state_dim=a["state"].shape[1], privileged_dim=a["privileged"].shape[1], action_dim=a["action"].shape[1],
            action_scale=action_scale, release_point=release,
        )  # fmt: skip
        if oracle is not None:
            controller_cfg = oracle.config
            if oracle.config.release_point != release:
                raise UserError(_release_mismatch(f"--controller {options.controller}", oracle.config.release_point))
        perception = PerceptionConfig(
            image_size=dataset.image_shape,
            state_dim=a["state"].shape[1],
            filters=options.filters,
            window=options.window,
            camera=camera.to_dict(),
            refine=options.refine,
            refine_points=options.refine_points,
            refine_scale=options.refine_scale,
            # jitter the crops in trunk pixels, whatever the image's size
            refine_jitter=options.refine_jitter
            * dataset.image_shape[0]
            / (options.trunk_size or dataset.image_shape[0]),
            refine_coords=options.refine_coords,
            correction_keypoints=options.correction_keypoints,
            film=options.film,
            trunk_size=None if options.trunk_size is None else (options.trunk_size, options.trunk_size),
            displaced_goal=options.displaced_goal,
            release_slots=slot_offset("bin") if release else 0.0,
            slot_crop=options.slot_crop,
            slot_window=options.slot_window,
        )
        self.model = PerceiveActPolicy(PerceiveActConfig(perception, controller_cfg, options.hold))
        if oracle is not None:
            self.model.controller.load_state_dict(oracle.state_dict())
        self.init_source = None
        if options.init is not None:
            from ohil.checkpoints import load_checkpoint

            ckpt = load_checkpoint(options.init, PerceiveActPolicy.kind)
            members = ckpt["config"]["task"]["model"].get("controllers", 1)
            if members > 1 and oracle is None:
                raise UserError(
                    f"--init {options.init}: its controller is the mean of {members} (`ohil train ensemble`), which "
                    "training does not take: add --controller ORACLE to train one controller on its perception"
                )
            if oracle is None and ckpt["config"]["task"]["model"]["controller"].get("release_point", False) != release:
                raise UserError(_release_mismatch(f"--init {options.init}'s controller", not release))
            if oracle is not None:  # both: the perception from --init, the controller from --controller
                ckpt = {**ckpt, "model": {k: v for k, v in ckpt["model"].items() if not k.startswith("controller.")}}
            new = _load_init(self.model, ckpt, skip="controller." if oracle is not None else None)
            if options.train_new:
                if not new:
                    raise UserError(
                        f"--train-new: --init {options.init} already has every part of this body, so there is "
                        "nothing new to train; add the part (e.g. --slot-crop) or drop --train-new"
                    )
                self.model.requires_grad_(False)
                for name in new:
                    getattr(self.model.perception, name).requires_grad_(True)
            self.init_source = {"path": str(ckpt["path"]), "step": ckpt["step"], "new_parameters": new}
        self.train_frames.chunk = self.val_frames.chunk = self.model.controller.config.chunk
        if options.controller_mode == "frozen":
            self.model.controller.requires_grad_(False)
        if options.freeze_perception:
            self.model.perception.requires_grad_(False)
        parts = dict(self.model.perception.named_children())
        for name in options.keep:
            if name not in parts or not any(True for _ in parts[name].parameters()):
                trained = sorted(k for k, m in parts.items() if any(True for _ in m.parameters()))
                raise UserError(f"--keep {name}: this perception has no such part; choose from {trained}")
            parts[name].requires_grad_(False)
        self.error_bank = None
        if options.controller_mode == "errors":
            self.model.perception.requires_grad_(False)
            self.error_bank = ErrorBank.of(self.model.perception, PrimitiveDataset(options.error_data))
            self.relative_time = relative_time(self.train_frames.arrays["demo"])

    def config(self) -> dict:
        return {
            "data": str(self.dataset.path),
            "env_config": self.dataset.attrs.get("env_config"),
            "bc": to_dict(self.cfg),
            "options": to_dict(self.options),
            "controller_source": self.controller_source,
            "init_source": self.init_source,
            "error_bank": None if self.error_bank is None else self.error_bank.summary(),
            "model": to_dict(self.model.config),
            "validation_split": self.validation_split,
            "seed": self.seed,
        }

    def sample_batch(self, step: int) -> dict:
        rng = np.random.default_rng([self.seed, step])
        n = slots = self.cfg.batch_size
        if self.options.slot_share:
            n -= int(round(self.options.slot_share * n))
        if self.options.push_share:
            pushes = int(round(self.options.push_share * n))
            idx = np.r_[rng.choice(self.push_idx, pushes), rng.choice(self.pick_idx, n - pushes)]
        else:
            idx = rng.integers(0, len(self.train_frames), n)
        if slots > n:
            idx = np.r_[idx, rng.choice(self.slot_idx, slots - n)].astype(int)
        batch = self.train_frames.take(idx)
        late = self.options.controller_mode == "estimates" and step >= self.options.controller_start * self.steps
        batch["on_estimates"] = np.full(self.cfg.batch_size, late)  # per row, so that DDP can shard it
        if self.options.relabel:
            batch = relabel(batch, self.relabel_table, self.options.relabel, rng)
        if self.options.relabel_push:
            batch = relabel_pushes(batch, self.relabel_table, self.options.relabel_push, rng)
        if self.options.table_state:
            batch = shuffle_table_states(batch, self.options.table_state, rng, self.options.table_state_of)
        if self.options.colour_augment:
            batch["image"], batch["descriptor"] = colour_augment(batch["image"], batch["descriptor"], rng)
        if self.error_bank is not None:
            push = batch["privileged"][:, 7] > 0.5
            batch["input_error"] = self.error_bank.draw(push, self.relative_time[idx], rng)
        p = self.model.config.perception
        if p.refine and p.refine_jitter:
            batch["jitter"] = (rng.standard_normal((self.cfg.batch_size, 3, 2)) * p.refine_jitter).astype(np.float32)
        return batch

    steps = 1
    """Set by :func:`train_perception_run` (the run's length, for ``controller_start``)."""

    def loss(self, model, batch):
        if "input_error" in batch:  # errors mode: the controller alone, on its inputs to be
            states, privileged = (torch.as_tensor(batch[k]) for k in ("state", "privileged"))
            bc = model.controller.bc_loss(states, privileged, batch)
            bc_err = model.controller.bc_loss(states, privileged + torch.as_tensor(batch["input_error"]), batch)
            return bc + bc_err, {"bc_privileged": float(bc.detach()), "bc_with_errors": float(bc_err.detach())}
        images, states, desc, privileged, actions = tensors(batch)
        jitter = torch.as_tensor(batch["jitter"]) if "jitter" in batch else None
        displaced = torch.as_tensor(batch["displaced"])
        seen = torch.as_tensor(batch["perception_state"]) if "perception_state" in batch else states
        out = model.perception(images, seen, desc, jitter, displaced)  # the true goal kind chooses the goal
        loss, parts = self._perception_loss(model, out, desc, privileged, batch)
        if self.options.controller_mode != "frozen":
            bc = model.controller.bc_loss(states, privileged, batch)
            parts["bc_privileged"] = float(bc.detach())
            loss = loss + bc
            if batch["on_estimates"].all():  # the same pass's estimates, as constants
                bc_est = model.controller.bc_loss(states, out["estimate"].detach(), batch)
                parts["bc_estimates"] = float(bc_est.detach())
                loss = loss + bc_est
        return loss, parts

    def _perception_loss(self, model, out: dict, desc, privileged, batch: dict):
        """The perception's loss of a forward pass ``out`` on ``batch``, with the run's weights."""
        o = self.options
        slots = {}
        if o.release_point:  # the receptacle on its centre, the bin and slot heads on the demo's scene
            bin_pick = torch.as_tensor(batch["bin_pick"])
            slots = {
                "centre": torch.as_tensor(batch["centre"]), "occupied": torch.as_tensor(batch["occupied"]),
                "bin_pick": bin_pick, "slot_mask": bin_pick & torch.as_tensor(batch["pre_grasp"]),
            }  # fmt: skip
        return model.perception.loss_of(
            out, desc, privileged, o.heatmap_weight, self._goal_mask(batch), torch.as_tensor(batch["displaced"]),
            o.point_weight, o.position_loss, **slots,
        )  # fmt: skip

    def _goal_mask(self, batch: dict) -> torch.Tensor | None:
        """The frames whose push goal is trained and validated (None: every frame's)."""
        return torch.as_tensor(batch["still"]) if self.options.goal_frames == "still" else None

    @torch.no_grad()
    def validate(self, model) -> dict[str, float]:
        sums = {"val_loss": 0.0, "val_bc_on_estimates": 0.0}
        kind_wrong, pushes = 0, 0
        spots = {"missed": 0, "occupied": 0, "called_full": 0, "free": 0}  # the slot head's, on bin picks
        errs = {"object": [], "receptacle": [], "goal": [], "goal_still": []}
        for chunk in np.array_split(self.val_idx, max(1, len(self.val_idx) // 256)):
            batch = self.val_frames.take(chunk)
            images, states, desc, privileged, actions = tensors(batch)
            out = model.perception(images, states, desc)  # the goal kind as the head predicts it
            displaced = torch.as_tensor(batch["displaced"])
            loss, _ = self._perception_loss(model, out, desc, privileged, batch)
            if "goal_kind_logit" in out:
                push = privileged[:, 7] > 0.5
                kind_wrong += int(((out["goal_kind_logit"] > 0) != displaced)[push].sum())
                pushes += int(push.sum())
            if "slot_logits" in out:
                mask = torch.as_tensor(batch["bin_pick"] & batch["pre_grasp"])
                occupied, called = torch.as_tensor(batch["occupied"])[mask], (out["slot_logits"] > 0)[mask]
                spots["missed"] += int((occupied & ~called).sum())
                spots["occupied"] += int(occupied.sum())
                spots["called_full"] += int((~occupied & called).sum())
                spots["free"] += int((~occupied).sum())
            est = out["estimate"]
            sums["val_loss"] += float(loss) * len(chunk)
            sums["val_bc_on_estimates"] += float(model.controller.bc_loss(states, est, batch)) * len(chunk)
            pre, still = torch.as_tensor(batch["pre_grasp"]), torch.as_tensor(batch["still"])
            for k, v in coordinate_errors(est, privileged, pre, still).items():
                errs[k].append(v)
        out = {k: v / len(self.val_idx) for k, v in sums.items()}
        if self.error_bank is not None or self.options.freeze_perception:
            # the perception is frozen: choose the controller by its BC on estimates
            out["val_perception_loss"] = out["val_loss"]
            out["val_loss"] = out["val_bc_on_estimates"]
        if pushes:
            out["val_goal_kind_error"] = kind_wrong / pushes
        if spots["occupied"]:  # of the spots that hold an object, called free; of the free ones, called full
            out["val_slot_missed"] = spots["missed"] / spots["occupied"]
            out["val_slot_called_full"] = spots["called_full"] / max(spots["free"], 1)
        for what, names in (("object", "xyz"), ("receptacle", "xy"), ("goal", "xy"), ("goal_still", "xy")):
            e = np.concatenate(errs[what])
            for d, name in enumerate(names):
                out[f"val_{what}_{name}_median_cm"] = float(np.median(e[:, d])) if len(e) else float("nan")
        return out


@torch.no_grad()
def frame_estimates(perception, frames: Frames, idx: np.ndarray, chunk: int = 256) -> np.ndarray:
    """(len(idx), 8) the perception's estimates of those frames, each on its own (no episode
    memory), in chunks of ``chunk`` frames."""
    out = [np.zeros((0, 8), np.float32)]
    for part in np.array_split(idx, max(1, len(idx) // chunk)):
        images, states, desc, _, _ = tensors(frames.take(part))
        out.append(perception(images, states, desc)["estimate"].numpy())
    return np.concatenate(out)


def relative_time(demo: np.ndarray) -> np.ndarray:
    """(N,) each frame's place in its demo, 0 at the first frame and 1 at the last (frames of a
    demo are consecutive, as :class:`~ohil.train.bc.Frames` stores them)."""
    starts = np.r_[0, np.nonzero(np.diff(demo))[0] + 1]
    lengths = np.diff(np.r_[starts, len(demo)])
    index = np.arange(len(demo)) - np.repeat(starts, lengths)
    return (index / np.maximum(np.repeat(lengths, lengths) - 1, 1)).astype(np.float32)


@dataclass
class ErrorBank:
    """A perception's errors (estimate minus truth, the privileged layout's 8 columns) on every
    frame of a store's robot demos, demo by demo: what the controller's inputs look like in
    the closed loop, on textures the perception never trained on."""

    errors: list[np.ndarray]
    """Per demo, (T, 8) float32 (the push flag column 0)."""
    push: np.ndarray
    """(D,) bool: whether each demo is a push."""
    source: str

    @classmethod
    @torch.no_grad()
    def of(cls, perception, dataset: PrimitiveDataset) -> ErrorBank:
        frames = perception_frames(dataset, ("train", "valid"))
        a = frames.arrays
        err = frame_estimates(perception, frames, np.arange(len(frames))) - a["privileged"]
        err[:, 7] = 0.0
        demos = np.unique(a["demo"])
        errors = [err[a["demo"] == d].astype(np.float32) for d in demos]
        push = np.array([a["privileged"][a["demo"] == d][0, 7] > 0.5 for d in demos])
        if not push.any() or push.all():
            raise DataError(f"{dataset.path}: --error-data needs both push and pick & place demos")
        return cls(errors, push, str(dataset.path))

    def draw(self, push: np.ndarray, when: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """(N, 8) errors for N frames: each from a random demo of its kind, at the same
        relative time ``when`` (N,) in [0, 1]."""
        out = np.zeros((len(push), 8), np.float32)
        kinds = {True: np.nonzero(self.push)[0], False: np.nonzero(~self.push)[0]}
        for i, (p, t) in enumerate(zip(push, when, strict=True)):
            e = self.errors[rng.choice(kinds[bool(p)])]
            out[i] = e[int(round(t * (len(e) - 1)))]
        return out

    def summary(self) -> dict:
        pick = np.abs(np.concatenate([e for e, p in zip(self.errors, self.push, strict=True) if not p])) * 100
        push = np.abs(np.concatenate([e for e, p in zip(self.errors, self.push, strict=True) if p])) * 100
        return {
            "source": self.source,
            "demos": len(self.errors),
            "push_demos": int(self.push.sum()),
            "pick_median_abs_cm": np.median(pick[:, :5], 0).round(3).tolist(),
            "push_median_abs_cm": np.median(push[:, 3:7], 0).round(3).tolist(),
        }


def _load_init(model: torch.nn.Module, ckpt: dict, skip: str | None = None) -> list[str]:
    """Start ``model`` from ``ckpt``'s weights. Parts this model adds (a second look on a run
    without one) start fresh and are returned by name, but for those under ``skip`` (loaded
    from elsewhere); a slot look or window takes the place of the checkpoint's slot head, whose weights
    are left out; any other weight that does not fit is an error."""
    from ohil.checkpoints import CheckpointError, load_weights

    if any(k.startswith(("perception.slot_look_head.", "perception.slot_window_head.")) for k in model.state_dict()):
        # a slot look or window replaces the one-sample slot head of an --init release-point body
        ckpt = {**ckpt, "model": {k: v for k, v in ckpt["model"].items() if not k.startswith("perception.slot_head.")}}
    try:
        new = load_weights(model, ckpt, new_ok=True)
    except CheckpointError as err:
        raise CheckpointError(f"--init: {err}; start it with the same --filters, or train from nothing") from err
    return sorted({k.split(".")[1] for k in new if skip is None or not k.startswith(skip)})


def _release_mismatch(what: str, reads_release: bool) -> str:
    said = "a pick's release point" if reads_release else "the receptacle's centre"
    trained = "with" if reads_release else "without"
    return (
        f"{what} reads {said}, so the perception must be trained {trained} --release-point as well (or give a "
        f"controller made by `ohil train oracle` {'without' if reads_release else 'with'} --release-point)"
    )


def _load_controller(path: str | None):
    """The ``--controller`` oracle-state learner and where it came from (None, None without one)."""
    from ohil.checkpoints import CheckpointError
    from ohil.learners import load_learner

    if path is None:
        return None, None
    try:
        oracle, ckpt = load_learner(path)
    except CheckpointError as err:
        raise UserError(f"--controller: {err}; pass an `ohil train oracle` run or checkpoint") from err
    if oracle.kind != "oracle-state":
        raise UserError(
            f"--controller {path}: a {oracle.kind!r} checkpoint; pass an `ohil train oracle` run or checkpoint"
        )
    return oracle, {"path": str(ckpt["path"]), "step": ckpt["step"]}


def train_perception_run(
    data: str | Path,
    out: str | Path,
    preset: str = "default",
    overrides: dict | None = None,
    options: PerceptionOptions | None = None,
    resume: bool = False,
    max_minutes: float | None = None,
    seed: int = 0,
) -> dict:
    """``ohil train conditioned`` (the perception body): the preset's ``perception`` settings
    with ``overrides`` (None values keep the preset's). Returns the loop's summary."""
    from ohil.config import get_preset, with_overrides
    from ohil.train.loop import LoopConfig, train

    cfg = with_overrides(get_preset(preset).perception, overrides)
    task = PerceptionTrainable(PrimitiveDataset(data), cfg, seed, options or PerceptionOptions())
    task.steps = cfg.steps
    loop = LoopConfig.of(cfg, seed)
    return train(task, loop, Path(out), resume=resume, max_minutes=max_minutes)


def compose_ensemble(body: str | Path, controllers: str, out: str | Path) -> dict:
    """Write a perceive-then-act checkpoint whose controller is the mean of several (``ohil
    train ensemble``; no training): ``body``'s perception (a run or checkpoint of ``ohil train
    conditioned``) with ``controllers`` (comma-separated ``ohil train oracle`` or ``train
    conditioned`` checkpoints; the latter give their controllers) acting as one in place of its
    own. The composed checkpoint loads as any other of its kind, so every evaluation and the
    pipeline can use it. Written atomically; returns where its parts came from."""
    from ohil.checkpoints import atomic_save
    from ohil.evaluate.primitives import swap_controller
    from ohil.learners import load_learner
    from ohil.provenance import provenance

    learner, ckpt = load_learner(body)
    if learner.kind != PerceiveActPolicy.kind:
        raise UserError(
            f"{ckpt['path']}: a {learner.kind!r} checkpoint; the body must be a perceive-then-act one (`ohil train "
            "conditioned`)"
        )
    parts = {
        "body": {"path": str(ckpt["path"]), "sha256": ckpt["sha256"], "step": ckpt["step"]},
        "controllers": swap_controller(learner, controllers),
    }
    task = {**ckpt["config"]["task"], "model": to_dict(learner.config), "composed_from": parts}
    config = {**ckpt["config"], "task": task, "provenance": provenance(None)}
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_save({"kind": ckpt["kind"], "config": config, "step": ckpt["step"], "model": learner.state_dict()}, out)
    return parts

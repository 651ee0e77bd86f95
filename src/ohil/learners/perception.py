"""The ladder's conditioned rung as perceive-then-act (``perception``): the default body.

A :class:`~ohil.models.perception.Perception` network, given the image, the robot state and
the context (the told task's appearance descriptor, :func:`~ohil.learners.conditioned.task_descriptor`),
estimates the primitive's task positions; a controller, the oracle-state MLP
(:class:`~ohil.learners.oracle.OracleStatePolicy`), turns the robot state and those
estimates into the action. The controller was trained on true positions (DART data) and can
be fine-tuned on the perception's own estimates (``ohil train conditioned --controller-mode``).

It is told the task (``reads = {"task"}``) and reads nothing else: the evaluator hands it
``task_descriptor(spec)`` and it never looks at the spec's positions or texture ids, nor at the
privileged state. The end-to-end network (``conditioned``) stays as its own kind, for data
with no positions to supervise a perception with.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import nn
from torch.func import functional_call

from ohil.errors import UserError
from ohil.learners import MEMORY, Params, register
from ohil.learners.conditioned import DESCRIPTOR_DIM, told_descriptor
from ohil.learners.oracle import ControllerEnsemble, OracleConfig, OracleStatePolicy
from ohil.models.locator import Locator, LocatorConfig
from ohil.models.perception import Perception, PerceptionConfig
from ohil.models.verifier import MAPS, Verifier, VerifierConfig, choose

CONSTANTS = "perception constants"
"""The episode memory's key for :meth:`ohil.models.perception.Perception.episode_constants`
(set to None, the episode convolves every channel at every frame, as a step did before them;
``benchmarks/control_step.py`` times both)."""
PUSH_FRAMES, PUSH_OFFSET = "push frames", "push offset"
"""The episode memory's keys for the push frames seen so far (from 0) and the last located
offset of a push's receptacle from the body's own estimate (:attr:`PerceiveActConfig.locate_every`)."""
TARGET, GRIPPED = "located target", "gripped"
"""The episode memory's keys for a pick's target as the target locator found it on the first
frame, and whether the controller has closed the fingers since (then the target is the
perception's own again, as it moves with the hand)."""

HOLDABLE = {
    "goal": "a push's goal (the estimate's columns 5:7), which does not move and which the "
    "pushed receptacle covers or leaves",
    "receptacle": "a pick's receptacle and goal (columns 3:7), which the carried object and the arm cover",
}
"""What the body can hold for the episode: estimated on the episode's first frame, then kept."""


def check_hold(hold) -> tuple[str, ...]:
    """``hold`` as a tuple of :data:`HOLDABLE` names; a one-line error names an unknown one."""
    hold = tuple(hold)
    unknown = [h for h in hold if h not in HOLDABLE]
    if unknown:
        raise UserError(f"cannot hold {unknown}: the body holds {sorted(HOLDABLE)} (or nothing)")
    return hold


@dataclass
class PerceiveActConfig:
    """Perception plus controller."""

    perception: PerceptionConfig = field(default_factory=PerceptionConfig)
    controller: OracleConfig = field(default_factory=OracleConfig)
    hold: tuple[str, ...] = ()
    """Estimates held for the episode from its first frame (names of :data:`HOLDABLE`): the
    points that do not move in a primitive, read while nothing covers them. Only a rollout
    holds (its parameters come from :func:`ohil.learners.begin_episode`); training and
    batched calls without an episode memory estimate every frame."""
    hold_frames: int = 1
    """The held points are the per-coordinate median of the episode's first this-many estimates
    (:func:`hold_estimate`), so that one bad first frame (the other container found once) does
    not stand for the whole episode; 1: the first frame's alone."""
    track_sd: float = 0.0
    """Follow the second look's points from frame to frame: each crop is centred on the peak
    of its first heat map times a Gaussian prior of this many image pixels around where the
    point was found a frame ago (:func:`~ohil.models.perception.track_prior`); 0: every
    frame on its own. Like ``hold``, only a rollout with an episode memory tracks."""
    push_margin_cm: float = 0.0
    """A push's displaced goal (a container's) moved this many cm on past where it is estimated,
    along the push (from the receptacle's first estimate toward the goal; :func:`push_past`; a
    bin's marker stays where it is seen). The controllers stop a push where the receptacle's
    estimate meets the goal, with no margin of their own: on the true positions, a container
    read 2 cm ahead along the push is pushed far enough in 4 of 36 validation trials
    (``scripts/offset_curve.py --lead-cm``). 0: the goal as estimated. Like ``hold``, only a
    rollout with an episode memory moves it."""
    verifier: VerifierConfig | None = None
    """A receptacle verifier (``ohil train verifier``; :mod:`ohil.models.verifier`): on a
    rollout's first frame, when the scene heads call the receptacle a container, it chooses
    among the receptacle map's peaks the one that shows the container the descriptor names, and
    the second look follows that one for the episode. None: no verifier."""
    verify: bool = True
    """Whether a body with a verifier uses it, and its target verifier (``ohil evaluate primitives
    --no-verify``: off)."""
    locator: LocatorConfig | None = None
    """A receptacle locator (``ohil train locator``; :mod:`ohil.models.locator`): on a pick's
    first frame (whenever the scene heads run), it moves the receptacle's estimate to where a
    crop of the frame's own pixels around it puts the receptacle's centre, before the release
    rule reads it. None: no locator."""
    locate: bool = True
    """Whether a body with a locator uses it (``ohil evaluate primitives --no-locate``: off)."""
    target_locator: LocatorConfig | None = None
    """A target locator (``ohil train locator --point target``): on a pick's first frame it finds the
    target object's centre in a crop around the body's estimate, and the body holds that point
    until the controller first closes the fingers (the object stands still until then). None: no
    target locator."""
    target_verifier: VerifierConfig | None = None
    """A target verifier (``ohil train verifier --point target``; needs a target locator): on a
    pick's first frame it chooses among the target map's peaks the one that shows the object the
    descriptor names, and the target locator starts from it (from the body's own estimate where
    that is the map's own peak). None: none."""
    push_locator: LocatorConfig | None = None
    """A push's receptacle locator (``ohil train locator --point pushed``, trained on frames from
    within expert pushes, which turns ``locate_push`` on). None: none."""
    locate_every: int = 1
    """A push's receptacle is located on every this-many-th frame (the first, then every
    ``locate_every``-th); on the frames between, the body's own estimate moved by the last located
    offset (``ohil evaluate primitives --locate-every``): a push locator's cost a frame divided by
    this. 1: every frame."""
    locate_push: bool = False
    """Whether a push's receptacle is located, on every frame (or every :attr:`locate_every`-th; the
    first frame perceived again, so that a displaced goal reads it; ``ohil evaluate primitives --locate-push/--no-locate-push``):
    by the push locator, or on a body without one by the pick's receptacle locator (a pilot: that
    locator saw no hand beside its receptacle). Off: a push's receptacle is the body's own."""
    controllers: int = 1
    """How many controllers (of ``controller``'s config, trained apart) act as one, the mean of
    their actions (:class:`~ohil.learners.oracle.ControllerEnsemble`): ``ohil train ensemble``
    composes such a body from trained parts."""

    def __post_init__(self) -> None:
        if isinstance(self.perception, dict):
            self.perception = PerceptionConfig(**self.perception)
        if isinstance(self.controller, dict):
            self.controller = OracleConfig(**self.controller)
        if isinstance(self.verifier, dict):
            self.verifier = VerifierConfig(**self.verifier)
        if isinstance(self.target_verifier, dict):
            self.target_verifier = VerifierConfig(**self.target_verifier)
        if isinstance(self.locator, dict):
            self.locator = LocatorConfig(**self.locator)
        if isinstance(self.target_locator, dict):
            self.target_locator = LocatorConfig(**self.target_locator)
        if isinstance(self.push_locator, dict):
            self.push_locator = LocatorConfig(**self.push_locator)
        for name, want in (("locator", "receptacle"), ("target_locator", "target"), ("push_locator", "pushed")):
            got = getattr(self, name)
            if got is not None and got.point != want:
                raise UserError(f"{name} must find the {want}, got a locator of the {got.point}")
        self.locate = bool(self.locate)
        self.locate_push = bool(self.locate_push)
        self.locate_every = check_locate_every(self.locate_every)
        for name, want in (("verifier", "receptacle"), ("target_verifier", "target")):
            got = getattr(self, name)
            if got is not None and got.point != want:
                raise UserError(f"{name} must check the {want}, got a verifier of the {got.point}")
        if self.target_verifier is not None and self.target_locator is None:
            raise UserError(
                "a target verifier starts the target locator: train one first (`ohil train locator --point target`)"
            )
        if self.verifier is not None and (not self.perception.refine or self.perception.refine_points < 2):
            raise UserError("a receptacle verifier needs a second look on the receptacle (--refine, --refine-points 2)")
        self.verify = bool(self.verify)
        if self.perception.context_dim != DESCRIPTOR_DIM:
            raise UserError(f"the conditioned rung's context is the {DESCRIPTOR_DIM}-d descriptor")
        self.hold = check_hold(self.hold)
        self.hold_frames = check_hold_frames(self.hold_frames)
        self.track_sd = check_track(self.track_sd, self.perception)
        self.push_margin_cm = check_push_margin(self.push_margin_cm)
        self.controllers = int(self.controllers)
        if self.controllers < 1:
            raise UserError(f"controllers must be at least 1, got {self.controllers}")
        if self.controllers > 1 and (self.controller.clock or self.controller.chunk > 1):
            raise UserError("an ensemble of controllers takes one-action controllers only (no grip clock, no chunks)")


def check_locate_every(frames) -> int:
    """``frames`` as how often a push's receptacle is located (>= 1, a whole number); a one-line
    error otherwise."""
    if int(frames) != frames or frames < 1:
        raise UserError(f"--locate-every {frames}: a push's receptacle is located every N frames, N >= 1 (whole)")
    return int(frames)


def check_track(sd, perception: PerceptionConfig) -> float:
    """``sd`` as a tracking width (image pixels, 0: off); a one-line error if it is negative or
    the perception has no second look to follow its points with."""
    sd = float(sd)
    if sd < 0 or (sd and not perception.refine):
        raise UserError(f"--track {sd:g}: needs a value >= 0 and a perception with a second look (--refine)")
    return sd


def check_hold_frames(frames) -> int:
    """``frames`` as a count of frames to hold from (>= 1); a one-line error otherwise."""
    if int(frames) != frames or frames < 1:
        raise UserError(f"--hold-frames {frames}: the held points need at least 1 frame (a whole number)")
    return int(frames)


def check_push_margin(cm) -> float:
    """``cm`` as a push margin (cm, >= 0); a one-line error otherwise."""
    cm = float(cm)
    if not cm >= 0:
        raise UserError(f"--push-margin {cm:g}: the margin is a distance past the goal, in cm (>= 0)")
    return cm


def push_past(estimate: torch.Tensor, memory: dict, cm: float, displaced: torch.Tensor | None = None) -> torch.Tensor:
    """``estimate`` (N, 8) with a push's goal moved ``cm`` further along the push: away from
    where the receptacle was first estimated (the episode's first call keeps it in
    ``memory["push_from"]``), the push flag (column 7) saying whether it is a push.

    Only a displaced goal moves (a container's bare spot, done once the container has moved at
    least that far); a bin must end within reach of its marker, so a goal moved past the marker
    would be a miss. ``displaced`` is the perception's goal-kind logit (> 0: displaced) on the
    first call, whose verdict the episode keeps; None (a perception without that head): every
    push moves. A pick's estimate, or ``cm`` 0, comes back as it was."""
    if not cm or not bool(estimate[0, 7] > 0.5):
        return estimate
    if "push_from" not in memory:
        memory["push_from"] = estimate[:1, 3:5].clone()
        memory["push_past"] = displaced is None or bool(displaced.reshape(-1)[0] > 0)
    if not memory["push_past"]:
        return estimate
    start = memory["push_from"]
    along = estimate[:, 5:7] - start
    estimate = estimate.clone()
    estimate[:, 5:7] += cm / 100 * along / along.norm(dim=-1, keepdim=True).clamp_min(1e-6)
    return estimate


def hold_estimate(estimate: torch.Tensor, memory: dict, hold: tuple[str, ...], frames: int = 1) -> torch.Tensor:
    """``estimate`` (N, 8) with the held points replaced by the episode's first estimates of them.

    ``memory`` is the episode's (empty at its start): each of the first ``frames`` calls adds
    its first row's estimate there, and every row of that call and of every later one gets the
    held columns from the per-coordinate median of those so far (``memory["first"]``; with one
    frame, that frame's estimate). ``memory["filling"]`` says whether more frames are to come.
    The push flag (column 7) says which points apply: a push's goal, or a pick's receptacle and
    goal.
    """
    if not hold:
        return estimate
    if "first" not in memory or memory.get("filling"):
        seen = memory.setdefault("seen", [])
        seen.append(estimate[:1].clone())
        memory["first"] = torch.cat(seen).median(0, keepdim=True).values if len(seen) > 1 else seen[0]
        memory["filling"] = len(seen) < frames
    first = memory["first"]
    columns = held_columns(hold, bool(first[0, 7] > 0.5))
    if columns is None:
        return estimate
    estimate = estimate.clone()
    estimate[:, columns] = first[:, columns]
    return estimate


def held_columns(hold: tuple[str, ...], push: bool) -> slice | None:
    """The estimate's columns that ``hold`` keeps for a push (its goal) or a pick (its
    receptacle and goal); None: none."""
    if push:
        return slice(5, 7) if "goal" in hold else None
    return slice(3, 7) if "receptacle" in hold else None


class PerceiveActPolicy(nn.Module):
    kind = "perception"
    needs_actions = False
    reads = frozenset({"task"})

    @property
    def release_point(self) -> bool:
        """Whether its estimates and its controller give a pick's release point (the receptacle's
        free spot), as ``privileged_state(release=True)`` does, not the receptacle's centre."""
        return self.config.controller.release_point

    def __init__(self, config: PerceiveActConfig):
        super().__init__()
        self.config = config
        self.perception = Perception(config.perception)
        members = [OracleStatePolicy(config.controller) for _ in range(config.controllers)]
        self.controller = members[0] if len(members) == 1 else ControllerEnsemble(members)
        self.verifier = Verifier(config.verifier) if config.verifier is not None else None
        self.target_verifier = Verifier(config.target_verifier) if config.target_verifier is not None else None
        self.locator = Locator(config.locator) if config.locator is not None else None
        self.target_locator = Locator(config.target_locator) if config.target_locator is not None else None
        self.push_locator = Locator(config.push_locator) if config.push_locator is not None else None

    @property
    def hold(self) -> tuple[str, ...]:
        """What a rollout holds for the episode (settable: ``ohil evaluate primitives --hold``)."""
        return self.config.hold

    @hold.setter
    def hold(self, value) -> None:
        self.config.hold = check_hold(value)

    @property
    def hold_frames(self) -> int:
        """How many first frames the held points come from (settable: ``ohil evaluate primitives
        --hold-frames``)."""
        return self.config.hold_frames

    @hold_frames.setter
    def hold_frames(self, value: int) -> None:
        self.config.hold_frames = check_hold_frames(value)

    @property
    def track_sd(self) -> float:
        """The tracking prior's width in image pixels (settable: ``ohil evaluate primitives --track``)."""
        return self.config.track_sd

    @track_sd.setter
    def track_sd(self, value: float) -> None:
        self.config.track_sd = check_track(value, self.config.perception)

    @property
    def push_margin_cm(self) -> float:
        """How far past its estimated goal a push aims, cm (settable: ``ohil evaluate primitives
        --push-margin``)."""
        return self.config.push_margin_cm

    @push_margin_cm.setter
    def push_margin_cm(self, value: float) -> None:
        self.config.push_margin_cm = check_push_margin(value)

    @property
    def verify(self) -> bool:
        """Whether a rollout uses its verifiers, the receptacle's and the target's (settable:
        ``ohil evaluate primitives --no-verify``); a body without one has nothing to set."""
        return self._verifiers() and self.config.verify

    def _verifiers(self) -> bool:
        return self.verifier is not None or self.target_verifier is not None

    @verify.setter
    def verify(self, value: bool) -> None:
        if not self._verifiers() and value:
            raise UserError("--verify: this body has no receptacle verifier (`ohil train verifier` adds one)")
        self.config.verify = bool(value)

    @property
    def locate(self) -> bool:
        """Whether a rollout uses its locators (settable: ``ohil evaluate primitives
        --no-locate``); a body without one has nothing to set."""
        return self._locators() and self.config.locate

    def _locators(self) -> bool:
        return any(x is not None for x in (self.locator, self.target_locator, self.push_locator))

    @locate.setter
    def locate(self, value: bool) -> None:
        if not self._locators() and value:
            raise UserError("--locate: this body has no receptacle locator (`ohil train locator` adds one)")
        self.config.locate = bool(value)

    @property
    def locate_push(self) -> bool:
        """Whether a rollout locates a push's receptacle, on every frame (settable: ``ohil evaluate
        primitives --locate-push/--no-locate-push``)."""
        located = self.push_locator is not None or self.locator is not None
        return self.locate and self.config.locate_push and located

    @locate_push.setter
    def locate_push(self, value: bool) -> None:
        if self.locator is None and self.push_locator is None and value:
            raise UserError("--locate-push: this body has no receptacle locator (`ohil train locator` adds one)")
        self.config.locate_push = bool(value)

    @property
    def locate_every(self) -> int:
        """How often a rollout locates a push's receptacle, in frames (settable: ``ohil evaluate
        primitives --locate-every``)."""
        return self.config.locate_every

    @locate_every.setter
    def locate_every(self, value: int) -> None:
        self.config.locate_every = check_locate_every(value)

    @property
    def image_size(self) -> tuple[int, int]:
        return self.config.perception.image_size

    # -- the learner contract: "adapting" is being told the demo's task.
    def adapt_to(self, demo=None, task=None) -> Params:
        return {"context": told_descriptor(task)}

    def unadapted(self) -> Params:
        """No task told: a zero descriptor (shows how much the perception relies on it)."""
        return {"context": torch.zeros(DESCRIPTOR_DIM)}

    def begin(self, params: Params) -> Params:
        """``params`` for a fresh episode: with an empty memory for what it holds."""
        return {**params, MEMORY: {}}

    @torch.no_grad()
    def explain(self, params: Params, image, state) -> dict[str, torch.Tensor]:
        """The actions and what led to them: ``estimate`` (N, 8), heat-map ``logits`` and ``uv``.

        With an episode memory (``params`` from :meth:`begin`) the :attr:`hold` points come
        from the episode's first frame; ``estimate`` is then what the controller acted on.
        """
        context = params["context"]
        perception = {k[len("perception.") :]: v for k, v in params.items() if k.startswith("perception.")}
        memory = params.get(MEMORY)
        track = memory.get("track") if memory is not None and self.track_sd else None
        if track is not None and len(track) != len(image):
            track = track[:1].expand(len(image), -1, -1)
        kwargs = {"track": track, "track_sd": self.track_sd, "scene": not self._scene_held(memory)}
        if memory is not None:  # the episode's context through the first convs once (None: every frame)
            kwargs["constants"] = memory.setdefault(CONSTANTS, {})
        verifying = memory is not None and self.verify and self.verifier is not None
        if verifying and memory.get("look_at") is not None:
            kwargs.update(look_at=memory["look_at"].expand(len(image), -1, -1), look_within=self.verifier.config.window)

        def perceive():
            if perception:
                return functional_call(self.perception, perception, (image, state, context), kwargs)
            return self.perception(image, state, context, **kwargs)

        out = perceive()
        if verifying and "look_at" not in memory:  # the episode's first frame
            why = self._choose_receptacle(out, image, context, memory)
            if why is not None and int(why["chosen"][0]) != 0:  # not the map's own peak: look again, there
                kwargs.update(
                    look_at=memory["look_at"].expand(len(image), -1, -1), look_within=self.verifier.config.window
                )
                out = perceive()
            if why is not None:
                out["verifier"] = why
        push = bool(out["estimate"][-1, 7] > 0.5)
        # the receptacle: a pick's on the frames that run its scene heads (its release point, then
        # held); a push's, with locate_push, on every frame (the first perceived again for its goal)
        locator = self._receptacle_locator(push) if memory is not None and self.locate else None
        if locator is not None and (push or kwargs["scene"]):
            out = self._locate_receptacle(
                out, image, context, perceive if kwargs["scene"] else None, kwargs, locator, memory if push else None
            )
        if verifying and memory.get("look_at") is not None:
            memory["look_at"] = memory["look_at"].clone()
            memory["look_at"][:, 1] = out["crop_uv"][-1:, 1].detach()
        if memory is not None and self.track_sd:
            memory["track"] = out["crop_uv"][-1:].detach().clone()
        if memory is not None:
            out["estimate"] = hold_estimate(out["estimate"], memory, self.hold, self.hold_frames)
            kind = out.get("goal_kind_logit")
            out["estimate"] = push_past(out["estimate"], memory, self.push_margin_cm, kind)
        holding = memory is not None and self.locate and self.target_locator is not None
        if holding and not memory.get(GRIPPED) and not push:
            out = self._hold_target(out, image, context, memory)
        out["action"] = self.controller.control(state, out["estimate"], memory)
        if holding and bool(out["action"][-1, -1] > 0):  # its own first close: the target moves from now on
            memory[GRIPPED] = True
        return out

    def _hold_target(self, out: dict, image, context, memory: dict) -> dict:
        """``out`` with a pick's target where the target locator found it on the episode's first
        frame (kept in ``memory[TARGET]``), on its plane at the object's half height; on that
        frame also where it was (``located_target``: ``from`` and ``to``, image pixels)."""
        if TARGET not in memory:
            ctx = context.expand(len(image), -1) if context.dim() == 1 else context
            z = self.perception.plane_heights(ctx)[:, 0]
            start = out["estimate"][:, :2]
            if self.target_verifier is not None and self.config.verify:
                start, out["target_verifier"] = self._choose_target(out, image, ctx, z)
            where, out["located_target"] = self._located(self.target_locator, image, start, z, ctx)
            memory[TARGET] = where[-1:].clone()
        held = memory[TARGET].expand(len(out["estimate"]), -1)
        out["estimate"] = torch.cat([held, out["estimate"][:, 3:]], -1)
        return out

    def _choose_target(self, out: dict, image, context, z) -> tuple[torch.Tensor, dict]:
        """Where the target locator starts on a pick's first frame: the target verifier's pick
        among the target map's peaks, on the target's plane (the body's own estimate where the
        pick is the map's own peak), and what decided (:func:`~ohil.models.verifier.choose`)."""
        logits = out["logits"][:, MAPS["target"]]
        picked, why = choose(self.target_verifier, image, logits, context, self.perception.config.image_size)
        at = self.perception.back_project(picked, z)[:, :2]
        own = (why["chosen"] == 0)[:, None]
        return torch.where(own, out["estimate"][:, :2], at), why

    def act(self, params: Params, image, state, privileged=None) -> torch.Tensor:
        return self.explain(params, image, state)["action"]

    def _choose_receptacle(self, out: dict, image, context, memory: dict) -> dict | None:
        """On an episode's first frame (``out`` its perception): where the receptacle is to be
        looked for from now on (``memory["look_at"]``, NaN for the other points), the verifier's
        pick among the receptacle map's peaks when the scene heads call it a container, and what
        decided (:func:`~ohil.models.verifier.choose`); None (and no window) for a bin."""
        memory["look_at"] = None
        if not _container(out):
            return None
        ctx = context.reshape(-1, context.shape[-1])[-1:]
        picked, why = choose(
            self.verifier, image[-1:], out["logits"][-1:, MAPS["receptacle"]], ctx, self.perception.config.image_size
        )
        look = torch.full((1, self.perception.config.refine_points, 2), float("nan"))
        look[:, 1] = picked
        memory["look_at"] = look
        return why

    def _receptacle_locator(self, push: bool):
        """The locator that moves the receptacle's estimate: a pick's (on its scene frames), or with
        ``locate_push`` a push's (on every frame: the push locator, else the pick's); None: none."""
        if not push:
            return self.locator
        if not self.config.locate_push:
            return None
        return self.push_locator if self.push_locator is not None else self.locator

    def _locate_receptacle(
        self, out: dict, image, context, perceive, kwargs: dict, locator, memory: dict | None = None
    ) -> dict:
        """``out`` with its receptacle where the locator finds it, from the receptacle's estimate
        before the release rule (``centre``), and where it was (``located``: ``from`` and ``to``,
        image pixels) for a caller that records it. With ``perceive`` the frame is perceived again
        with that receptacle, so that the scene heads read it (a pick's release point, a push's
        displaced goal); without, only the estimate's receptacle columns move. With a push's
        ``memory`` and :attr:`locate_every` > 1, the frames between located ones move the
        receptacle by the last located offset (``memory[PUSH_OFFSET]``)."""
        before = out.get("centre", out["estimate"])[:, 3:5]
        if memory is not None:
            frame = memory[PUSH_FRAMES] = memory.get(PUSH_FRAMES, -1) + 1
            if frame % self.config.locate_every and PUSH_OFFSET in memory:
                xy = before + memory[PUSH_OFFSET]
                out["estimate"] = torch.cat([out["estimate"][:, :3], xy, out["estimate"][:, 5:]], -1)
                return out
        z = torch.full_like(before[:, 0], self.perception.config.receptacle_z)
        ctx = context.expand(len(image), -1) if context.dim() == 1 else context
        held = kwargs.get("constants")  # the episode's; the locator's own beside the perception's
        constants = None if held is None else held.setdefault(f"locator {id(locator)}", {})
        where, located = self._located(locator, image, before, z, ctx, constants)
        xy = where[:, :2]
        if memory is not None:
            memory[PUSH_OFFSET] = (xy - before)[-1:].detach().clone()
        if perceive is not None:
            kwargs["receptacle_at"] = xy
            out = perceive()
            del kwargs["receptacle_at"]
        else:
            out["estimate"] = torch.cat([out["estimate"][:, :3], xy, out["estimate"][:, 5:]], -1)
        out["located"] = located
        return out

    def _located(
        self, locator, image, xy: torch.Tensor, z: torch.Tensor, context, constants: dict | None = None
    ) -> tuple[torch.Tensor, dict]:
        """Where ``locator`` finds its point from the estimate ``xy`` (N, 2) on the plane at height
        ``z`` (N,): (N, 3) on that plane, and the image points it looked from and found it at
        (``from`` and ``to``). ``constants``: the episode's dict for this locator
        (:meth:`~ohil.models.locator.Locator.locate`)."""
        p = self.perception
        start = p.project(torch.cat([xy, z[:, None]], -1))
        found = locator.locate(image, start, context, constants=constants)
        return p.back_project(found, z), {"from": start, "to": found}

    def _scene_held(self, memory: dict | None) -> bool:
        """Whether the episode already holds every column the perception's scene heads write
        (a pick's release point, a push's displaced goal): then they need not run, and the
        estimate the controller acts on is the same."""
        if memory is None or "first" not in memory or memory.get("filling"):
            return False
        push = bool(memory["first"][0, 7] > 0.5)
        columns, held = self.perception.scene_columns(push), held_columns(self.hold, push)
        if columns is None:
            return True
        return held is not None and held.start <= columns.start and columns.stop <= held.stop


def _container(out: dict) -> bool:
    """Whether a first frame's scene heads call the receptacle a container: a push's goal kind
    says displaced (a container's bare spot), a pick's bin head says no bin (first row; a head
    the body lacks counts as yes)."""
    push = bool(out["estimate"][0, 7] > 0.5)
    head = out.get("goal_kind_logit") if push else out.get("bin_logit")
    if head is None:
        return True
    return bool(head.reshape(-1)[0] > 0) if push else bool(head.reshape(-1)[0] <= 0)


def _body_setting(name: str) -> property:
    """A property that reads and sets ``self.body``'s attribute ``name`` (its checks apply)."""
    return property(lambda self: getattr(self.body, name), lambda self, value: setattr(self.body, name, value))


class OneShotOnBody(nn.Module):
    """What the one-shot learners on this body share: the body (perception and controller,
    whose ``explain`` acts on a context in ``params``), the mean training context and the
    learner contract's ``act``. A subclass says how a demonstration becomes the context."""

    needs_actions = False
    reads = frozenset()

    def __init__(self, body: PerceiveActConfig):
        super().__init__()
        self.body = PerceiveActPolicy(body)
        self.register_buffer("mean_context", torch.zeros(body.perception.context_dim))

    @property
    def image_size(self) -> tuple[int, int]:
        return self.body.image_size

    @property
    def perception(self) -> Perception:
        """The body's perception (what :mod:`ohil.evaluate.perception_video` draws)."""
        return self.body.perception

    @property
    def frames_read(self) -> int:
        """How many frames of a demo the learner reads (each subclass's config says)."""
        raise NotImplementedError

    def demo_indices(self, length: int) -> torch.Tensor:
        """The frames of a demo of ``length`` frames that it reads: evenly spaced, first to last."""
        from ohil.models.demo_encoder import frame_indices

        return torch.as_tensor(frame_indices(length, self.frames_read))

    @property
    def release_point(self) -> bool:
        return self.body.release_point

    # The body's rollout settings (``ohil evaluate primitives --hold`` and the like), its own.
    hold = _body_setting("hold")
    hold_frames = _body_setting("hold_frames")
    track_sd = _body_setting("track_sd")
    push_margin_cm = _body_setting("push_margin_cm")
    verify = _body_setting("verify")
    locate = _body_setting("locate")
    locate_push = _body_setting("locate_push")
    locate_every = _body_setting("locate_every")

    def begin(self, params: Params) -> Params:
        return self.body.begin(params)

    @torch.no_grad()
    def explain(self, params: Params, image, state) -> dict[str, torch.Tensor]:
        return self.body.explain(params, image, state)

    def act(self, params: Params, image, state, privileged=None) -> torch.Tensor:
        return self.explain(params, image, state)["action"]


@register(PerceiveActPolicy.kind)
def build(task: dict) -> PerceiveActPolicy:
    return PerceiveActPolicy(PerceiveActConfig(**task["model"]))

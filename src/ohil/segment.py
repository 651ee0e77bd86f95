"""Cutting a compound video into primitives with a phase predictor (Algorithm 1, top half).

Frames are fed one at a time from the current segment's start; when the predicted phase
passes ``1 - eps`` the segment closes at that frame and the predictor is reset, so the
next segment starts afresh at the following frame.

Edge rule: a tail after the last crossing that never crosses the threshold still becomes
the last segment (the video ends mid-primitive, or the predictor under-shoots at the end),
unless it is shorter than ``min_tail`` frames, in which case it joins the previous
segment. A crossing at the very first frame of a segment closes a one-frame segment, as
the algorithm says; ``min_length`` (default 1) can ask for longer ones.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ohil.errors import UserError


class StreamingPhase(Protocol):
    """What segmentation needs of a phase predictor."""

    def reset(self) -> None: ...

    def step(self, frame) -> float: ...


class IndexedStream:
    """A :class:`StreamingPhase` fed frame indices instead of frames: ``step(i)`` is
    ``phase_of(i)`` and ``reset()`` calls ``on_reset``. It replays phases known per frame, or
    streams precomputed per-frame features through a predictor's recurrent part."""

    def __init__(self, phase_of: Callable[[int], float], on_reset: Callable[[], None] | None = None):
        self.phase_of, self.on_reset = phase_of, on_reset

    def reset(self) -> None:
        if self.on_reset is not None:
            self.on_reset()

    def step(self, index: int) -> float:
        return self.phase_of(index)


@dataclass
class Segmentation:
    """Segments as (start, end) frame ranges, end exclusive, and the phase of every frame."""

    segments: list[tuple[int, int]]
    phases: np.ndarray = field(repr=False)
    """(T,) the predicted phase of each frame within its segment."""
    eps: float = 0.03

    @property
    def boundaries(self) -> list[int]:
        """End frame (exclusive) of every segment but the last."""
        return [end for _, end in self.segments[:-1]]


def segment(
    phase_predictor: StreamingPhase,
    frames: Iterable,
    eps: float = 0.03,
    min_length: int = 1,
    min_tail: int = 1,
) -> Segmentation:
    """Segment ``frames`` (an iterable of (H, W, 3) uint8) into primitives."""
    if not 0 < eps < 1:
        raise UserError(f"eps must be in (0, 1), got {eps}")
    phases: list[float] = []
    segments: list[tuple[int, int]] = []
    start = 0
    phase_predictor.reset()
    for t, frame in enumerate(frames):
        p = phase_predictor.step(frame)
        phases.append(p)
        if p > 1 - eps and t + 1 - start >= min_length:
            segments.append((start, t + 1))
            start = t + 1
            phase_predictor.reset()
    total = len(phases)
    if total == 0:
        raise UserError("cannot segment an empty video")
    if start < total:
        if segments and total - start < min_tail:
            segments[-1] = (segments[-1][0], total)
        else:
            segments.append((start, total))
    return Segmentation(segments, np.asarray(phases, np.float32), eps)


def with_min_tail(result: Segmentation, min_tail: int) -> list[tuple[int, int]]:
    """The segments :func:`segment` gives with ``min_tail`` from its result with
    ``min_tail=1`` (the stream is the same: only the tail rule differs)."""
    segments = list(result.segments)
    ended_by_crossing = len(result.phases) and result.phases[-1] > 1 - result.eps
    if len(segments) > 1 and not ended_by_crossing and segments[-1][1] - segments[-1][0] < min_tail:
        segments[-2:] = [(segments[-2][0], segments[-1][1])]
    return segments


def label_runs(labels) -> list[tuple[int, int]]:
    """(start, end) frame ranges, end exclusive, of the runs of equal consecutive labels:
    how a labelled episode (primitive indices, LeRobot subtask names) becomes segments."""
    labels = list(labels)
    cuts = [0] + [i for i in range(1, len(labels)) if labels[i] != labels[i - 1]] + [len(labels)]
    return [(a, b) for a, b in zip(cuts[:-1], cuts[1:], strict=True) if b > a]


def segments_from_phases(phases: Iterable[float], eps: float = 0.03) -> list[tuple[int, int]]:
    """Segmentation of a phase curve that is already known per frame (no reset effect).

    Useful to test the threshold logic; real segmentation must use :func:`segment`, since
    the predictor's output after a reset depends on where it was reset.
    """

    values = list(phases)
    return segment(IndexedStream(values.__getitem__), range(len(values)), eps).segments

"""Test-only fault injection: kill this process at a named point, so tests can reproduce a
crash inside a window deterministically (between appending a metrics row and saving its
checkpoint, between writing a data set and renaming it, ...)."""

from __future__ import annotations

import os
import signal

ENV = "OHIL_TEST_KILL_AT"


def kill_point(name: str, step: int | None = None) -> None:
    """SIGKILL this process here when ``$OHIL_TEST_KILL_AT`` is ``name`` (or ``name:step``)."""
    want = os.environ.get(ENV)
    if want and want in (name, f"{name}:{step}"):
        os.kill(os.getpid(), signal.SIGKILL)

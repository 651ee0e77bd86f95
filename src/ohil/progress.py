"""Progress bars that read well in a terminal and in a log file.

``tqdm(...)`` is tqdm's bar when stderr is a terminal. Otherwise (a log file, CI, a pipe) it is
:class:`LogProgress`: the same interface, but it prints whole lines, at most one each
``LOG_EVERY_S`` seconds or each ``LOG_EVERY_FRACTION`` of the total, and a final line; each
line has the count, the rate and the time left, e.g.::

    perception: 2500/10000 (25%) 5.1 step/s, 24:31 left, loss=3.2101

A log of a long run is then a few hundred lines, not megabytes of carriage returns.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable, Iterator
from typing import Any

from tqdm import tqdm as _terminal_tqdm

LOG_EVERY_S = 30.0
LOG_EVERY_FRACTION = 0.1


def _clock(seconds: float) -> str:
    m, s = divmod(int(seconds), 60)
    h, m = divmod(m, 60)
    return f"{h}:{m:02d}:{s:02d}" if h else f"{m:02d}:{s:02d}"


class LogProgress:
    """A line-per-report progress counter with tqdm's interface (the parts ohil uses)."""

    def __init__(
        self,
        iterable: Iterable | None = None,
        desc: str = "",
        total: int | None = None,
        unit: str = "it",
        initial: int = 0,
        disable: bool = False,
        leave: bool = True,
        file=None,
        **_: Any,
    ):
        self.iterable, self.desc, self.unit, self.disable, self.leave = iterable, desc, unit, disable, leave
        if total is None and iterable is not None and hasattr(iterable, "__len__"):
            total = len(iterable)
        self.total, self.n, self.initial = total, initial, initial
        self.file = file or sys.stderr
        self.postfix = ""
        self.start = time.monotonic()
        self._last_t, self._last_n, self._closed = self.start, initial, False

    def __iter__(self) -> Iterator:
        for item in self.iterable:
            yield item
            self.update()
        self.close()

    def __enter__(self) -> LogProgress:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __len__(self) -> int:
        return self.total or 0

    def line(self) -> str:
        elapsed = max(time.monotonic() - self.start, 1e-9)
        rate = (self.n - self.initial) / elapsed
        head = f"{self.desc}: {self.n}" + (f"/{self.total} ({self.n / self.total:.0%})" if self.total else "")
        left = ""
        if self.total and rate > 0 and self.n < self.total:
            left = f", {_clock((self.total - self.n) / rate)} left"
        elif self.n >= (self.total or float("inf")):
            left = f", done in {_clock(elapsed)}"
        return f"{head} {rate:.3g} {self.unit}/s{left}" + (f", {self.postfix}" if self.postfix else "")

    def _maybe_print(self, force: bool = False) -> None:
        if self.disable:
            return
        now = time.monotonic()
        step = LOG_EVERY_FRACTION * self.total if self.total else float("inf")
        if force or now - self._last_t >= LOG_EVERY_S or self.n - self._last_n >= step:
            print(self.line(), file=self.file, flush=True)
            self._last_t, self._last_n = now, self.n

    def update(self, n: int = 1) -> None:
        self.n += n
        self._maybe_print()

    def set_postfix(self, ordered_dict=None, refresh: bool = True, **kwargs) -> None:
        items = {**(ordered_dict or {}), **kwargs}
        self.postfix = ", ".join(f"{k}={v}" for k, v in items.items())

    def set_description(self, desc: str = "", refresh: bool = True) -> None:
        self.desc = desc

    def refresh(self) -> None:
        pass

    def write(self, text: str) -> None:
        print(text, file=self.file, flush=True)

    def close(self) -> None:
        if not self._closed and self.leave and self.n != self._last_n:
            self._maybe_print(force=True)
        self._closed = True


def tqdm(*args, **kwargs):
    """tqdm's bar in a terminal, :class:`LogProgress` lines anywhere else."""
    stream = kwargs.get("file") or sys.stderr
    if getattr(stream, "isatty", lambda: False)():
        return _terminal_tqdm(*args, **kwargs)
    return LogProgress(*args, **kwargs)

"""Worker pools that do not outlive the process that made them.

A ``ProcessPoolExecutor`` worker waits on its task queue, and each worker holds that queue's
writing end too, so when its parent is killed outright (SIGKILL, or SIGTERM from a scheduler's
preemption or ``timeout``, which skips Python's clean-up) no end-of-file ever reaches it: it
waits forever, holding its memory (seen here: a killed ``ohil generate primitives`` left its
two workers alive for an hour). Each worker of :func:`worker_pool` watches its parent and exits
once it is gone; the work a killed command did is kept (part files, checkpoints) and its rerun
does what is missing.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor

WATCH_SECONDS = 1.0
"""How often a worker checks that its parent still lives."""


def worker_pool(workers: int, initializer: Callable | None = None, initargs: tuple = ()) -> ProcessPoolExecutor:
    """``workers`` spawned processes (no GL state or torch threads inherited), each first running
    ``initializer(*initargs)``, each exiting on its own when this process dies."""
    return ProcessPoolExecutor(
        workers,
        mp_context=multiprocessing.get_context("spawn"),
        initializer=_start,
        initargs=(os.getpid(), initializer, initargs),
    )


def _start(parent: int, initializer: Callable | None, initargs: tuple) -> None:
    threading.Thread(target=_watch, args=(parent,), daemon=True, name="ohil-parent-watch").start()
    if initializer is not None:
        initializer(*initargs)


def _watch(parent: int) -> None:
    while True:
        time.sleep(WATCH_SECONDS)
        if os.getppid() != parent:  # reparented: the parent is gone
            os._exit(1)

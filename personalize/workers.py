"""Worker processes that never outlive the process that started them.

The benchmark (``--workers``) and ``add-speakers`` run their jobs in spawned processes. Ctrl-C
reaches the whole process group, so every worker stops with the parent. A ``SIGTERM`` or
``SIGKILL`` sent to the parent alone (``kill PID``, ``pkill -f "personalize benchmark"``, a
job scheduler's time limit) ends it before it can stop anything, and its workers used to run
on for as long as their current job took, training cells nobody would collect.

:func:`process_pool` makes the pool's workers watch their parent: each runs a daemon thread
that checks once a second whether its parent process is still the one that started it, and
ends the worker at once when it is not. Finished work is already on disk; the job in flight is
lost, as it would be in the parent.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

__all__ = ["process_pool"]

PARENT_CHECK_SECONDS = 1.0
"""How often a worker checks that its parent is alive (a check is one ``getppid`` call)."""

EXIT_CODE_ORPHANED = 3
"""Exit status of a worker that ended because its parent was gone."""


def _watch_parent(parent_pid: int, interval: float) -> None:
    while True:
        time.sleep(interval)
        if os.getppid() != parent_pid:  # re-parented: the parent is gone
            os._exit(EXIT_CODE_ORPHANED)


def _start_worker(
    parent_pid: int, interval: float, initializer: Callable[..., Any] | None, initargs: tuple
) -> None:
    threading.Thread(
        target=_watch_parent, args=(parent_pid, interval), name="watch-parent", daemon=True
    ).start()
    if initializer is not None:
        initializer(*initargs)


def process_pool(
    workers: int,
    initializer: Callable[..., Any] | None = None,
    initargs: tuple = (),
    *,
    parent_check_seconds: float = PARENT_CHECK_SECONDS,
) -> ProcessPoolExecutor:
    """A pool of ``workers`` spawned processes that end when this process ends.

    ``spawn``, not ``fork``: torch's thread pools and open files do not survive a fork
    reliably, and spawn behaves the same on every platform. ``initializer(*initargs)`` runs
    once in each worker, after its parent watch has started.
    """
    import multiprocessing as mp

    return ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=_start_worker,
        initargs=(os.getpid(), parent_check_seconds, initializer, initargs),
    )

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

It also compiles, in the parent, the numba functions the workers would otherwise compile all at
once (:func:`compile_numba_caches`): librosa's generalized ufuncs compile when librosa is
imported and write numba's on-disk cache, and two processes writing that cache together can
leave one that crashes every later process with a segmentation fault (numba issue 10128; seen
here when the test suite first ran in parallel on a fresh install).
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

__all__ = ["compile_numba_caches", "process_pool"]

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


def compile_numba_caches() -> None:
    """Compile (or load from numba's cache) the numba code the metrics run, in this process.

    Importing librosa compiles its ``guvectorize`` functions and, the first time after an
    install, writes them to numba's on-disk cache; the first onset detection compiles the
    rest. Done once here, before any worker starts, so that workers only read the cache.
    Cheap when the cache is already written (well under a second).
    """
    from personalize.data.audio import N_MELS
    from personalize.metrics import audio_onsets

    speech = np.random.default_rng(0).normal(size=(200, N_MELS)).astype(np.float32)
    audio_onsets(speech)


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
    once in each worker, after its parent watch has started. Numba's caches are compiled here
    first (:func:`compile_numba_caches`).
    """
    import multiprocessing as mp

    compile_numba_caches()
    return ProcessPoolExecutor(
        workers,
        mp_context=mp.get_context("spawn"),
        initializer=_start_worker,
        initargs=(os.getpid(), parent_check_seconds, initializer, initargs),
    )
